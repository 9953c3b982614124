"""``vdamp identify FILE``: the friction model's parameters (Tables I and II) from a recording.

The samples of one device and joint (velocity, normal force, dissipation torque) are fitted with
:func:`estimator.identify_friction` (eq. 23 by batch least squares, eqs. 10, 28-29): Table I gives
``C_p``, ``C_a``, ``mu_p``, ``mu_a``; Table II the model's NRMSE (eq. 30) at each constant normal
force level found in the recording (levels within ``--tolerance`` newtons count as one; give them
with ``--level`` to choose). The recording needs motion in both directions at two or more force
levels, as in the paper's identification experiment.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

import numpy as np

from estimator import FrictionFit, identify_friction
from vdamp_dash import wire
from vdamp_dash.errors import CliError, recording_error
from vdamp_dash.recording.arrays import load_samples, pick_device
from vdamp_dash.recording.format import RecordingError
from vdamp_dash.recording.reader import Recording, open_recording
from vdamp_dash.recording.repair import problem_note

HELP = "identify the friction parameters (Tables I, II) from a recording with constant forces"

#: the paper's Table I, printed next to the fit for comparison
PAPER_TABLE_I = {"C_p": 0.0969, "C_a": 0.003253, "mu_p": 0.4218, "mu_a": 0.01416}
UNITS = {"C_p": "N m s/rad", "C_a": "m s/rad", "mu_p": "N m", "mu_a": "m"}


def constant_levels(force: np.ndarray, tolerance: float, min_share: float) -> list[float]:
    """The force levels held for at least ``min_share`` of the samples: the constant-force
    segments (``force`` rounded to ``tolerance``). Of levels within ``tolerance`` of each
    other (whose samples within ``tolerance`` would count for both), the one with the most
    samples stands for them."""
    f = force[np.isfinite(force)]
    if f.size == 0:
        return []
    bins, counts = np.unique(np.round(f / tolerance) * tolerance, return_counts=True)
    keep = counts >= max(2, min_share * f.size)
    levels: list[tuple[float, int]] = []
    for b, n in zip(bins[keep].tolist(), counts[keep].tolist(), strict=True):
        if levels and b - levels[-1][0] <= tolerance * (1 + 1e-9):
            if n > levels[-1][1]:
                levels[-1] = (b, n)
            continue
        levels.append((b, n))
    return [b for b, _ in levels]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "file",
        help="an MCAP recording with normal_force in its samples, or a ROS 2 bag (--topic, "
        "--normal-force-topic)",
    )
    parser.add_argument(
        "--device",
        default=None,
        metavar="D",
        help="the device (default: the only one with samples)",
    )
    parser.add_argument(
        "--joint",
        type=joint_arg,
        default=None,
        metavar="J",
        help="the joint, by index (default 0); of a ROS 2 bag also by name (default the first "
        "JointState's first joint that is not the normal force's)",
    )
    parser.add_argument(
        "--level",
        type=float,
        action="append",
        default=None,
        metavar="N",
        help="a force level for Table II (repeatable; default: the levels found)",
    )
    parser.add_argument(
        "--tolerance",
        type=float,
        default=5.0,
        metavar="N",
        help="samples within N newtons of a level count for it (default 5)",
    )
    parser.add_argument(
        "--start",
        type=float,
        default=None,
        metavar="S",
        help="only samples from S s after the recording's start",
    )
    parser.add_argument(
        "--end",
        type=float,
        default=None,
        metavar="S",
        help="only samples before S s after the recording's start",
    )
    parser.add_argument(
        "--min-share",
        type=float,
        default=0.05,
        metavar="X",
        help="a force level found in the data is in Table II if it holds at least this share "
        "of the samples (a constant-force segment; default 0.05)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    from vdamp_dash.ros.estimate import add_bag_arguments  # issue 23: ROS 2 bags
    from vdamp_dash.ros.identify_bag import add_force_arguments

    add_bag_arguments(parser, joint=False)
    add_force_arguments(parser)


def joint_arg(value: str) -> int | str:
    """``--joint``: an index, or (ROS 2 bags) a joint's name."""
    try:
        return int(value)
    except ValueError:
        return value


#: what to do with a CSV log, which ``vdamp identify`` does not read
CSV_HINT = (
    "vdamp identify reads MCAP recordings only; to identify a CSV log with a normal_force "
    "column, record it (vdamp record --device D) while vdamp play-csv FILE --device D streams "
    "it, or pass its columns to estimator.identify_friction(velocity, normal_force, torque)"
)


