"""``vdamp bench pipeline``: the simulator and the estimator over Zenoh, as separate processes.

For each number of joints J the bench opens a Zenoh router on a free loopback port, starts
``vdamp estimator`` and ``vdamp sim --joints J`` as subprocesses connected to it (multicast
off, so nothing else on the machine interferes), and watches the wire from this third process:
it subscribes to ``vdamp/D/sample`` and ``vdamp/D/estimate`` and timestamps every arrival.

Reported per J, over ``--duration`` seconds after a ``--warmup`` (counted from the first sample):

- loss: samples and estimates missing from the ``seq`` range seen (and the services' own
  ``dropped`` / ``missing`` / ``late`` counts);
- latency: estimate arrival minus sample arrival, both seen by this process (p50, p99, max);
- CPU: the simulator's and the estimator's user + system time over the window, in % of one core
  (from ``/proc/<pid>/stat``), and this process's (the hub: the Zenoh router both connect to,
  which forwards every message, and the subscribers that timestamp them), which shares the
  same cores;
- stop: how long each service took to exit after SIGTERM.

Besides the table (stdout) and ``--json``, one PNG figure, ``DIR/latency-cpu.png`` (``--out DIR``,
default ``out/bench-pipeline``; :func:`plot_results`), has a row per J: on the left the latency
distribution of the estimator case and of the bare-relay baseline as exceedance curves (the
fraction of estimates at least ``x`` ms late, log-log, so that p50 and the p99 tail are both
legible) with the issue's targets, p50 <= 0.3 ms and p99 <= 1 ms, as a shaded region a curve
meeting them stays out of, and the loss in the legend; on the right the CPU % of each process
(sim, estimator or relay, hub) as bars. For the figure, each case keeps its latencies as counts
in fixed log bins (:func:`latency_histogram`: 2.8 kB whatever the duration).

Wall-clock figures depend on the machine (and what else runs on it); the bench prints them, the
tests never assert on them.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from array import array
from dataclasses import asdict, dataclass, field
from types import SimpleNamespace
from typing import Any

import numpy as np
import numpy.typing as npt
import zenoh

from vdamp_dash import wire
from vdamp_dash.errors import CliError
from vdamp_dash.figures import out_folder_problem, pyplot, save_png
from vdamp_dash.live.zenoh_conf import free_tcp_endpoint, make_config

_TICK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100

#: Edges of the latency histogram each case keeps, ms: 0, then 1 us to 10 s in 50 log-spaced bins
#: a decade (each 4.7 % wider than the one before).
LATENCY_EDGES_MS = np.concatenate([[0.0], np.logspace(-3, 4, 7 * 50 + 1)])

#: The issue's targets for the latency (estimate arrival minus sample arrival): (quantile, ms).
LATENCY_TARGETS_MS = ((0.50, 0.3), (0.99, 1.0))

#: The figure's file name in ``--out``.
FIGURE = "latency-cpu.png"
#: how long (s) the estimator (or relay) process may take to subscribe: it imports numpy, numba
#: and Zenoh and loads its kernel first, which takes tens of seconds on a loaded machine
START_S = 120.0


def add_pipeline_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--duration", type=float, default=600.0, help="measured seconds per case (default 600)"
    )
    parser.add_argument(
        "--joints", default="1,100", help="comma-separated numbers of joints (default 1,100)"
    )
    parser.add_argument("--rate", type=float, default=1000.0, help="sample rate, Hz (default 1000)")
    parser.add_argument(
        "--warmup",
        type=float,
        default=3.0,
        help="seconds from the first sample to the start of the measurement (default 3)",
    )
    parser.add_argument(
        "--no-truth", action="store_true", help="the simulator leaves the ground truth out"
    )
    parser.add_argument(
        "--baseline",
        type=float,
        default=60.0,
        metavar="S",
        help="seconds of the baseline per J: a bare Python Zenoh relay in place of the "
        "estimator (default 60; 0: none)",
    )
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    parser.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help="a zenoh configuration file for every process of the bench (the services, the "
        "router and watcher), e.g. to measure zenoh's low-latency transport",
    )
    parser.add_argument(
        "--out",
        default="out/bench-pipeline",
        metavar="DIR",
        help=f"folder for the figure, {FIGURE} (default out/bench-pipeline)",
    )


def latency_histogram(lat_ms: npt.ArrayLike) -> npt.NDArray[np.int64]:
    r"""Counts of the latencies ``lat_ms`` (ms) in the fixed log bins of :data:`LATENCY_EDGES_MS`.

    With the edges :math:`0 = e_0 < e_1 < \dots < e_{M-1}`, ``counts[0]`` holds the negative
    values (an estimate timestamped before its sample by the watcher, whose two subscriptions run
    on different threads), ``counts[k]`` those in :math:`[e_{k-1}, e_k)` (``counts[1]``: from 0 to
    1 us) and ``counts[M]`` those from :math:`e_{M-1}` (10 s) on; NaN are left out.

    This, not the values, is what a case keeps of its latencies: :math:`M + 1` integers (2.8 kB)
    whatever the duration, where J=100 for 600 s at 1 kHz measures 600 000 of them. No value is
    dropped (unlike a reservoir sample, the tail is complete); what is lost is only where inside
    its bin, at most 4.7 % wide, a value lies. The table's percentiles are computed from the
    values themselves.
    """
    x = np.asarray(lat_ms, dtype=np.float64).ravel()
    x = x[~np.isnan(x)]
    idx = np.searchsorted(LATENCY_EDGES_MS, x, side="right")
    return np.bincount(idx, minlength=LATENCY_EDGES_MS.size + 1).astype(np.int64)


def _empty_histogram() -> npt.NDArray[np.int64]:
    return np.zeros(LATENCY_EDGES_MS.size + 1, dtype=np.int64)


def exceedance(
    counts: npt.NDArray[np.int64],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    r"""The exceedance curve of a :func:`latency_histogram`: edges ``x`` (ms) and the fraction
    ``y`` of the latencies at or above each,

    .. math:: y_j = P(X \ge e_j) = \frac{1}{N} \sum_{k > j} c_k ,

    exact at the edges (the binning limits where the curve is known, not its values). Between two
    edges the true curve lies between their ``y``; drawn as steps from each edge on
    (``drawstyle="steps-post"``), the curve is never below the measurement: a latency is never
    shown smaller than it was.

    Trimmed for a log axis, to the edges from the one below the smallest value of at least 1 us
    (so the curve starts below 1 when some values are negative or under 1 us: the legend of
    :func:`draw_results` counts them) to the last with some value at or above it; both empty when
    no value is 1 us or more.
    """
    counts = np.asarray(counts, dtype=np.int64)
    n = int(counts.sum())
    if n == 0:
        return np.empty(0), np.empty(0)
    above = np.cumsum(counts[::-1])[::-1][1:]  # above[j] = sum(counts[j+1:]), j = 0..M-1
    if above[1] == 0:
        return np.empty(0), np.empty(0)
    lo = int(np.nonzero(counts[2:])[0][0]) + 1  # counts[lo + 1]: the first bin from 1 us with some
    hi = int(np.nonzero(above)[0][-1])
    return LATENCY_EDGES_MS[lo : hi + 1].copy(), above[lo : hi + 1] / n


@dataclass
class CaseResult:
    case: str  # "estimator", or "relay" (the baseline)
    joints: int
    duration_s: float
    samples: int
    lost_samples: int
    estimates: int
    lost_estimates: int
    latency_p50_ms: float
    latency_p99_ms: float
    latency_max_ms: float
    sim_cpu_pct: float
    estimator_cpu_pct: float
    hub_cpu_pct: float  # this process: the router both services connect to, and the watcher
    sim_late: int
    sim_dropped: int
    est_dropped: int
    est_missing: int
    est_rejected: int
    est_p50_ms: float | None
    est_p99_ms: float | None
    sim_stop_s: float
    estimator_stop_s: float
    # the latencies as counts in fixed log bins (latency_histogram), for the figure; not in --json
    latency_counts: npt.NDArray[np.int64] = field(
        default_factory=_empty_histogram, repr=False, compare=False
    )


def _seq_of(payload: bytes) -> int:
    """``seq`` of a vdamp payload (the services write it first; fall back on a full parse)."""
    i = payload.find(b'"seq":', 0, 64)
    if i >= 0:
        j = payload.find(b",", i)
        try:
            return int(payload[i + 6 : j])
        except ValueError:
            pass
    return int(json.loads(payload)["seq"])


class _Arrivals:
    """``(seq, arrival ns)`` of one key, appended by a Zenoh callback (cheap: no decoding)."""

    def __init__(self) -> None:
        self.seq = array("q")
        self.t = array("q")
        self.recording = False
        self.first = threading.Event()  # set by the first arrival

    def __call__(self, sample: zenoh.Sample) -> None:
        now = time.monotonic_ns()
        if not self.first.is_set():  # (a flag read: set() takes a lock at every sample)
            self.first.set()
        if self.recording:
            self.seq.append(_seq_of(sample.payload.to_bytes()))
            self.t.append(now)


def _cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _TICK  # utime, stime


def _vdamp(*args: str) -> list[str]:
    return [sys.executable, "-m", "vdamp_dash.cli", *args]


def _terminate(proc: subprocess.Popen[bytes]) -> float:
    t0 = time.monotonic()
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return time.monotonic() - t0


def run_case(
    joints: int,
    duration: float,
    rate: float,
    warmup: float,
    truth: bool = True,
    case: str = "estimator",
    zenoh_config: str | None = None,
) -> CaseResult:
    """One case: ``vdamp sim`` and ``vdamp estimator`` (or, for ``case="relay"``, the bare
    relay of :mod:`vdamp_dash.bench.relay`) watched from this process."""
    device = f"bench{joints}"
    endpoint = free_tcp_endpoint()
    net = ["--connect", endpoint, "--no-multicast", "--log-level", "warning"]
    if zenoh_config is not None:
        net += ["--zenoh-config", zenoh_config]
    samples, estimates = _Arrivals(), _Arrivals()
    statuses: dict[str, dict[str, Any]] = {}

    def on_status(sample: zenoh.Sample) -> None:
        try:
            st = wire.decode_status(sample.payload.to_bytes())
        except wire.WireError:
            return
        statuses[st.service] = st.to_dict()

    hub_conf = make_config(
        mode="router", listen=[endpoint], config_file=zenoh_config, multicast=False
    )
    with zenoh.open(hub_conf) as hub:
        subs = [
            hub.declare_subscriber(
                wire.sample_key(device), zenoh.handlers.Callback(samples, indirect=False)
            ),
            hub.declare_subscriber(
                wire.estimate_key(device), zenoh.handlers.Callback(estimates, indirect=False)
            ),
            hub.declare_subscriber(wire.status_key(device), on_status),
        ]
        probe = hub.declare_publisher(
            wire.sample_key(device), allowed_destination=zenoh.Locality.REMOTE
        )
        if case == "relay":
            cmd = [sys.executable, "-m", "vdamp_dash.bench.relay", "--device", device, *net]
        else:
            cmd = _vdamp("estimator", "--device", device, *net)
        est = subprocess.Popen(cmd)
        sim_proc = None
        try:
            deadline = time.monotonic() + START_S
            while not probe.matching_status.matching:  # the estimator has subscribed
                if est.poll() is not None:
                    raise RuntimeError(f"{case} exited before it subscribed to the samples")
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{case} did not subscribe to the samples in {START_S:g} s")
                time.sleep(0.05)
            probe.undeclare()
            sim_args = ["--device", device, "--joints", str(joints), "--rate", str(rate)]
            if not truth:
                sim_args.append("--no-truth")
            sim_proc = subprocess.Popen(_vdamp("sim", *sim_args, *net))
            # the warm-up counts from the first sample: a loaded machine's sim takes seconds
            # to start publishing, which is not the pipeline's warm-up
            deadline = time.monotonic() + START_S
            while not samples.first.wait(0.1):
                if sim_proc.poll() is not None:
                    raise RuntimeError("vdamp sim exited before its first sample")
                if time.monotonic() > deadline:
                    raise RuntimeError(f"no sample from vdamp sim in {START_S:g} s")
            time.sleep(warmup)
            if sim_proc.poll() is not None or est.poll() is not None:
                raise RuntimeError("a service exited during the warm-up")
            counts0 = {k: dict(v.get("counts", {})) for k, v in statuses.items()}
            cpu0 = (_cpu_seconds(sim_proc.pid), _cpu_seconds(est.pid), time.process_time())
            t0 = time.monotonic()
            samples.recording = estimates.recording = True
            _sleep_with_progress(duration, joints)
            samples.recording = estimates.recording = False
            elapsed = time.monotonic() - t0
            cpu1 = (_cpu_seconds(sim_proc.pid), _cpu_seconds(est.pid), time.process_time())
            time.sleep(1.5)  # the last statuses
            counts1 = {k: dict(v.get("counts", {})) for k, v in statuses.items()}
            last_est = statuses.get("estimator", {})
        finally:
            sim_stop = _terminate(sim_proc) if sim_proc is not None else float("nan")
            est_stop = _terminate(est)
        for s in subs:
            s.undeclare()

    def delta(service: str, name: str) -> int:
        return int(counts1.get(service, {}).get(name, 0) - counts0.get(service, {}).get(name, 0))

    s_seq = np.frombuffer(samples.seq, dtype=np.int64)
    s_t = np.frombuffer(samples.t, dtype=np.int64)
    e_seq = np.frombuffer(estimates.seq, dtype=np.int64)
    e_t = np.frombuffer(estimates.t, dtype=np.int64)
    lost_s = _lost(s_seq)
    # estimates: the range of the samples seen, less the last few still in flight at the end
    lost_e = _lost(e_seq, s_seq.min(), e_seq.max()) if e_seq.size and s_seq.size else 0
    arrive = dict(zip(s_seq.tolist(), s_t.tolist(), strict=True))
    lat = np.array(
        [t - arrive[k] for k, t in zip(e_seq.tolist(), e_t.tolist(), strict=True) if k in arrive],
        dtype=np.float64,
    )
    lat_ms = lat / 1e6 if lat.size else np.array([np.nan])
    lat_est = last_est.get("latency_ms") or {}
    return CaseResult(
        case=case,
        joints=joints,
        duration_s=round(elapsed, 1),
        samples=int(s_seq.size),
        lost_samples=lost_s,
        estimates=int(e_seq.size),
        lost_estimates=lost_e,
        latency_p50_ms=round(float(np.percentile(lat_ms, 50)), 3),
        latency_p99_ms=round(float(np.percentile(lat_ms, 99)), 3),
        latency_max_ms=round(float(np.max(lat_ms)), 3),
        sim_cpu_pct=round(100 * (cpu1[0] - cpu0[0]) / elapsed, 1),
        estimator_cpu_pct=round(100 * (cpu1[1] - cpu0[1]) / elapsed, 1),
        hub_cpu_pct=round(100 * (cpu1[2] - cpu0[2]) / elapsed, 1),
        sim_late=delta("sim", "late"),
        sim_dropped=delta("sim", "dropped"),
        est_dropped=delta("estimator", "dropped"),
        est_missing=delta("estimator", "missing"),
        est_rejected=delta("estimator", "rejected"),
        est_p50_ms=lat_est.get("p50"),
        est_p99_ms=lat_est.get("p99"),
        sim_stop_s=round(sim_stop, 2),
        estimator_stop_s=round(est_stop, 2),
        latency_counts=latency_histogram(lat / 1e6),
    )


def sleep_jitter(period: float = 1e-3, n: int = 3000) -> tuple[float, float]:
    """How late this machine wakes a thread sleeping to absolute deadlines ``period`` apart
    (p50, p99 in ms): the floor of every real-time figure here."""
    late = []
    t0 = time.monotonic_ns()
    step = round(period * 1e9)
    for k in range(1, n + 1):
        deadline = t0 + k * step
        wait = (deadline - time.monotonic_ns()) / 1e9
        if wait > 0:
            time.sleep(wait)
        late.append(time.monotonic_ns() - deadline)
    p50, p99 = np.percentile(np.array(late, dtype=np.float64) / 1e6, [50, 99])
    return round(float(p50), 3), round(float(p99), 3)


def _lost(seq: np.ndarray, lo: int | None = None, hi: int | None = None) -> int:
    if seq.size == 0:
        return 0
    lo = int(seq.min()) if lo is None else int(lo)
    hi = int(seq.max()) if hi is None else int(hi)
    inside = np.unique(seq[(seq >= lo) & (seq <= hi)])
    return int((hi - lo + 1) - inside.size)


def _sleep_with_progress(duration: float, joints: int) -> None:
    end = time.monotonic() + duration
    shown = -1
    stop = threading.Event()
    while (left := end - time.monotonic()) > 0:
        minute = int(left // 60)
        if duration >= 120 and minute != shown:
            print(f"  J={joints}: {left:.0f} s to go", file=sys.stderr, flush=True)
            shown = minute
        stop.wait(min(left, 1.0))


_COLUMNS = (
    ("case", "case", "{}"),
    ("J", "joints", "{}"),
    ("s", "duration_s", "{:.0f}"),
    ("samples", "samples", "{}"),
    ("lost s/e", None, None),
    ("latency p50/p99/max ms", None, None),
    ("sim CPU %", "sim_cpu_pct", "{:.1f}"),
    ("est. CPU %", "estimator_cpu_pct", "{:.1f}"),
    ("hub CPU %", "hub_cpu_pct", "{:.1f}"),
    ("in est. p50/p99 ms", None, None),
    ("late", "sim_late", "{}"),
    ("dropped s/e", None, None),
    ("stop s", None, None),
)


def format_table(results: list[CaseResult]) -> str:
    """The results as a Markdown table (what goes into the README)."""
    header = [c[0] for c in _COLUMNS]
    rows = []
    for r in results:
        cells = []
        for title, attr, fmt in _COLUMNS:
            if attr is not None:
                cells.append(fmt.format(getattr(r, attr)))
            elif title.startswith("lost"):
                cells.append(f"{r.lost_samples}/{r.lost_estimates}")
            elif title.startswith("latency"):
                cells.append(
                    f"{r.latency_p50_ms:.3f}/{r.latency_p99_ms:.3f}/{r.latency_max_ms:.2f}"
                )
            elif title.startswith("in est."):
                p50, p99 = r.est_p50_ms, r.est_p99_ms
                cells.append(
                    "-" if p50 is None or r.case != "estimator" else f"{p50:.3f}/{p99:.3f}"
                )
            elif title.startswith("dropped"):
                cells.append(f"{r.sim_dropped}/{r.est_dropped + r.est_missing}")
            else:
                cells.append(f"{r.sim_stop_s:.2f}/{r.estimator_stop_s:.2f}")
        rows.append(cells)
    widths = [max(len(h), *(len(row[i]) for row in rows)) for i, h in enumerate(header)]

    def line(cells: list[str]) -> str:
        return "| " + " | ".join(c.rjust(w) for c, w in zip(cells, widths, strict=True)) + " |"

    sep = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join([line(header), sep, *(line(r) for r in rows)])


_CASE_STYLE = {
    # case: (legend name, colour)
    "estimator": ("estimator", "C0"),
    "relay": ("bare relay (baseline)", "C1"),
}
_PROCESSES = (
    ("sim_cpu_pct", "sim"),
    ("estimator_cpu_pct", "estimator\n(relay in baseline)"),
    ("hub_cpu_pct", "hub\n(router + watcher)"),
)


def _quantile_label(y: float, _pos: object = None) -> str:
    """A tick of the exceedance axis: the fraction, and the percentile it marks."""
    if y >= 1:
        return "1"
    return f"{y:g} (p{100 * (1 - y):.10g})"


def draw_results(results: list[CaseResult], subtitle: str = "") -> Any:
    """The figure of ``results`` (a matplotlib Figure; nothing is written).

    One row per number of joints J, in the order of ``results``:

    - left, the latency of each case (estimate arrival minus sample arrival at the watcher, ms) as
      the exceedance curve of :func:`exceedance`, log-log: the fraction of estimates at least ``x``
      late, so p50 is where the curve crosses 0.5 and p99 where it crosses 0.01. The issue's
      targets (:data:`LATENCY_TARGETS_MS`) are shaded: target ``(q, t)`` forbids the region
      ``x > t, y > 1 - q``, so a curve meeting every target stays out of the red. A cross marks
      each case's largest latency (at ``1/N``). The legend gives each case's p50/p99/max (from the
      values, as in the table), count and loss. The x axis is shared by the rows;
    - right, the CPU of each process over the case's window, in % of one core, a bar per case.
    """
    plt = pyplot()
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter

    joints = list(dict.fromkeys(r.joints for r in results))
    rows = max(len(joints), 1)
    fig, axes = plt.subplots(
        rows, 2, figsize=(12.5, 4.4 * rows), squeeze=False, width_ratios=(2.1, 1), sharex="col"
    )
    curves = {(r.case, r.joints): exceedance(r.latency_counts) for r in results}
    xs = [x for x, _ in curves.values() if x.size]
    targets_ms = [t for _, t in LATENCY_TARGETS_MS]
    if xs:
        x_lo = min(min(float(x[0]) for x in xs), *targets_ms) / 1.5
        x_hi = max(max(float(x[-1]) for x in xs), *targets_ms) * 1.5
    else:
        x_lo, x_hi = min(targets_ms) / 10, max(targets_ms) * 10
    most = max([int(r.latency_counts.sum()) for r in results] + [1000])
    y_lo = 10 ** np.floor(np.log10(0.5 / most))
    ticks = [0.5] + [10.0**-k for k in range(1, int(-np.log10(y_lo)) + 1)]

    for row, j in enumerate(joints):
        lat_ax, cpu_ax = axes[row]
        cases = [r for r in results if r.joints == j]
        missed = "misses a target: " + ", ".join(
            f"p{100 * q:g} \u2264 {t:g} ms" for q, t in LATENCY_TARGETS_MS
        )
        for i, (q, t) in enumerate(LATENCY_TARGETS_MS):
            lat_ax.fill_between(
                [t, x_hi * 10],
                1 - q,
                10,
                color="tab:red",
                alpha=0.1,
                lw=0,
                label=None if i else f"a curve in here {missed}",
            )
            lat_ax.plot([t], [1 - q], marker="o", mfc="none", color="tab:red", ms=7, gid="target")
            lat_ax.annotate(
                f"target p{100 * q:g} \u2264 {t:g} ms",
                (t, 1 - q),
                xytext=(6, 4),
                textcoords="offset points",
                color="tab:red",
                fontsize=8,
                bbox={"boxstyle": "square,pad=0.1", "fc": "white", "ec": "none", "alpha": 0.7},
            )
        for r in cases:
            name, colour = _CASE_STYLE.get(r.case, (r.case, "C2"))
            x, y = curves[(r.case, r.joints)]
            n = int(r.latency_counts.sum())
            negative, tiny = int(r.latency_counts[0]), int(r.latency_counts[1])
            label = (
                f"{name}: p50 {r.latency_p50_ms:.3f}, p99 {r.latency_p99_ms:.3f}, "
                f"max {r.latency_max_ms:.2f} ms\n"
                f"{n} estimates in {r.duration_s:g} s; lost {r.lost_samples} samples, "
                f"{r.lost_estimates} estimates"
            )
            if negative or tiny:
                label += (
                    f"\n{negative} seen before their sample, {tiny} within 1 \u00b5s of it "
                    "(the curve starts below 1)"
                )
            if n == 0:
                label = f"{name}: no latency measured; lost {r.lost_samples} samples, "
                label += f"{r.lost_estimates} estimates"
            lat_ax.plot(x, y, drawstyle="steps-post", color=colour, lw=1.6, label=label, gid=r.case)
            if n:  # the largest value, exact: at most 1/n of the estimates are as late
                lat_ax.plot(
                    [r.latency_max_ms],
                    [1 / n],
                    marker="x",
                    color=colour,
                    ms=6,
                    ls="",
                    gid=f"max-{r.case}",
                )
        lat_ax.set_xscale("log")
        lat_ax.set_yscale("log")
        lat_ax.set_xlim(x_lo, x_hi)
        lat_ax.set_ylim(y_lo, 1.6)
        lat_ax.yaxis.set_major_locator(FixedLocator(ticks))
        lat_ax.yaxis.set_major_formatter(FuncFormatter(_quantile_label))
        lat_ax.yaxis.set_minor_formatter(NullFormatter())
        lat_ax.tick_params(axis="x", labelbottom=True)
        lat_ax.grid(True, which="major", alpha=0.4)
        lat_ax.grid(True, which="minor", axis="x", alpha=0.15)
        lat_ax.set_ylabel("fraction of estimates \u2265 x late")
        lat_ax.set_title(
            f"J = {j}: latency, estimate arrival \u2212 sample arrival at the watcher", fontsize=10
        )
        lat_ax.legend(loc="lower left", fontsize=7.5, framealpha=0.9)
        if row == rows - 1:
            lat_ax.set_xlabel("latency x, ms")

        width = 0.8 / max(len(cases), 1)
        top = max([getattr(r, a) for r in cases for a, _ in _PROCESSES] + [1.0])
        for k, r in enumerate(cases):
            name, colour = _CASE_STYLE.get(r.case, (r.case, "C2"))
            pos = np.arange(len(_PROCESSES)) + (k - (len(cases) - 1) / 2) * width
            heights = [getattr(r, a) for a, _ in _PROCESSES]
            bars = cpu_ax.bar(
                pos, heights, width, color=colour, label=f"{name}, {r.duration_s:g} s", gid=r.case
            )
            cpu_ax.bar_label(bars, fmt="%.1f", fontsize=8, padding=2)
        cpu_ax.set_xticks(np.arange(len(_PROCESSES)), [t for _, t in _PROCESSES], fontsize=8)
        cpu_ax.tick_params(axis="x", labelbottom=True)
        cpu_ax.set_ylim(0, top * 1.35)
        cpu_ax.set_ylabel("CPU, % of one core")
        cpu_ax.set_title(f"J = {j}: CPU per process", fontsize=10)
        cpu_ax.grid(True, axis="y", alpha=0.3)
        if cases:
            cpu_ax.legend(loc="upper left", fontsize=7.5)
    if not joints:
        axes[0][0].text(0.5, 0.5, "no results", ha="center", transform=axes[0][0].transAxes)
    title = "vdamp bench pipeline: sim \u2192 estimator over Zenoh on loopback"
    fig.suptitle(f"{title}\n{subtitle}" if subtitle else title, fontsize=11)
    return fig


def plot_results(results: list[CaseResult], path: str, subtitle: str = "") -> str:
    """Write the figure of :func:`draw_results` to the PNG ``path``; returns ``path``."""
    return save_png(draw_results(results, subtitle), path)


def run_pipeline(args: argparse.Namespace) -> int:
    try:
        joints = [int(j) for j in str(args.joints).split(",") if j.strip()]
    except ValueError:
        print(
            f"vdamp: error: --joints {args.joints!r}: expected integers, e.g. 1,100",
            file=sys.stderr,
        )
        return 2
    if not joints or any(not 1 <= j <= wire.MAX_JOINTS for j in joints):
        print(f"vdamp: error: --joints: each in [1, {wire.MAX_JOINTS}]", file=sys.stderr)
        return 2
    if not args.duration > 0 or not args.rate > 0 or args.warmup < 0:
        print("vdamp: error: --duration and --rate must be > 0, --warmup >= 0", file=sys.stderr)
        return 2
    load0 = os.getloadavg()[0]
    print(
        f"vdamp bench pipeline: sim and estimator as separate processes over Zenoh on loopback, "
        f"{args.rate:g} Hz, {args.duration:g} s per case after {args.warmup:g} s warm-up"
        f"{', no ground truth' if args.no_truth else ''}; {os.cpu_count()} CPUs, "
        f"load average {load0:.1f}",
        file=sys.stderr,
    )
    if args.baseline < 0:
        print("vdamp: error: --baseline must be >= 0", file=sys.stderr)
        return 2
    if problem := out_folder_problem(args.out):
        print(f"vdamp: error: {problem}", file=sys.stderr)
        return 2
    conf = args.zenoh_config
    if conf is not None:
        try:
            make_config(config_file=conf)
        except CliError as exc:
            print(f"vdamp: error: {exc}", file=sys.stderr)
            return 2
        conf = os.path.abspath(conf)
    jitter = sleep_jitter(1.0 / args.rate)
    results = []
    for j in joints:
        print(f"  J={j} ...", file=sys.stderr, flush=True)
        results.append(
            run_case(j, args.duration, args.rate, args.warmup, not args.no_truth, "estimator", conf)
        )
        if args.baseline > 0:
            print(f"  J={j}, baseline relay ...", file=sys.stderr, flush=True)
            results.append(
                run_case(j, args.baseline, args.rate, args.warmup, not args.no_truth, "relay", conf)
            )
    out = {
        "bench": "pipeline",
        "rate_hz": args.rate,
        "cases": [_json_case(r) for r in results],
        "sleep_overshoot_ms": {"p50": jitter[0], "p99": jitter[1]},
    }
    print(render_pipeline(out))
    os.makedirs(args.out, exist_ok=True)
    for path in filter(None, (args.json, os.path.join(args.out, "results.json"))):
        with open(path, "w") as fh:
            json.dump(out, fh, indent=2)
    subtitle = (
        f"{args.rate:g} Hz, {os.cpu_count()} CPUs, load average {load0:.1f} at the start, "
        f"{os.getloadavg()[0]:.1f} at the end; "
        f"this machine's {1e3 / args.rate:g} ms sleep overshoots by p50 {jitter[0]:.3f}, "
        f"p99 {jitter[1]:.3f} ms"
    )
    figure = plot_results(results, os.path.join(args.out, FIGURE), subtitle)
    print(f"figure: {figure}", file=sys.stderr)
    ok = all(r.lost_samples == 0 and r.lost_estimates == 0 for r in results)
    return 0 if ok else 1


def render_pipeline(results: dict[str, Any]) -> str:
    """What ``vdamp bench pipeline`` prints, from its ``results.json`` (the README shows it):
    :func:`format_table` of the cases, the machine's timer and each J's latency against the
    bare relay's."""
    cases = [SimpleNamespace(**c) for c in results["cases"]]
    jitter, rate = results["sleep_overshoot_ms"], results["rate_hz"]
    lines = [
        format_table(cases),  # type: ignore[arg-type]  # the fields the table reads
        f"this machine's timer: a {1e3 / rate:g} ms sleep overshoots by p50 "
        f"{jitter['p50']:.3f} ms, p99 {jitter['p99']:.3f} ms",
    ]
    by = {(c.case, c.joints): c for c in cases}
    for j in dict.fromkeys(c.joints for c in cases):
        e, b = by.get(("estimator", j)), by.get(("relay", j))
        if e is not None and b is not None and b.latency_p50_ms > 0:
            lines.append(
                f"J={j}: estimator latency p50 {e.latency_p50_ms / b.latency_p50_ms:.2f}x and "
                f"p99 {e.latency_p99_ms / b.latency_p99_ms:.2f}x the bare relay's "
                f"({b.latency_p50_ms:.3f} / {b.latency_p99_ms:.3f} ms)"
            )
    lines.append(
        "lost s/e: samples / estimates missing on the wire; latency: estimate arrival minus "
        "sample arrival at this process; in est.: the estimator's own processing latency "
        "(its last status); late: samples published more than half a period after their "
        "deadline; dropped s/e: skipped by the sim / dropped or missed by the estimator; "
        "stop: seconds to exit after SIGTERM (sim/estimator)."
    )
    return "\n".join(lines)


def _json_case(r: CaseResult) -> dict[str, Any]:
    """A case as ``--json`` writes it: every field but the latency histogram."""
    d = asdict(r)
    del d["latency_counts"]
    return d
