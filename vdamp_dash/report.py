"""``vdamp report FILE -o DIR``: the paper's figures and a summary table from a recording.

For each device and joint with samples (``--device``/``--joint`` to choose), PNG figures like the
paper's Figs. 5 to 10:

====================================  ==================================================================
``<dev>_j<J>_fig5_torque_velocity``   dissipation torque against velocity, with the linear trend line
                                      whose slope is the overall damping (and its NRMSE, eq. 30)
``<dev>_j<J>_fig6_force_velocity``    normal force and velocity against time
``<dev>_j<J>_fig7_torque``            measured and estimated torque, and the error normalised by the
                                      range of the measured torque (%)
``<dev>_j<J>_fig8_coefficients``      the coefficients w1, w2, ... against time
``<dev>_j<J>_fig9_damping``           reference and estimated damping against time
``<dev>_j<J>_fig10_damping_error``    relative damping error (%) where the rig can produce the
                                      reference
====================================  ==================================================================

and a summary table (printed, and written as ``summary.csv`` and ``summary.md``): torque NRMSE
of the estimator (eq. 30, :func:`estimator.nrmse`), the overall damping of the trend line, and the
damping error's median, 95th percentile and maximum against the reference
(:func:`estimator.damping_error_stats`) counted only where the rig can physically produce the
reference: not ``saturated`` (when the samples say) and moving (``|velocity| >=`` :data:`MOVING`,
0.05 rad/s).

The estimates are the recorded ones; without any (or with ``--reestimate``) the samples are
re-estimated (with the recorded parameters and state, or with the estimator flags).

``--csv TOPIC`` (repeatable; a kind like ``sample`` for every device, or ``all``) exports topics
to CSV with the arrays flattened (``velocity_0``, ``weights_0_1``, ``counts_received``, ...).
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import math
import os
import re
import sys
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from estimator import EstimatorParams, damping_error_stats, nrmse
from vdamp_dash import wire
from vdamp_dash.errors import CliError, os_message, recording_error
from vdamp_dash.estimator_flags import explicit_changes, params_from_args
from vdamp_dash.figures import pyplot, save_png
from vdamp_dash.output_file import replacing, writing
from vdamp_dash.recording.arrays import (
    EstimateArrays,
    SampleArrays,
    encoding_of,
    load_estimates,
    load_samples,
)
from vdamp_dash.recording.format import RecordingError
from vdamp_dash.recording.reader import Recording, open_recording
from vdamp_dash.recording.reestimate import reestimate
from vdamp_dash.recording.repair import problem_note
from vdamp_dash.recording.session import recorded_params

HELP = "figures like the paper's (Figs. 5-10) and a summary table from a recording"

#: most points drawn in a scatter plot, and in a line plot (evenly decimated beyond)
MAX_SCATTER = 20_000
MAX_LINE = 50_000
#: below this speed (rad/s) the damping error is not counted (no information; as v_hold)
MOVING = 0.05

SUMMARY_COLUMNS = (
    "device",
    "joint",
    "samples",
    "duration_s",
    "estimates",
    "overall_damping",
    "trend_nrmse_pct",
    "torque_nrmse_pct",
    "damping_err_median_pct",
    "damping_err_p95_pct",
    "damping_err_max_pct",
    "damping_err_count",
)


@dataclass
class JointSummary:
    """One row of the summary table (NaN where a figure does not apply)."""

    device: str
    joint: int
    samples: int
    duration_s: float
    estimates: str
    overall_damping: float
    trend_nrmse_pct: float
    torque_nrmse_pct: float
    damping_err_median_pct: float
    damping_err_p95_pct: float
    damping_err_max_pct: float
    damping_err_count: int

    def row(self) -> list[Any]:
        return [getattr(self, c) for c in SUMMARY_COLUMNS]


# --------------------------------------------------------------------------------------------
# Numbers
# --------------------------------------------------------------------------------------------


def trend_line(velocity: np.ndarray, torque: np.ndarray) -> tuple[float, float, float]:
    """Least-squares line ``tau = D v + c``: the overall damping ``D``, ``c`` and the line's
    NRMSE (eq. 30, %) -- the paper's "overall damping from the torque-velocity trend line"."""
    ok = np.isfinite(velocity) & np.isfinite(torque)
    v, tau = velocity[ok], torque[ok]
    if v.size < 2 or np.ptp(v) == 0 or np.ptp(tau) == 0:
        return math.nan, math.nan, math.nan
    A = np.column_stack([v, np.ones_like(v)])
    (d, c), *_ = np.linalg.lstsq(A, tau, rcond=None)
    return float(d), float(c), nrmse(tau, A @ np.array([d, c]))


