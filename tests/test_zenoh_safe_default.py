"""The zenoh defaults keep a process on its machine: it finds the others on it, and no other host.

The other host is a network namespace of this machine (its own network stack, reached over a
veth pair: ``ip netns``), with a zenoh peer of zenoh's own defaults in it (scouting on its
interface to this machine). zenoh's default
(multicast scouting on the network interfaces) connects to it; vdamp's (:func:`make_config`
without flags) does not, and still finds a vdamp peer on this machine. Needs root and ``ip``;
skipped otherwise. All parties scout on a multicast port of their own so that nothing else on
the machine sees them.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys

import pytest
import zenoh

from tests.conftest import wait_until
from vdamp_dash.zenoh_conf import describe, make_config

pytestmark = pytest.mark.slow

TIMEOUT = 60.0

#: the peer on the other host: zenoh's defaults, listening on the namespace's address
STRANGER = """
import json, os, sys, zenoh
conf = zenoh.Config()
conf.insert_json5("listen/endpoints", json.dumps([sys.argv[1]]))
conf.insert_json5("scouting/multicast/address", json.dumps(sys.argv[2]))
conf.insert_json5("scouting/multicast/interface", json.dumps(sys.argv[3]))
session = zenoh.open(conf)
print(session.zid(), flush=True)
sys.stdin.read()
os._exit(0)
"""


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("0.0.0.0", 0))
        return sock.getsockname()[1]


@pytest.fixture
def other_host():
    """A network namespace with ``10.199.N.2`` on a veth pair to this one's ``10.199.N.1``."""
    if shutil.which("ip") is None or os.geteuid() != 0:
        pytest.skip("needs root and the ip command to make a network namespace")
    n = os.getpid() % 250 + 1
    ns, host_if, ns_if = f"vdamp-t{os.getpid()}", f"vdt{os.getpid()}h", f"vdt{os.getpid()}n"
    try:
        _ip("netns", "add", ns)
    except subprocess.CalledProcessError as exc:
        pytest.skip(f"cannot make a network namespace: {exc.stderr.strip()}")
    try:
        _ip("link", "add", host_if, "type", "veth", "peer", "name", ns_if, "netns", ns)
        _ip("addr", "add", f"10.199.{n}.1/24", "dev", host_if)
        _ip("link", "set", host_if, "up")
        _ip("-n", ns, "addr", "add", f"10.199.{n}.2/24", "dev", ns_if)
        _ip("-n", ns, "link", "set", ns_if, "up")
        _ip("-n", ns, "link", "set", "lo", "up")
        yield ns, f"10.199.{n}.2", f"10.199.{n}.1"
    finally:
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        subprocess.run(["ip", "link", "del", host_if], capture_output=True)


def _peers(session: zenoh.Session) -> set[str]:
    return {str(z) for z in session.info.peers_zid()}


def _with_group(conf: zenoh.Config, group: str) -> zenoh.Config:
    conf.insert_json5("scouting/multicast/address", json.dumps(group))
    return conf


def _zenoh_default(group: str, interface: str) -> zenoh.Config:
    """zenoh's defaults (what vdamp had), listening on loopback only, scouting on the network
    interface to the other host (named here: zenoh's ``auto`` takes the interfaces up when the
    session opens, which on a busy machine did not always include the new one yet)."""
    conf = zenoh.Config()
    conf.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
    conf.insert_json5("scouting/multicast/interface", json.dumps(interface))
    return _with_group(conf, group)


def test_a_default_process_talks_to_no_other_host(other_host):
    ns, address, here = other_host
    group = f"224.0.0.224:{_free_udp_port()}"
    stranger = subprocess.Popen(
        [
            "ip",
            "netns",
            "exec",
            ns,
            sys.executable,
            "-c",
            STRANGER,
            f"tcp/{address}:0",
            group,
            address,
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        zid = stranger.stdout.readline().strip()
        assert zid, "the peer in the namespace did not start"
        # zenoh's own defaults find the stranger from here and connect to it
        with zenoh.open(_zenoh_default(group, here)) as control:
            wait_until(lambda: zid in _peers(control), TIMEOUT, what="zenoh's default to connect")

        conf = make_config()  # no flags
        assert describe(conf) == (
            "peer: listens on tcp/127.0.0.1:0; connects to nothing; "
            "scouting: multicast on 127.0.0.1 (224.0.0.224:7446, ttl 0), gossip off"
        )
        with (
            zenoh.open(_with_group(conf, group)) as vdamp_peer,
            zenoh.open(_with_group(make_config(), group)) as other_vdamp_peer,
        ):
            # the two vdamp processes of this machine find each other ...
            wait_until(
                lambda: str(other_vdamp_peer.zid()) in _peers(vdamp_peer),
                TIMEOUT,
                what="the two default peers to find each other",
            )
            # ... and, while zenoh's default finds the stranger once more, never the stranger
            with zenoh.open(_zenoh_default(group, here)) as control:
                wait_until(lambda: zid in _peers(control), TIMEOUT, what="zenoh's default again")
            assert zid not in _peers(vdamp_peer) | _peers(other_vdamp_peer)
    finally:
        stranger.stdin.close()
        stranger.wait(10)
