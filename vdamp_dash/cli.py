"""The ``vdamp`` command line: one command, one module per subcommand.

Each subcommand lives in its own module, which defines

- ``HELP``: a one-line summary shown by ``vdamp --help``;
- ``add_arguments(parser)``: fills an :class:`argparse.ArgumentParser`;
- ``run(args) -> int``: does the work and returns the exit code.

Modules are imported only when their subcommand runs, so ``vdamp estimate`` does not pay for
viser or Zenoh. ``bench`` has subcommands of its own (``vdamp bench NAME``, listed by
:data:`vdamp_dash.bench.cli.BENCHES`).
"""

from __future__ import annotations

import argparse
import importlib
import sys

from vdamp_dash.errors import CliError

#: subcommand name -> module that implements it
COMMANDS: dict[str, str] = {
    "estimate": "vdamp_dash.estimate_cmd",
    "sim": "vdamp_dash.sim_service",
    "estimator": "vdamp_dash.estimator_service",
    "play-csv": "vdamp_dash.play_csv",
    "dash": "vdamp_dash.dashboard.app",
    "demo": "vdamp_dash.demo",
    "record": "vdamp_dash.recorder",
    "replay": "vdamp_dash.replay",
    "report": "vdamp_dash.report",
    "identify": "vdamp_dash.identify_cmd",
    "router": "vdamp_dash.router",
    "secure": "vdamp_dash.secure",
    "bench": "vdamp_dash.bench.cli",
}


def _load(name: str):
    return importlib.import_module(COMMANDS[name])


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vdamp",
        description="Live damping estimation for variable impedance actuators.",
    )
    from vdamp_dash import __version__

    parser.add_argument("--version", action="version", version=f"vdamp {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    # Only import the module of the subcommand asked for; list the others by name.
    wanted = next((a for a in argv if not a.startswith("-")), None)
    for name in COMMANDS:
        if name == wanted:
            mod = _load(name)
            p = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
            mod.add_arguments(p)
            p.set_defaults(_run=mod.run)
        else:
            sub.add_parser(name, help=_short_help(name), add_help=False)
    return parser


#: the summaries of the subcommands whose modules are slow to import (viser, Zenoh, matplotlib)
_HELP_FALLBACK = {
    "estimate": "estimate damping offline from a CSV or MCAP log",
    "sim": "run the simulated actuator rig and publish samples on Zenoh",
    "estimator": "estimate the damping of every device publishing on Zenoh",
    "play-csv": "stream a logged CSV on Zenoh as a device, at its recorded rate",
    "dash": "the live web dashboard",
    "demo": "simulator, estimator and dashboard in one command",
    "record": "record vdamp/** to an MCAP file",
    "replay": "replay an MCAP recording on Zenoh",
    "report": "figures and a summary table from a recording",
    "identify": "identify the friction parameters (Tables I, II) from a recording",
}


def _short_help(name: str) -> str:
    """The summary of a subcommand not asked for: :data:`_HELP_FALLBACK`, or the module's own
    ``HELP`` for a module that is cheap to import (``bench``: its list of benchmarks is made
    from the one list of them, so ``vdamp --help`` cannot miss one)."""
    if name in _HELP_FALLBACK:
        return _HELP_FALLBACK[name]
    return _load(name).HELP


def main(argv: list[str] | None = None) -> int:
    try:
        return _main(sys.argv[1:] if argv is None else argv)
    except KeyboardInterrupt:  # Ctrl-C, also while the command's modules are still loading
        return 130


def _main(argv: list[str]) -> int:
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if not hasattr(args, "_run"):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except CliError as exc:
        print(f"vdamp: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
