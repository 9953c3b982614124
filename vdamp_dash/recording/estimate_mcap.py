"""``vdamp estimate REC.mcap -o OUT.csv``: re-estimate a recording into a CSV file.

With no estimator flag the recording is re-estimated as it was estimated live (recorded
parameters, state and configs: :class:`~.reestimate.Reestimator`); estimator flags start from a
fresh state with the recorded parameters overridden by the flags and the recorded configs
ignored. Called by :mod:`vdamp_dash.estimate_cmd` for a file whose name ends in ``.mcap``.
"""

from __future__ import annotations

import argparse
import csv
import sys

from estimator import EstimatorParams
from vdamp_dash import wire
from vdamp_dash.csvlog import number
from vdamp_dash.errors import CliError, os_message, recording_error
from vdamp_dash.estimate_output import (
    SummaryBuilder,
    describe_reproduction,
    estimate_columns,
    format_summary,
)
from vdamp_dash.estimator_flags import explicit_changes, params_from_args
from vdamp_dash.recording.arrays import _progress, load_samples, pick_device
from vdamp_dash.recording.format import RecordingError
from vdamp_dash.recording.reader import Recording, open_recording
from vdamp_dash.recording.reestimate import Reestimates, Reestimator, gc_paused
from vdamp_dash.recording.repair import problem_note
from vdamp_dash.recording.session import recorded_params

_OPTIONAL_COLUMNS = ("normal_force", "damping_ref", "true_damping")


def run(args: argparse.Namespace, params: EstimatorParams) -> int:
    """``vdamp estimate REC.mcap -o OUT.csv``: re-estimate a recording into a CSV file.

    With no estimator flag the recording is re-estimated as it was estimated live (recorded
    parameters, state and configs); estimator flags start from a fresh state with the recorded
    parameters overridden by the flags and the recorded configs ignored.
    """
    progress = not getattr(args, "no_progress", False)
    try:
        rec = open_recording(args.input)
    except RecordingError as exc:
        raise recording_error(
            exc, "vdamp estimate reads a file as a CSV log when its name does not end in .mcap"
        ) from None
    with rec:
        if rec.problem:
            print(problem_note(rec, args.input), file=sys.stderr)
        device = pick_device(rec, getattr(args, "device", None))
        explicit = explicit_changes(args)
        if explicit:
            base = recorded_params(rec).get(device, EstimatorParams())
            try:
                params = params_from_args(args, base)
            except ValueError as exc:
                raise CliError(str(exc)) from None
        r = Reestimator.for_recording(rec, params, reproduce=not explicit, devices=[device])
        joint = getattr(args, "joint", None)
        summary = SummaryBuilder()
        try:
            rows, left_out = _write_csv(rec, r, device, joint, args.output, progress, summary)
        except OSError as exc:
            raise CliError(os_message(exc, args.output)) from None
        why = f": {load_samples(rec, device).why.reasons()}" if r.rejected else ""
    for w in r.warnings[:5]:
        print(f"warning: {w}", file=sys.stderr)
    for J, n in sorted(left_out.items()):
        which = "the columns' joint count" if joint is None else f"joint {joint}"
        print(
            f"warning: {n:,} samples of {device} with {J} joint{'s' * (J != 1)} (it restarted "
            f"with another joint count) are left out: not {which}"
            + ("; --joint J writes one joint of every sample that has it" if joint is None else ""),
            file=sys.stderr,
        )
    how = (
        describe_reproduction(rec.session, device, r)
        if not explicit
        else "with the given parameters"
    )
    print(
        f"wrote {args.output}: {rows} rows of {device} re-estimated {how}"
        + (f" ({r.rejected} samples rejected{why})" if r.rejected else ""),
        file=sys.stderr,
    )
    print(format_summary(summary.joints(), r._dev[device].params), file=sys.stderr)
    return 0


def _write_csv(
    rec: Recording,
    r: Reestimator,
    device: str,
    joint: int | None,
    output: str,
    progress: bool,
    summary: SummaryBuilder | None = None,
) -> tuple[int, dict[int, int]]:
    """Write the CSV; returns the rows written and, per other joint count, the samples left
    out because they have another joint count than the columns (a device that restarted with
    more or fewer joints: one CSV has one set of columns). ``summary`` gets the rows written."""
    from vdamp_dash.output_file import replacing

    topics = [wire.key(kind, device) for kind in ("sample", "estimate", "config")]
    rows = 0
    left_out: dict[int, int] = {}
    header: list[str] | None = None
    columns: tuple[list[str], list[int], int] | None = None
    with (
        replacing(output) as fh,
        _progress(sum(rec.counts.get(t, 0) for t in topics), "estimating", progress) as bar,
    ):
        writer = csv.writer(fh)

        def emit(blocks: list[Reestimates]) -> None:
            nonlocal rows, header, columns
            for b in blocks:
                J, n = b.out.damping.shape[1], b.out.weights.shape[-1]
                if columns is None:
                    if joint is not None and not 0 <= joint < J:
                        # (samples of a later joint count may have it: see at the end)
                        left_out[J] = left_out.get(J, 0) + len(b)
                        continue
                    js = [joint] if joint is not None else list(range(J))
                    opt = [c for c in _OPTIONAL_COLUMNS if getattr(b.samples[0], c) is not None]
                    per = ["position", "velocity", "torque", *opt, *estimate_columns(n)]
                    suffix = (lambda c, j: c) if len(js) == 1 else (lambda c, j: f"{c}_{j}")
                    header = ["t", "seq", "stamp_ns"] + [suffix(c, j) for j in js for c in per]
                    columns = (opt, js, J)
                    writer.writerow(header)
                opt, js, J0 = columns
                # all joints: the joint count of the columns; one joint: any that has it
                if J != J0 if joint is None else joint >= J:
                    left_out[J] = left_out.get(J, 0) + len(b)
                    continue
                o = b.out
                if summary is not None:
                    summary.add(b.velocity, b.torque, o, r._dev[device].params, js)
                for k, s in enumerate(b.samples):
                    row = [number((b.log_time[k] - rec.start_ns) / 1e9), s.seq, s.stamp_ns]
                    for j in js:
                        row += [number(s.position[j]), number(s.velocity[j]), number(s.torque[j])]
                        for c in opt:
                            v = getattr(s, c)
                            row.append("" if v is None else number(v[j]))
                        row += [
                            number(o.damping[k, j]),
                            number(o.torque_est[k, j]),
                            number(o.forgetting[k, j]),
                        ]
                        row += [number(x) for x in o.weights[k, j]]
                        row += ["" for _ in range(n - o.weights.shape[-1])]
                        row += [
                            number(o.damping_std[k, j]),
                            number(o.error[k, j]),
                            "1" if o.updated[k, j] else "0",
                        ]
                    writer.writerow(row)
                    rows += 1

        for chunk in rec.readable_chunks():
            with gc_paused():
                msgs = [m for m in rec.chunk_messages(chunk) if m.topic in topics]
                emit(r.feed(msgs))
            bar.update(len(msgs))
        emit(r.finish())
        if columns is None and joint is not None and left_out:
            top = max(left_out)
            raise CliError(f"--joint {joint}: {device} has joints 0 to {top - 1}")
        if rows == 0:  # (raised inside: the output is left as it was)
            why = load_samples(rec, device).why
            if why.count >= why.total:  # the reason is that no sample could be read
                raise CliError(f"{rec.name}: {why.describe(device)}")
            raise CliError(f"{rec.name}: no valid sample of {device} to estimate")
    return rows, left_out
