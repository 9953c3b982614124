"""``vdamp router``: a Zenoh router, so that a set-up of several machines needs no zenohd.

With ``--zenoh-config DIR/router.json5`` from ``vdamp secure init`` it accepts only TLS links
with a certificate of that authority and lets each role do only what it may
(:mod:`vdamp_dash.live.secure`, ``docs/security.md``). Without one it listens on
``tcp/127.0.0.1:7447`` (loopback only) unless ``--listen`` says otherwise.

The router is zenoh's own, run by the Python package in router mode: the same Rust router as
zenohd, with the same configuration file.
"""

from __future__ import annotations

import argparse
import threading

from vdamp_dash.errors import CliError
from vdamp_dash.live.service import stop_on_signals
from vdamp_dash.live.zenoh_conf import add_zenoh_arguments, open_session

HELP = "run a Zenoh router (for several machines; with TLS and access control: vdamp secure)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_zenoh_arguments(parser)


def run(args: argparse.Namespace) -> int:
    if args.mode not in (None, "router"):
        raise CliError(f"--mode {args.mode}: vdamp router runs in router mode only")
    args.mode = "router"
    stop = threading.Event()
    with open_session(args) as session, stop_on_signals(stop):
        print(f"vdamp router {session.zid()}: routing until Ctrl-C", flush=True)
        while not stop.wait(1.0):
            pass
    return 0
