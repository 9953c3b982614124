"""``vdamp bench pipeline``: the simulator and the estimator over Zenoh, as separate processes.

For each number of joints J the bench opens a Zenoh router on a free loopback port, starts
``vdamp estimator`` and ``vdamp sim --joints J`` as subprocesses connected to it (multicast
off, so nothing else on the machine interferes), and watches the wire from this third process:
it subscribes to ``vdamp/D/sample`` and ``vdamp/D/estimate`` and timestamps every arrival.

Reported per J, over ``--duration`` seconds after a ``--warmup``:

- loss: samples and estimates missing from the ``seq`` range seen (and the services' own
  ``dropped`` / ``missing`` / ``late`` counts);
- latency: estimate arrival minus sample arrival, both seen by this process (p50, p99, max);
- CPU: the simulator's and the estimator's user + system time over the window, in % of one core
  (from ``/proc/<pid>/stat``), and this process's (the hub: the Zenoh router both connect to,
  which forwards every message, and the subscribers that timestamp them), which shares the
  same cores;
- stop: how long each service took to exit after SIGTERM.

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
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import zenoh

from vdamp_dash import wire
from vdamp_dash.errors import CliError
from vdamp_dash.zenoh_conf import free_tcp_endpoint, make_config

_TICK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def add_pipeline_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--duration", type=float, default=600.0, help="measured seconds per case (default 600)"
    )
    parser.add_argument(
        "--joints", default="1,100", help="comma-separated numbers of joints (default 1,100)"
    )
    parser.add_argument("--rate", type=float, default=1000.0, help="sample rate, Hz (default 1000)")
    parser.add_argument(
        "--warmup", type=float, default=3.0, help="seconds before measuring (default 3)"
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

    def __call__(self, sample: zenoh.Sample) -> None:
        now = time.monotonic_ns()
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
            deadline = time.monotonic() + 30
            while not probe.matching_status.matching:  # the estimator has subscribed
                if est.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"{case} did not start")
                time.sleep(0.05)
            probe.undeclare()
            sim_args = ["--device", device, "--joints", str(joints), "--rate", str(rate)]
            if not truth:
                sim_args.append("--no-truth")
            sim_proc = subprocess.Popen(_vdamp("sim", *sim_args, *net))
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
    print(
        f"vdamp bench pipeline: sim and estimator as separate processes over Zenoh on loopback, "
        f"{args.rate:g} Hz, {args.duration:g} s per case after {args.warmup:g} s warm-up"
        f"{', no ground truth' if args.no_truth else ''}; {os.cpu_count()} CPUs, "
        f"load average {os.getloadavg()[0]:.1f}",
        file=sys.stderr,
    )
    if args.baseline < 0:
        print("vdamp: error: --baseline must be >= 0", file=sys.stderr)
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
    print(format_table(results))
    print(
        f"this machine's timer: a {1e3 / args.rate:g} ms sleep overshoots by p50 "
        f"{jitter[0]:.3f} ms, p99 {jitter[1]:.3f} ms"
    )
    by = {(r.case, r.joints): r for r in results}
    for j in joints:
        e, b = by.get(("estimator", j)), by.get(("relay", j))
        if e is not None and b is not None and b.latency_p50_ms > 0:
            print(
                f"J={j}: estimator latency p50 {e.latency_p50_ms / b.latency_p50_ms:.2f}x and "
                f"p99 {e.latency_p99_ms / b.latency_p99_ms:.2f}x the bare relay's "
                f"({b.latency_p50_ms:.3f} / {b.latency_p99_ms:.3f} ms)"
            )
    print(
        "lost s/e: samples / estimates missing on the wire; latency: estimate arrival minus "
        "sample arrival at this process; in est.: the estimator's own processing latency "
        "(its last status); late: samples published more than half a period after their "
        "deadline; dropped s/e: skipped by the sim / dropped or missed by the estimator; "
        "stop: seconds to exit after SIGTERM (sim/estimator)."
    )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(
                {
                    "cases": [asdict(r) for r in results],
                    "sleep_overshoot_ms": {"p50": jitter[0], "p99": jitter[1]},
                },
                fh,
                indent=2,
            )
    ok = all(r.lost_samples == 0 and r.lost_estimates == 0 for r in results)
    return 0 if ok else 1