def join(samples: SampleArrays, est: EstimateArrays) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(i, k)`` pairing sample ``i`` with the estimate ``k`` of the same ``seq``."""
    index = {int(s): k for k, s in enumerate(est.seq.tolist())}
    pairs = [(i, index[s]) for i, s in enumerate(samples.seq.tolist()) if s in index]
    if not pairs:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    a = np.array(pairs, dtype=np.int64)
    return a[:, 0], a[:, 1]


def producible(samples: SampleArrays, rows: np.ndarray, j: int, moving: float) -> np.ndarray:
    """Where the rig can produce the reference: not saturated (if known) and moving."""
    mask = np.abs(samples.velocity[rows, j]) >= moving
    sat = samples.optional.get("saturated")
    if sat is not None:
        mask &= ~sat[rows, j]
    return mask


def summarise(
    device: str,
    j: int,
    samples: SampleArrays,
    est: EstimateArrays | None,
    how: str,
    moving: float = MOVING,
) -> JointSummary:
    v, tau = samples.velocity[:, j], samples.torque[:, j]
    d, _, trend = trend_line(v, tau)
    torque_pct = med = p95 = mx = math.nan
    count = 0
    if est is not None:
        i, k = join(samples, est)
        if i.size >= 2:
            try:
                torque_pct = nrmse(tau[i], est.torque_est[k, j])
            except ValueError:
                pass
            ref = samples.optional.get("damping_ref")
            if ref is not None:
                mask = producible(samples, i, j, moving)
                try:
                    stats = damping_error_stats(est.damping[k, j], ref[i, j], mask)
                    med, p95, mx, count = (
                        stats["median"],
                        stats["p95"],
                        stats["max"],
                        stats["count"],
                    )
                except ValueError:
                    pass
    # max - min: the messages of a file not written by vdamp need not be in log-time order
    duration = float(np.ptp(samples.t)) if samples.t.size else 0.0
    return JointSummary(
        device, j, int(v.size), duration, how, d, trend, torque_pct, med, p95, mx, count
    )


# --------------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------------


def _every(n: int, most: int) -> slice:
    return slice(None, None, max(1, math.ceil(n / most)))


def figures(
    out_dir: str,
    device: str,
    j: int,
    samples: SampleArrays,
    est: EstimateArrays | None,
    summary: JointSummary,
    moving: float = MOVING,
) -> list[str]:
    """Write the PNG figures of one joint; returns their paths."""
    plt = pyplot()
    prefix = os.path.join(out_dir, f"{device}_j{j}_")
    written: list[str] = []
    t, v, tau = samples.t, samples.velocity[:, j], samples.torque[:, j]

    def save(fig, name: str) -> None:
        path = prefix + name + ".png"
        written.append(save_png(fig, path))

    # Fig. 5: torque against velocity, with the trend line
    fig, ax = plt.subplots(figsize=(6, 4.5))
    s = _every(v.size, MAX_SCATTER)
    ax.scatter(v[s], tau[s], s=2, alpha=0.4, label="measured")
    if math.isfinite(summary.overall_damping):
        xs = np.array([np.nanmin(v), np.nanmax(v)])
        d, c, _ = trend_line(v, tau)
        ax.plot(
            xs,
            d * xs + c,
            "r-",
            label=f"trend: D = {d:.3f} N m s/rad (NRMSE {summary.trend_nrmse_pct:.2f} %)",
        )
    ax.set_xlabel("velocity (rad/s)")
    ax.set_ylabel("dissipation torque (N m)")
    ax.set_title(f"{device} joint {j}: torque against velocity")
    ax.legend(loc="best", fontsize=8)
    ax.grid(True, alpha=0.3)
    save(fig, "fig5_torque_velocity")

    # Fig. 6: normal force and velocity against time
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    s = _every(t.size, MAX_LINE)
    force = samples.optional.get("normal_force")
    if force is not None:
        a1.plot(t[s], force[s, j], lw=0.8)
    else:
        a1.text(0.5, 0.5, "no normal force in the samples", ha="center", transform=a1.transAxes)
    a1.set_ylabel("normal force (N)")
    a1.grid(True, alpha=0.3)
    a2.plot(t[s], v[s], lw=0.8)
    a2.set_ylabel("velocity (rad/s)")
    a2.set_xlabel("time (s)")
    a2.grid(True, alpha=0.3)
    a1.set_title(f"{device} joint {j}: normal force and velocity")
    save(fig, "fig6_force_velocity")

    if est is None:
        return written
    i, k = join(samples, est)
    if i.size == 0:
        return written
    te = t[i]
    s = _every(te.size, MAX_LINE)

    # Fig. 7: measured and estimated torque, normalised error
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    measured, predicted = tau[i], est.torque_est[k, j]
    a1.plot(te[s], measured[s], lw=0.8, label="measured")
    a1.plot(te[s], predicted[s], lw=0.8, label=f"estimated ({summary.estimates})")
    a1.set_ylabel("torque (N m)")
    a1.legend(loc="upper right", fontsize=8)
    a1.grid(True, alpha=0.3)
    span = float(np.nanmax(measured) - np.nanmin(measured)) or 1.0
    a2.plot(te[s], 100.0 * (measured - predicted)[s] / span, lw=0.6)
    a2.set_ylabel("error / range (%)")
    a2.set_xlabel("time (s)")
    a2.grid(True, alpha=0.3)
    a1.set_title(f"{device} joint {j}: torque (NRMSE {summary.torque_nrmse_pct:.2f} %)")
    save(fig, "fig7_torque")

    # Fig. 8: coefficients
    n = est.weights.shape[-1]
    fig, axes = plt.subplots(n, 1, figsize=(8, 2 + 1.6 * n), sharex=True, squeeze=False)
    for q in range(n):
        ax = axes[q, 0]
        ax.plot(te[s], est.weights[k, j, q][s], lw=0.8)
        ax.set_ylabel(f"w{q + 1}")
        ax.grid(True, alpha=0.3)
    axes[-1, 0].set_xlabel("time (s)")
    axes[0, 0].set_title(f"{device} joint {j}: polynomial coefficients")
    save(fig, "fig8_coefficients")

    # Figs. 9 and 10: reference and estimated damping, and the error
    ref = samples.optional.get("damping_ref")
    fig, ax = plt.subplots(figsize=(8, 4))
    if ref is not None:
        ax.plot(te[s], ref[i, j][s], "k-", lw=1.0, label="reference")
    ax.plot(te[s], est.damping[k, j][s], lw=0.8, label=f"estimated ({summary.estimates})")
    ax.set_ylabel("damping (N m s/rad)")
    ax.set_xlabel("time (s)")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(True, alpha=0.3)
    lo, hi = np.nanpercentile(est.damping[k, j], [1, 99]) if k.size else (0, 1)
    if ref is not None:
        lo, hi = min(lo, np.nanmin(ref[i, j])), max(hi, np.nanmax(ref[i, j]))
    pad = 0.1 * (hi - lo) + 1e-9
    ax.set_ylim(lo - pad, hi + pad)
    ax.set_title(f"{device} joint {j}: damping")
    save(fig, "fig9_damping")

    if ref is not None:
        fig, ax = plt.subplots(figsize=(8, 4))
        mask = producible(samples, i, j, moving) & (ref[i, j] > 0)
        rel = np.full(i.size, np.nan)
        rel[mask] = 100.0 * np.abs(est.damping[k, j][mask] - ref[i, j][mask]) / ref[i, j][mask]
        ax.plot(te[s], rel[s], lw=0.6)
        ax.set_ylabel("|D_est - D_ref| / D_ref (%)")
        ax.set_xlabel("time (s)")
        ax.set_ylim(
            0, max(10.0, float(np.nanpercentile(rel, 99)) if np.isfinite(rel).any() else 10.0)
        )
        ax.grid(True, alpha=0.3)
        ax.set_title(
            f"{device} joint {j}: damping error (median {summary.damping_err_median_pct:.1f} %, "
            f"p95 {summary.damping_err_p95_pct:.1f} %)"
        )
        save(fig, "fig10_damping_error")
    return written


# --------------------------------------------------------------------------------------------
# CSV export
# --------------------------------------------------------------------------------------------


def flatten(obj: Any, prefix: str = "", out: dict[str, Any] | None = None) -> dict[str, Any]:
    """``{"velocity": [1, 2], "counts": {"received": 3}}`` -> ``velocity_0, velocity_1,
    counts_received``; booleans as 0/1."""
    out = {} if out is None else out
    if isinstance(obj, dict):
        for k, v in obj.items():
            flatten(v, f"{prefix}_{k}" if prefix else str(k), out)
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            flatten(v, f"{prefix}_{i}" if prefix else str(i), out)
    elif isinstance(obj, bool):
        out[prefix] = int(obj)
    else:
        out[prefix] = "" if obj is None else obj
    return out


def csv_topics(rec: Recording, wanted: Iterable[str]) -> list[str]:
    """Topics named by ``--csv`` values: a topic, a kind (every device), or ``all``."""
    topics: list[str] = []
    for w in wanted:
        if w == "all":
            found = rec.topics
        elif w in rec.counts:
            found = [w]
        else:
            suffix = wire.key(w, "x").split("/", 2)[2] if w in wire.KINDS else w
            found = [
                t
                for t in rec.topics
                if t.startswith(wire.PREFIX + "/") and t.endswith("/" + suffix)
            ]
        if not found:
            raise CliError(
                f"--csv {w}: no such topic in {rec.name} (topics: {', '.join(rec.topics)})"
            )
        topics += [t for t in found if t not in topics]
    return topics


#: longest CSV file name made from a topic (without the hash and ``.csv``)
MAX_NAME = 100


def csv_name(topic: str) -> str:
    """The CSV file name of ``topic``: ``vdamp/rig1/sample`` -> ``vdamp_rig1_sample.csv``.

    Characters outside ``[A-Za-z0-9._-]`` become ``_``; a name that had others than ``/``, that
    starts with a dot or is longer than :data:`MAX_NAME` is cut to it and gets a short hash of
    the whole topic, so that different topics keep different names.
    """
    name = re.sub(r"[^A-Za-z0-9._-]", "_", topic)
    if name == topic.replace("/", "_") and 0 < len(name) <= MAX_NAME and name[0] != ".":
        return name + ".csv"
    if not name or name[0] == ".":
        name = "_" + name
    return f"{name[:MAX_NAME]}-{_digest(topic)}.csv"


def _digest(topic: str) -> str:
    return hashlib.sha1(topic.encode("utf-8", "surrogatepass")).hexdigest()[:10]


def shown(topic: str) -> str:
    """``topic`` as printed: quoted if it holds unprintable characters, cut if very long."""
    text = topic if topic.isprintable() else repr(topic)
    return text if len(text) <= 120 else text[:100] + f"... ({len(topic)} characters)"


def _flat_message(data: bytes) -> dict[str, Any] | None:
    """A message's JSON :func:`flatten`-ed; None if it is not JSON, or nested deeper than the
    parser (and :func:`flatten`) can go."""
    try:
        return flatten(json.loads(data))
    except (ValueError, RecursionError):
        return None


def export_csv(rec: Recording, topic: str, path: str) -> tuple[int, int]:
    """Write every JSON message of ``topic`` as a CSV row; returns the rows written and the
    messages left out because they are not JSON. Raises CliError if the file cannot be written."""
    columns: dict[str, None] = {}
    skipped = 0
    for m in rec.messages([topic]):
        flat = _flat_message(m.data)
        if flat is None:
            skipped += 1
            continue
        for k in flat:
            columns.setdefault(k)
    names = list(columns)
    rows = 0
    with writing(path), replacing(path) as fh:  # a failed run keeps the file it would replace
        w = csv.writer(fh)
        w.writerow(["log_time_ns", "t", *names])
        for m in rec.messages([topic]):
            flat = _flat_message(m.data)
            if flat is None:
                continue
            t = (m.log_time - rec.start_ns) / 1e9
            w.writerow([m.log_time, f"{t:.6f}", *(flat.get(c, "") for c in names)])
            rows += 1
    return rows, skipped


# --------------------------------------------------------------------------------------------
# Summary output
# --------------------------------------------------------------------------------------------


def _cell(x: Any) -> str:
    if isinstance(x, float):
        return "n/a" if not math.isfinite(x) else f"{x:.3f}" if abs(x) < 1e4 else f"{x:.4g}"
    return str(x)


def write_summary(rows: list[JointSummary], out_dir: str) -> str:
    """``summary.csv`` and ``summary.md`` in ``out_dir``; returns the markdown table."""
    path = os.path.join(out_dir, "summary.csv")
    with writing(path), replacing(path) as fh:
        w = csv.writer(fh)
        w.writerow(SUMMARY_COLUMNS)
        for r in rows:
            w.writerow(
                ["" if isinstance(x, float) and not math.isfinite(x) else x for x in r.row()]
            )
    head = "| " + " | ".join(SUMMARY_COLUMNS) + " |"
    sep = "|" + "|".join("---" for _ in SUMMARY_COLUMNS) + "|"
    lines = [head, sep] + ["| " + " | ".join(_cell(x) for x in r.row()) + " |" for r in rows]
    table = "\n".join(lines)
    path = os.path.join(out_dir, "summary.md")
    with writing(path), replacing(path) as fh:
        fh.write(table + "\n")
    return table


# --------------------------------------------------------------------------------------------
# vdamp report
# --------------------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from vdamp_dash.estimator_flags import add_estimator_arguments

    parser.add_argument("file", help="an MCAP recording")
    parser.add_argument("-o", "--output", required=True, metavar="DIR", help="folder to write to")
    parser.add_argument(
        "--device",
        action="append",
        default=None,
        metavar="D",
        help="only this device (repeatable; default every device with samples)",
    )
    parser.add_argument(
        "--joint",
        type=int,
        action="append",
        default=None,
        metavar="J",
        help="only this joint (repeatable; default every joint)",
    )
    parser.add_argument(
        "--csv",
        action="append",
        default=None,
        metavar="TOPIC",
        help="also export TOPIC to CSV (a key expression, a kind such as sample, "
        "or all; repeatable)",
    )
    parser.add_argument(
        "--reestimate", action="store_true", help="re-estimate even if the recording has estimates"
    )
    parser.add_argument("--no-figures", action="store_true", help="only the summary (and CSV)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_estimator_arguments(parser)
    from vdamp_dash.ros.estimate import add_bag_arguments  # issue 23: ROS 2 bags

    add_bag_arguments(parser, joint=False)


def run(args: argparse.Namespace) -> int:
    progress = not args.no_progress
    from vdamp_dash.ros import bag

    if bag.is_bag(args.file):  # issue 23: a rosbag2 folder or a ROS 2 MCAP
        from vdamp_dash.ros import report_bag

        b = report_bag.prepare(args)
        rows = [summarise(b.device, j, b.samples, b.est, "estimated") for j in range(len(b.names))]
        written = (
            []
            if args.no_figures
            else [
                path
                for j, s in enumerate(rows)
                for path in figures(args.output, b.device, j, b.samples, b.est, s)
            ]
        )
        print(write_summary(rows, args.output))
        print(b.footer(len(written), args.output), file=sys.stderr)
        return 0
    try:
        rec = open_recording(args.file)
    except RecordingError as exc:
        raise recording_error(
            exc,
            "vdamp report reads MCAP recordings; vdamp estimate FILE.csv estimates a CSV log, "
            "and vdamp record records one while vdamp play-csv FILE --device D streams it",
        ) from None
    if os.path.exists(args.output) and not os.path.isdir(args.output):
        raise CliError(
            f"-o {args.output}: is a file; -o names the folder the figures, summary.csv and "
            "summary.md (and --csv exports) are written to"
        )
    try:
        os.makedirs(args.output, exist_ok=True)
    except OSError as exc:
        raise CliError(f"-o {os_message(exc, args.output)}") from None
    with rec:
        if rec.problem:
            print(problem_note(rec, args.file), file=sys.stderr)
        with_samples = [d for d in rec.devices if rec.counts.get(wire.sample_key(d))]
        devices = args.device or with_samples
        for d in devices:
            if d not in with_samples:
                raise CliError(
                    f"--device {d}: no samples of it in {rec.name} "
                    f"(devices with samples: {', '.join(with_samples) or 'none'})"
                )
        exported = 0
        if args.csv:
            names: set[str] = set()
            for topic in csv_topics(rec, args.csv):
                name = csv_name(topic)
                if name in names:  # another topic made the same name: tell them apart
                    name = f"{name.removesuffix('.csv')}-{_digest(topic)}.csv"
                names.add(name)
                path = os.path.join(args.output, name)
                n, skipped = export_csv(rec, topic, path)
                exported += n
                print(f"wrote {path}: {n:,} row{'' if n == 1 else 's'}", file=sys.stderr)
                if skipped:
                    print(
                        f"warning: {shown(topic)}: {skipped:,} of its "
                        f"{skipped + n:,} messages are not JSON (message encoding "
                        f"{encoding_of(rec, topic)}) and are not in {path}",
                        file=sys.stderr,
                    )
        if not devices:
            if args.csv:
                if not exported and rec.message_count:
                    raise CliError(f"{rec.name}: no message of the topics asked for is JSON")
                return 0
            raise CliError(f"{rec.name}: the recording holds no samples")
        explicit = explicit_changes(args)
        need = [
            d
            for d in devices
            if args.reestimate or explicit or not rec.counts.get(wire.estimate_key(d))
        ]
        re_est: dict[str, EstimateArrays] = {}
        if need:
            params = None
            if explicit:
                base = next(iter(recorded_params(rec).values()), EstimatorParams())
                try:
                    params = params_from_args(args, base)
                except ValueError as exc:  # naming the flag, as every command does
                    raise CliError(str(exc)) from None
            re_est, r = reestimate(
                rec, params, reproduce=not explicit, devices=need, progress=progress
            )
            for w in r.warnings[:5]:
                print(f"warning: {w}", file=sys.stderr)
        rows: list[JointSummary] = []
        written: list[str] = []
        unreadable: list[str] = []  # devices none of whose samples could be read, and why
        joint_counts: dict[str, int] = {}
        for d in devices:
            samples = load_samples(rec, d, progress=progress)
            if samples.joints == 0:
                unreadable.append(samples.why.describe(d))
                continue
            if samples.rejected:
                print(f"warning: {rec.name}: {samples.why.describe(d)}", file=sys.stderr)
            if d in need:
                est, how = re_est.get(d), "re-estimated"
            else:
                est, how = load_estimates(rec, d, progress=progress), "recorded"
            joint_counts[d] = samples.joints
            # --joint J: of every device that has a joint J
            joints = [j for j in args.joint or range(samples.joints) if 0 <= j < samples.joints]
            for j in joints:
                summary = summarise(d, j, samples, est, how)
                rows.append(summary)
                if not args.no_figures:
                    written += figures(args.output, d, j, samples, est, summary)
        if unreadable and not rows:
            raise CliError(f"{rec.name}: " + "; ".join(unreadable))
        for j in args.joint or ():
            if not any(0 <= j < n for n in joint_counts.values()):
                have = ", ".join(f"{d} joints 0 to {n - 1}" for d, n in joint_counts.items())
                problem = f"--joint {j}: no device has it ({have})"
                if not rows:
                    raise CliError(problem)
                print(f"warning: {problem}", file=sys.stderr)
        for text in unreadable:
            print(f"warning: {rec.name}: {text}; it is not in the report", file=sys.stderr)
        table = write_summary(rows, args.output)
    print(table)
    print(
        f"wrote {len(written)} figures, summary.csv and summary.md to {args.output}",
        file=sys.stderr,
    )
    return 0
