"""``vdamp estimate BAG --topic /joint_states -o OUT``: offline estimation of a ROS 2 bag.

The JointState messages are read into arrays (:func:`vdamp_dash.ros.bag.read_joint_states`)
and estimated exactly as a CSV log of the same numbers is (:func:`vdamp_dash.estimate_cmd.
estimate_csv`: the same estimator, run on blocks of the same size, the same numbers written):
the output has the columns ``t, seq, stamp_ns`` and, per joint, ``position, velocity, torque``
and the estimate's columns (suffixed ``_NAME`` with the joint's name when there are several).
For one joint it is, byte for byte, what ``vdamp estimate`` writes for a CSV with the columns
``t,seq,stamp_ns,position,velocity,torque`` of the same numbers (``tests/test_ros_bag.py``).
"""

from __future__ import annotations

import argparse
import csv
import sys
from typing import Any

from estimator import DampingEstimator, EstimatorParams
from vdamp_dash.csvlog import number
from vdamp_dash.errors import CliError, os_message
from vdamp_dash.estimate_output import SummaryBuilder, estimate_columns, format_summary
from vdamp_dash.output_file import replacing
from vdamp_dash.ros.bag import BagError, JointArrays, read_joint_states

#: rows estimated per call of the recursion: the CSV path's block (csvlog.read_blocks)
BLOCK = 50_000


def add_bag_arguments(parser: argparse.ArgumentParser, joint: bool = True) -> None:
    """``--topic``, ``--torque-sign`` (and ``--joint NAME|INDEX ...``) for ROS 2 bag input."""
    parser.add_argument(
        "--topic",
        default=None,
        metavar="TOPIC",
        help="ROS 2 bag input: the sensor_msgs/JointState topic (e.g. /joint_states)",
    )
    parser.add_argument(
        "--torque-sign",
        type=float,
        choices=(-1.0, 1.0),
        default=None,
        metavar="-1|1",
        help="ROS 2 bag input: torque = SIGN * effort (default 1)",
    )
    if joint:
        parser.add_argument(
            "--joint",
            action="append",
            default=None,
            metavar="NAME|INDEX",
            help="ROS 2 bag: a joint, by name or index (repeatable; default all); MCAP: one "
            "joint index",
        )


def bag_topic(args: argparse.Namespace) -> str:
    topic = getattr(args, "topic", None)
    if not topic:
        raise CliError(f"{args_input(args)}: a ROS 2 bag; name its JointState topic with --topic")
    return topic


def args_input(args: argparse.Namespace) -> str:
    return getattr(args, "input", None) or getattr(args, "file", "")


def load(args: argparse.Namespace, path: str, progress: bool) -> JointArrays:
    """The bag's joint arrays as the flags ask (raises CliError)."""
    sign = getattr(args, "torque_sign", None)
    try:
        return read_joint_states(
            path,
            bag_topic(args),
            [str(j) for j in getattr(args, "joint", None) or []] or None,
            1.0 if sign is None else sign,
            progress=progress,
        )
    except BagError as exc:
        raise CliError(str(exc)) from None


def columns(names: list[str], order: int) -> tuple[list[str], list[str]]:
    """The header, and the per-joint column names without suffix."""
    per = ["position", "velocity", "torque", *estimate_columns(order)]
    if len(names) == 1:
        return ["t", "seq", "stamp_ns", *per], per
    return ["t", "seq", "stamp_ns", *[f"{c}_{n}" for n in names for c in per]], per


def estimate_arrays(
    a: JointArrays, params: EstimatorParams, output: str
) -> tuple[int, SummaryBuilder]:
    """Estimate ``a`` into the CSV ``output``; returns the rows written and the summary."""
    est = DampingEstimator(params, joints=a.joints)
    summary = SummaryBuilder()
    header, _ = columns(a.names, params.order)
    rows = 0
    with replacing(output) as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        for start in range(0, a.t.size, BLOCK):
            sl = slice(start, start + BLOCK)
            vel, tau = a.velocity[sl], a.torque[sl]
            out = est.run(vel, tau)
            summary.add(vel, tau, out, params)
            for k in range(vel.shape[0]):
                i = start + k
                row: list[Any] = [number(a.t[i]), int(a.seq[i]), int(a.stamp_ns[i])]
                for j in range(a.joints):
                    row += [
                        number(a.position[i, j]),
                        number(vel[k, j]),
                        number(tau[k, j]),
                        number(out.damping[k, j]),
                        number(out.torque_est[k, j]),
                        number(out.forgetting[k, j]),
                        *map(number, out.weights[k, j]),
                        number(out.damping_std[k, j]),
                        number(out.error[k, j]),
                        "1" if out.updated[k, j] else "0",
                    ]
                writer.writerow(row)
            rows += vel.shape[0]
    return rows, summary


def run(args: argparse.Namespace, params: EstimatorParams) -> int:
    """``vdamp estimate BAG --topic T [--joint ...] [--torque-sign S] -o OUT``."""
    if getattr(args, "device", None) is not None:
        raise CliError("--device: for vdamp recordings; a ROS 2 bag is read by --topic")
    a = load(args, args.input, progress=not args.no_progress)
    try:
        rows, summary = estimate_arrays(a, params, args.output)
    except OSError as exc:
        raise CliError(os_message(exc, args.output)) from None
    print(
        f"wrote {args.output}: {rows} rows of {args.topic} ({a.joints} joint"
        f"{'s' * (a.joints != 1)}: {', '.join(a.names)})",
        file=sys.stderr,
    )
    for note in a.notes():
        print(f"note: {note}", file=sys.stderr)
    print(format_summary(summary.joints(), params), file=sys.stderr)
    if a.joints > 1:
        print("joints: " + ", ".join(f"{j} = {n}" for j, n in enumerate(a.names)), file=sys.stderr)
    return 0