def _open(path: str) -> Recording:
    try:
        return open_recording(path)
    except RecordingError as exc:
        raise recording_error(exc, CSV_HINT) from None


def _check_flags(args: argparse.Namespace) -> None:
    """CliError naming the first flag whose value cannot be right."""
    if not args.tolerance > 0:
        raise CliError(f"--tolerance {args.tolerance}: must be > 0 newtons")
    if not 0 <= args.min_share <= 1:
        raise CliError(
            f"--min-share {args.min_share}: must be in [0, 1], a share of the samples (0.05 is 5 %)"
        )
    for flag, value in (("--start", args.start), ("--end", args.end)):
        if value is not None and not value >= 0:
            raise CliError(f"{flag} {value}: must be >= 0 seconds")
    if args.start is not None and args.end is not None and args.end <= args.start:
        raise CliError(f"--end {args.end}: must be after --start {args.start}")
    for level in args.level or ():
        if not np.isfinite(level):
            raise CliError(f"--level {level}: must be a finite force in newtons")


def _levels(values: list[float]) -> str:
    return ", ".join(f"{v:g}" for v in values) + " N"


def _outside(
    args: argparse.Namespace, device: str, t: np.ndarray, origin: str = "the recording's start"
) -> str:
    """The error of a --start/--end that holds none of the samples at times ``t``."""
    return (
        f"--start/--end: no samples of {device} from {args.start or 0:g} s"
        + (f" to {args.end:g} s" if args.end is not None else "")
        + f" (its samples: {t.min():.1f} to {t.max():.1f} s after {origin})"
    )


def run(args: argparse.Namespace) -> int:
    _check_flags(args)
    from vdamp_dash.ros import bag

    if bag.is_bag(args.file):  # issue 23: a rosbag2 folder or a ROS 2 MCAP
        return _run_bag(args)
    from vdamp_dash.ros.identify_bag import refuse_force_flags

    refuse_force_flags(args)
    if isinstance(args.joint, str):
        raise CliError(f"--joint {args.joint}: the joints of a vdamp recording are indices")
    if args.joint is None:
        args.joint = 0
    rec = _open(args.file)
    with rec:
        if rec.problem:
            print(problem_note(rec, args.file), file=sys.stderr)
        device = pick_device(rec, args.device)
        # read the part asked for only (a little wider; ``sel`` below is exact), so that a
        # device that restarted with another joint count is read with its shape in that part
        start_ns = None if args.start is None else rec.start_ns + math.floor(args.start * 1e9)
        end_ns = None if args.end is None else rec.start_ns + math.ceil(args.end * 1e9)
        s = load_samples(
            rec, device, progress=not args.no_progress, start_ns=start_ns, end_ns=end_ns
        )
        if s.t.size == 0 and (start_ns, end_ns) != (None, None):
            received = [m.log_time for m in rec.messages([wire.sample_key(device)])]
            if received:
                raise CliError(_outside(args, device, (np.array(received) - rec.start_ns) / 1e9))
    if s.joints == 0:
        raise CliError(f"{rec.name}: {s.why.describe(device)}")
    if s.rejected:
        print(f"warning: {rec.name}: {s.why.describe(device)}", file=sys.stderr)
    if not 0 <= args.joint < s.joints:
        hint = ""
        if s.why.other_joints:
            hint = (
                f" in {'this part of ' if start_ns or end_ns else ''}{rec.name}, and "
                f"{s.why.other_joints:,} of its samples have another joint count (it restarted "
                "with another shape): --start/--end select the part to identify"
            )
        raise CliError(f"--joint {args.joint}: {device} has joints 0 to {s.joints - 1}{hint}")
    force = s.optional.get("normal_force")
    if force is None:
        raise CliError(
            f"{rec.name}: the samples of {device} have no normal_force; identification needs it"
        )
    j = args.joint
    return fit_and_print(
        args, rec.name, f"{device} joint {j}", s.t, s.velocity[:, j], force[:, j], s.torque[:, j]
    )


