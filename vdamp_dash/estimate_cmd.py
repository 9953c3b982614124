"""``vdamp estimate INPUT -o OUTPUT``: offline damping estimation of a logged CSV file.

INPUT has a header with ``t,velocity,torque`` (s, rad/s, N·m); other columns (``damping_ref``, ...)
are carried through. OUTPUT has the input columns plus ``damping, torque_est, forgetting,
w1..wn, damping_std, error, updated``. The output is written to a temporary file next to OUTPUT
and renamed at the end, so a malformed input never leaves a half-written OUTPUT behind (and never
overwrites an existing one).
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
import tempfile

from tqdm import tqdm

from estimator import DampingEstimator, EstimatorParams
from vdamp_dash.csvlog import CsvError, count_lines, read_blocks, read_header
from vdamp_dash.errors import CliError
from vdamp_dash.estimator_flags import add_estimator_arguments, params_from_args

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
    parser.add_argument(
        "--joint", type=int, default=None, help="MCAP input: one joint only (default: all)"
    )
    add_estimator_arguments(parser)


def output_columns(params: EstimatorParams) -> list[str]:
    return [
        "damping",
        "torque_est",
        "forgetting",
        *[f"w{j + 1}" for j in range(params.order)],
        "damping_std",
        "error",
        "updated",
    ]


def _fmt(x: float) -> str:
    return f"{x:.10g}"


def estimate_csv(
    path: str, output: str, params: EstimatorParams, progress: bool = True
) -> dict[str, float]:
    """Estimate ``path`` into ``output``; returns a small summary. Raises CsvError."""
    header = read_header(path)
    added = output_columns(params)
    clash = [c for c in added if c in header]
    if clash:
        raise CsvError(
            f"{path}: line 1: column {clash[0]!r} would be overwritten by the estimate; "
            "rename it in the input"
        )
    est = DampingEstimator(params, joints=1)
    total = count_lines(path) - 1 if progress else None
    out_dir = os.path.dirname(os.path.abspath(output))
    fd, tmp = tempfile.mkstemp(prefix=".vdamp-estimate-", suffix=".csv", dir=out_dir)
    rows_done = 0
    try:
        with (
            os.fdopen(fd, "w", newline="", encoding="utf-8") as fh,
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
                for k, row in enumerate(block.rows):
                    row.extend(
                        (
                            _fmt(out.damping[k]),
                            _fmt(out.torque_est[k]),
                            _fmt(out.forgetting[k]),
                            *map(_fmt, out.weights[k]),
                            _fmt(out.damping_std[k]),
                            _fmt(out.error[k]),
                            "1" if out.updated[k] else "0",
                        )
                    )
                writer.writerows(block.rows)
                rows_done += len(block.rows)
                bar.update(len(block.rows))
        if rows_done == 0:
            raise CsvError(f"{path}: no data rows after the header")
        os.replace(tmp, output)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return {"rows": rows_done}


def run(args: argparse.Namespace) -> int:
    try:
        params = params_from_args(args)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    if not os.path.exists(args.input):
        raise CliError(f"{args.input}: no such file")
    if os.path.isdir(args.input):
        raise CliError(f"{args.input}: is a folder, not a file")
    if args.input.lower().endswith(".mcap"):
        from vdamp_dash import mcap_estimate  # issue 5: MCAP recordings as input

        return mcap_estimate.run(args, params)
    try:
        summary = estimate_csv(args.input, args.output, params, progress=not args.no_progress)
    except CsvError as exc:
        raise CliError(str(exc)) from None
    except OSError as exc:
        raise CliError(f"{exc.filename or args.output}: {exc.strerror}") from None
    print(f"wrote {args.output}: {summary['rows']} rows", file=sys.stderr)
    return 0
