"""``vdamp demo``: the simulated rig, the estimator and the dashboard in one command.

One Zenoh session carries all three, and they talk on the real key expressions exactly as
separate ``vdamp sim``, ``vdamp estimator`` and ``vdamp dash`` processes would, so an outside
``vdamp record`` or subscriber (``--connect`` to the demo's ``--listen`` endpoint, or multicast
scouting on one machine) sees them. The recorder is ready in the dashboard (its Record button)
and off until asked.

Examples
--------
``vdamp demo`` then open the printed URL (http://127.0.0.1:8080); ``vdamp demo --joints 2
--reference constant --port 8090``; ``vdamp demo --no-multicast --listen tcp/127.0.0.1:7447``.
"""

from __future__ import annotations

import argparse
import logging
import math
import threading
from typing import TYPE_CHECKING

from vdamp_dash import wire
from vdamp_dash.errors import CliError

if TYPE_CHECKING:
    import zenoh

    from vdamp_dash.live.sim_service import SimService

HELP = "simulator, estimator and dashboard in one command, printing the dashboard's URL"

#: ``--reference`` names: the paper's two experiments
REFERENCES = {
    "eq31": {"profile": "eq31"},
    "constant": {"profile": "constant", "value": 3.0},
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from vdamp_dash.dashboard.web_flags import add_web_arguments
    from vdamp_dash.live.zenoh_conf import add_zenoh_arguments

    parser.add_argument(
        "--device",
        default=wire.DEFAULT_DEVICE,
        help=f"device name D (default {wire.DEFAULT_DEVICE})",
    )
    parser.add_argument(
        "--joints", type=int, default=1, help="number of joints J of the simulated rig (default 1)"
    )
    parser.add_argument("--rate", type=float, default=1000.0, help="sample rate, Hz (default 1000)")
    parser.add_argument("--seed", type=int, default=0, help="the simulator's seed (default 0)")
    parser.add_argument(
        "--reference",
        choices=sorted(REFERENCES),
        default="eq31",
        help="initial damping reference: eq31 (the paper's eq. 31, default) or constant 3 N m s/rad",
    )
    parser.add_argument(
        "--truth",
        action="store_true",
        help="the simulator also publishes its ground truth (true_velocity, true_torque, "
        "true_damping, saturated) with each sample, for recordings; the page does not show it",
    )
    parser.add_argument(
        "--log-level",
        default="warning",
        choices=("debug", "info", "warning", "error"),
        help="least severe log messages shown, on stderr (default warning)",
    )
    add_web_arguments(parser)
    add_zenoh_arguments(parser)


def check_arguments(args: argparse.Namespace) -> None:
    from vdamp_dash.dashboard.web_flags import check_web_arguments

    try:
        wire.check_device(args.device)
    except wire.WireError as exc:
        raise CliError(f"--device {args.device!r}: {str(exc).split(': ', 1)[1]}") from None
    if not 1 <= args.joints <= wire.MAX_JOINTS:
        raise CliError(f"--joints {args.joints}: must be in 1..{wire.MAX_JOINTS}")
    if not (math.isfinite(args.rate) and 1.0 <= args.rate <= 10_000.0):
        raise CliError(f"--rate {args.rate}: must be in [1, 10000] Hz")
    check_web_arguments(args)


def name_os_threads() -> None:
    """Give the process's Python threads their names at the OS level too (Linux, best effort).

    Python before 3.14 leaves every thread named after the program in ``/proc``, so ``top -H``
    and ``vdamp bench dash`` could not tell the simulator's thread from the dashboard's.
    """
    for t in threading.enumerate():
        if t.native_id is None:
            continue
        name = "viser" if "lambda" in t.name else t.name.removeprefix("vdamp-")
        try:
            with open(f"/proc/self/task/{t.native_id}/comm", "w") as f:
                f.write(name[:15])
        except OSError:
            return


def simulator(session: zenoh.Session, args: argparse.Namespace) -> SimService:
    """The demo's simulator, with ``vdamp sim``'s safety envelope and congestion control when
    it is given no flags (:data:`~vdamp_dash.live.sim_service.SIM_LIMITS`,
    :data:`~vdamp_dash.live.sim_service.SIM_CONGESTION_CONTROL`)."""
    from vdamp_dash.live.sim_service import SIM_CONGESTION_CONTROL, SIM_LIMITS, SimService

    return SimService(
        session,
        args.device,
        joints=args.joints,
        rate=args.rate,
        seed=args.seed,
        reference=REFERENCES[args.reference],
        truth=args.truth,
        limits=SIM_LIMITS,
        congestion_control=SIM_CONGESTION_CONTROL,
    )


def run(args: argparse.Namespace) -> int:
    from vdamp_dash.dashboard.web_flags import URL_LINE, check_port_free, recordings_note

    check_arguments(args)
    check_port_free(args.host, args.port)  # before anything starts, and before the slow imports
    from estimator.rls import compile_kernel
    from vdamp_dash.dashboard import model
    from vdamp_dash.dashboard.app import dashboard_from_args
    from vdamp_dash.live.estimator_service import EstimatorService
    from vdamp_dash.live.service import compile_kernels, settle, stop_on_signals
    from vdamp_dash.live.zenoh_conf import open_session

    logging.basicConfig(
        level=getattr(logging, args.log_level.upper()),
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    # Before anything runs: the estimator's, compiled on its first sample, held up the
    # simulator's thread (which hands it the sample) for seconds, and it skipped what it missed.
    compile_kernels(
        "vdamp demo", {"the estimator": compile_kernel, "the charts": model.compile_kernels}
    )
    stop = threading.Event()
    with open_session(args) as session, stop_on_signals(stop):
        dash = dashboard_from_args(session, args, title="vdamp demo")
        with dash:
            sim = simulator(session, args)
            estimator = EstimatorService(session)
            with estimator, sim:
                name_os_threads()
                settle()  # (the final garbage collection then takes no second of the stop)
                joints = f"{args.joints} joint{'s' if args.joints > 1 else ''}"
                print(
                    f"{URL_LINE['demo']}{dash.url}  (device {args.device}, {joints} at "
                    f"{args.rate:g} Hz; Ctrl-C to stop)\n  {recordings_note(args)}",
                    flush=True,
                )
                while not stop.wait(0.5):
                    for name, service in (("simulator", sim), ("estimator", estimator)):
                        if service.error is not None:
                            raise CliError(f"the {name} stopped: {service.error}")
    return 0
