"""The ``vdamp`` command line: one command, one module per subcommand.

Each subcommand lives in its own module, which defines

- ``HELP``: a one-line summary shown by ``vdamp --help``;
- ``add_arguments(parser)``: fills an :class:`argparse.ArgumentParser`;
- ``run(args) -> int``: does the work and returns the exit code.

Modules are imported only when their subcommand runs, so ``vdamp estimate`` does not pay for
viser or Zenoh, and ``vdamp --help`` imports none of the slow ones (viser, Zenoh, matplotlib: 0.3
to 1.5 s each): it reads their ``HELP`` from the module's source (:func:`summary`), so each
summary is written once, next to its command's code. ``bench`` has subcommands of its own
(``vdamp bench NAME``, listed by :data:`vdamp_dash.bench.cli.BENCHES`).
"""

from __future__ import annotations

import argparse
import ast
import importlib
import importlib.util
import sys

from vdamp_dash.errors import CliError

#: subcommand name -> module that implements it
COMMANDS: dict[str, str] = {
    "estimate": "vdamp_dash.estimate_cmd",
    "sim": "vdamp_dash.live.sim_service",
    "estimator": "vdamp_dash.live.estimator_service",
    "play-csv": "vdamp_dash.live.play_csv",
    "dash": "vdamp_dash.dashboard.app",
    "demo": "vdamp_dash.live.demo",
    "record": "vdamp_dash.recording.recorder",
    "replay": "vdamp_dash.recording.replay_cmd",
    "report": "vdamp_dash.report",
    "identify": "vdamp_dash.identify_cmd",
    "ros-bridge": "vdamp_dash.ros.bridge_cmd",
    "router": "vdamp_dash.live.router",
    "secure": "vdamp_dash.live.secure",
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
            sub.add_parser(name, help=summary(name), add_help=False)
    return parser


def summary(name: str) -> str:
    """The ``HELP`` of subcommand ``name``'s module without running the module: the string
    literal assigned to ``HELP`` at the top level of its source. A module whose ``HELP`` is not
    a literal (``bench``'s is made from its list of benchmarks) is imported instead, which must
    then be cheap. Either way the text is the module's own ``HELP`` (``tests/test_cli.py``)."""
    spec = importlib.util.find_spec(COMMANDS[name])
    if spec is not None and spec.origin and spec.origin.endswith(".py"):
        with open(spec.origin, encoding="utf-8") as fh:  # (HELP is near the top: stop there)
            line = next((x for x in fh if x.startswith("HELP = ")), "")
        try:
            value = ast.literal_eval(line[len("HELP = ") :].strip())
        except (ValueError, SyntaxError):
            value = None  # not found, an expression, or a literal over several lines
        if isinstance(value, str):
            return value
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
