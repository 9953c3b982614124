"""``vdamp estimate INPUT -o OUTPUT``: offline damping estimation of a logged CSV file.

INPUT has a header with ``t,velocity,torque`` (s, rad/s, N·m); other columns (``damping_ref``, ...)
are carried through. OUTPUT has the input columns plus ``damping, torque_est, forgetting,
w1..wn, damping_std, error, updated``. The output is written to a temporary file next to OUTPUT
and renamed at the end, so a malformed input never leaves a half-written OUTPUT behind (and never
overwrites an existing one); see :func:`vdamp_dash.output_file.replacing` (a symlink is followed,
a device or FIFO such as ``/dev/null`` is written directly, the file gets the usual mode).
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
from typing import Any

from tqdm import tqdm

from estimator import DampingEstimator, EstimatorParams
from vdamp_dash.csvlog import CsvError, count_lines, number, read_blocks, read_header
from vdamp_dash.errors import NOT_A_FILE, CliError, os_message, special_file
from vdamp_dash.estimate_output import SummaryBuilder, estimate_columns, format_summary
from vdamp_dash.estimator_flags import add_estimator_arguments, params_from_args
from vdamp_dash.output_file import replacing

HELP = "estimate damping offline from a logged CSV (t,velocity,torque) or an MCAP recording"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "input", help="CSV with a header including t,velocity,torque, or an MCAP recording"
    )
    parser.add_argument("-o", "--output", required=True, help="CSV to write")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--device", default=None, help="MCAP input: the device to estimate (if it has several)"
    )
    from vdamp_dash.ros.estimate import add_bag_arguments  # issue 23: ROS 2 bags as input

    add_bag_arguments(parser)
    add_estimator_arguments(parser)


def output_columns(params: EstimatorParams) -> list[str]:
    return estimate_columns(params.order)


def estimate_csv(
    path: str, output: str, params: EstimatorParams, progress: bool = True
) -> dict[str, Any]:
    """Estimate ``path`` into ``output``; returns ``rows`` (written) and ``joints`` (the
    :class:`vdamp_dash.estimate_output.JointSummary` of its one joint). Raises CsvError."""
    header = read_header(path)
    added = output_columns(params)
    clash = [c for c in added if c in header]
    if clash:
        raise CsvError(
            f"{path}: line 1: column {clash[0]!r} would be overwritten by the estimate; "
            "rename it in the input"
        )
    est = DampingEstimator(params, joints=1)
    summary = SummaryBuilder()
    total = count_lines(path) - 1 if progress else None
    rows_done = 0
    with (
        replacing(output) as fh,
        tqdm(
            total=total,
            unit="rows",
            disable=not progress,
            file=sys.stderr,
            mininterval=0.5,
            delay=1.0,
        ) as bar,
    ):
        writer = csv.writer(fh)
        writer.writerow(header + added)
        for _, block in read_blocks(path):
            out = est.run(block.velocity, block.torque)
            summary.add(block.velocity, block.torque, out, params)
            for k, row in enumerate(block.rows):
                row.extend(
                    (
                        number(out.damping[k]),
                        number(out.torque_est[k]),
                        number(out.forgetting[k]),
                        *map(number, out.weights[k]),
                        number(out.damping_std[k]),
                        number(out.error[k]),
                        "1" if out.updated[k] else "0",
                    )
                )
            writer.writerows(block.rows)
            rows_done += len(block.rows)
            bar.update(len(block.rows))
        if rows_done == 0:
            raise CsvError(f"{path}: no data rows after the header")
    return {"rows": rows_done, "joints": summary.joints()}


def run(args: argparse.Namespace) -> int:
    try:
        params = params_from_args(args)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    if not os.path.exists(args.input):
        raise CliError(f"{args.input}: no such file")
    from vdamp_dash.ros import bag

    if bag.is_bag(args.input):  # issue 23: a rosbag2 folder or a ROS 2 MCAP
        from vdamp_dash.ros import estimate

        return estimate.run(args, params)
    ros_only = [f for f in ("--topic", "--torque-sign") if getattr(args, f[2:].replace("-", "_"))]
    if ros_only:
        raise CliError(f"{', '.join(ros_only)}: for ROS 2 bag input only")
    if args.joint is not None:  # MCAP input: one joint index
        if len(args.joint) > 1 or not args.joint[0].lstrip("-").isdigit():
            raise CliError(
                f"--joint {' '.join(args.joint)}: one joint index for a vdamp recording "
                "(names and several joints are for ROS 2 bags)"
            )
        args.joint = int(args.joint[0])
    if os.path.isdir(args.input):
        raise CliError(f"{args.input}: is a folder, not a file")
    if special_file(args.input):
        raise CliError(f"{args.input}: {NOT_A_FILE}")
    if not args.output:
        raise CliError("-o: empty; name the CSV file to write")
    if os.path.exists(args.output) and os.path.samefile(args.input, args.output):
        raise CliError(
            f"-o {args.output}: is the input file; name another output (the estimates would "
            "replace what they are estimated from)"
        )
    if args.input.lower().endswith(".mcap"):
        from vdamp_dash.recording import estimate_mcap  # issue 5: MCAP recordings as input

        try:  # (it writes through output_file.replacing as the CSV path does)
            rc = estimate_mcap.run(args, params)
        except OSError as exc:
            raise CliError(os_message(exc, args.output)) from None
        return rc
    given = [flag for flag in ("--device", "--joint") if getattr(args, flag[2:]) is not None]
    if given:
        raise CliError(
            f"{', '.join(given)}: for MCAP input only; {args.input} is read as a CSV log, "
            "which is one joint of one device (its t,velocity,torque columns)"
        )
    try:
        summary = estimate_csv(args.input, args.output, params, progress=not args.no_progress)
    except CsvError as exc:
        raise CliError(str(exc)) from None
    except OSError as exc:
        raise CliError(os_message(exc, args.output)) from None
    print(f"wrote {args.output}: {summary['rows']} rows", file=sys.stderr)
    print(format_summary(summary["joints"], params), file=sys.stderr)
    return 0