def _run_bag(args: argparse.Namespace) -> int:
    """``vdamp identify BAG --topic T --normal-force-topic F``: Tables I and II of the joint's
    samples that have a normal force (:func:`vdamp_dash.ros.identify_bag.friction_inputs`)."""
    from vdamp_dash.ros import identify_bag

    if args.device is not None:
        raise CliError("--device: for vdamp recordings; a ROS 2 bag is read by --topic")
    x = identify_bag.friction_inputs(args)
    for line in identify_bag.describe(args, x):
        print(line, file=sys.stderr)
    label = f"{args.topic} joint {x.joint}"
    name = os.path.basename(os.path.normpath(args.file))
    return fit_and_print(
        args, name, label, x.t, x.velocity, x.force, x.torque, "the first JointState"
    )


def select(args: argparse.Namespace, t: np.ndarray) -> np.ndarray:
    """The samples at times ``t`` (s) that ``--start``/``--end`` keep."""
    sel = np.ones(t.size, dtype=bool)
    if args.start is not None:
        sel &= t >= args.start
    if args.end is not None:
        sel &= t < args.end
    return sel


def fit(
    args: argparse.Namespace,
    where: str,
    velocity: np.ndarray,
    force: np.ndarray,
    torque: np.ndarray,
) -> tuple[FrictionFit, list[float]]:
    """The fit of eq. 23 to one joint's samples (already selected), at the levels asked for
    (``--level``) or found (:func:`constant_levels`); returns it and the levels found."""
    found = constant_levels(force, args.tolerance, args.min_share)
    levels = found if args.level is None else args.level
    try:
        result = identify_friction(
            velocity, force, torque, levels=levels, level_tolerance=args.tolerance
        )
    except ValueError as exc:
        raise CliError(f"{where}: {exc}") from None
    return result, found


def fit_and_print(
    args: argparse.Namespace,
    name: str,
    label: str,
    t: np.ndarray,
    velocity: np.ndarray,
    force: np.ndarray,
    torque: np.ndarray,
    origin: str = "the recording's start",
) -> int:
    """Tables I and II of the samples of ``label`` (``t`` in s from ``origin``) in the file
    ``name``: the part ``--start``/``--end`` select, fitted by :func:`fit`."""
    sel = select(args, t)
    if not sel.any():
        raise CliError(_outside(args, label, t, origin))
    fit_, found = fit(args, f"{name}: {label}", velocity[sel], force[sel], torque[sel])
    print(f"Friction model (eq. 23) of {label}: {int(sel.sum()):,} samples of {name}")
    print()
    print("Table I: parameters")
    print(f"| {'parameter':<9} | {'fit':>12} | {'paper':>10} | unit       |")
    print(f"|{'-' * 11}|{'-' * 14}|{'-' * 12}|{'-' * 12}|")
    for p in ("C_p", "C_a", "mu_p", "mu_a"):
        print(
            f"| {p:<9} | {getattr(fit_, p):>12.6g} | {PAPER_TABLE_I[p]:>10.6g} | {UNITS[p]:<10} |"
        )
    print()
    print(f"Table II: model NRMSE (eq. 30), all samples {fit_.nrmse:.2f} %")
    print(f"| {'F_n (N)':>8} | {'samples':>9} | {'NRMSE (%)':>9} |")
    print(f"|{'-' * 10}|{'-' * 11}|{'-' * 11}|")
    f = force[sel]
    for level, value in sorted(fit_.nrmse_by_force.items()):
        count = int((np.abs(f - level) <= args.tolerance).sum())
        print(f"| {level:>8.1f} | {count:>9,} | {value:>9.2f} |")
    if args.level is None:
        if not fit_.nrmse_by_force:
            print(
                f"(no constant force level holds --min-share {args.min_share:g} of the samples "
                f"(within --tolerance {args.tolerance:g} N); give levels with --level)"
            )
        return 0
    missing = [level for level in args.level if level not in fit_.nrmse_by_force]
    if missing:
        counts = [int((np.abs(f - level) <= args.tolerance).sum()) for level in missing]
        print(
            f"(--level {', '.join(f'{v:g}' for v in missing)} "
            + ("holds" if len(missing) == 1 else "hold")
            + f" too few samples for Table II: {', '.join(f'{c:,}' for c in counts)} within "
            f"--tolerance {args.tolerance:g} N (2 needed, with varying torque); "
            + (
                f"the force levels of the recording: {_levels(found)})"
                if found
                else f"no force level of the recording holds --min-share {args.min_share:g})"
            )
        )
    return 0
