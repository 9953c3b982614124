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
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from tqdm import tqdm

from estimator import FIELD_NAMES, DampingEstimator, EstimatorParams
from vdamp_dash.csvlog import CsvError, count_lines, number, read_blocks, read_header
from vdamp_dash.errors import NOT_A_FILE, CliError, os_message, special_file
from vdamp_dash.estimator_flags import add_estimator_arguments, params_from_args
from vdamp_dash.output_file import replacing

if TYPE_CHECKING:
    from vdamp_dash.mcap_estimate import Reestimator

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
    return estimate_columns(params.order)


def estimate_columns(order: int) -> list[str]:
    """The estimate's columns of an output CSV (CSV and MCAP input alike), for ``order`` terms."""
    return [
        "damping",
        "torque_est",
        "forgetting",
        *[f"w{j + 1}" for j in range(order)],
        "damping_std",
        "error",
        "updated",
    ]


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
    return {"rows": rows_done}


def describe_reproduction(session: Mapping[str, Any], device: str, r: Reestimator) -> str:
    """How ``r`` re-estimated ``device`` of a recording with ``session`` metadata, for the
    ``vdamp estimate REC.mcap`` summary: ``"with the recorded parameters and state"``, or what
    was used instead and why.

    Mirrors how :class:`vdamp_dash.mcap_estimate.Reestimator` takes the recorded state: its
    ``params`` (invalid ones give the defaults), its ``weights`` (without them, or when they do
    not fit, a fresh state), its ``seq`` (a sample number, else ignored).
    """
    states = session.get("estimator_state")
    snap = states.get(device) if isinstance(states, Mapping) else None
    have_params = device in r._recorded_params
    params_ok = have_params
    reasons: list[str] = []  # why the recorded state was (partly) ignored
    state_used = False
    if snap is not None and not isinstance(snap, Mapping):
        reasons.append(f"it is a {type(snap).__name__}, not an object")
    elif snap is not None:
        p = snap.get("params")
        if p is None:
            reasons.append("it has no params")
        elif not isinstance(p, Mapping):
            reasons.append("its params are not an object")
        else:
            try:
                EstimatorParams().replace(**{k: v for k, v in p.items() if k in FIELD_NAMES})
            except (ValueError, TypeError) as exc:
                reasons.append(f"its params are invalid ({exc})")
                params_ok = False  # recorded_params() gives the defaults for them
        seq = snap.get("seq")
        if not (isinstance(seq, int) and not isinstance(seq, bool) and seq >= 0):
            reasons.append(f"its seq {seq!r} is not a sample number")
        unfit = f"{device}: the recorded estimator state does not fit"
        if snap.get("weights") is None:
            reasons.append("it has no weights")
        elif any(w.startswith(unfit) for w in r.warnings):
            reasons.append("its weights, covariance or sigma do not fit the device's joints")
        else:
            state_used = True
    which = "the recorded parameters" if params_ok else "the default parameters"
    if state_used:
        return f"with {which} and state" + (f" (but {'; '.join(reasons)})" if reasons else "")
    if snap is None:
        why = "no estimator state was recorded" + ("" if have_params else ", nor parameters")
        return f"with {which} only, from a fresh state ({why})"
    return (
        f"with {which} only, from a fresh state (the recorded estimator state was ignored: "
        f"{'; '.join(reasons)})"
    )


def run(args: argparse.Namespace) -> int:
    try:
        params = params_from_args(args)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    if not os.path.exists(args.input):
        raise CliError(f"{args.input}: no such file")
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
        from vdamp_dash import mcap_estimate  # issue 5: MCAP recordings as input

        try:  # (it writes through output_file.replacing as the CSV path does)
            rc = mcap_estimate.run(args, params)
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
    return 0
