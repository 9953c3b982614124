"""``vdamp bench record``: recording at 1 kHz without loss, file size, and replay speed.

recording: a publisher in another process sends a sample and an estimate of ``J`` joints at
``--rate`` (1 kHz) for ``--duration`` seconds over Zenoh on loopback; a :class:`Recorder` in
this process records them. Counted: sent, written, dropped, and MB per minute of recording;
the file is then read back and its messages counted.

replay: a recording of one joint (``--replay-seconds`` of simulated session with its estimates)
is replayed as fast as possible with re-estimation (:class:`ReplayController`, speed 0), in this
process: its duration divided by the wall time is the speed-up over real time. Measured three
ways: onto a publisher that discards (the controller's own cost), onto a real Zenoh session
with nobody subscribed, and the offline re-estimation alone (``vdamp estimate REC.mcap``'s core).

Figure: ``--out``/record.png (default ``out/bench-record``; the path is printed last), drawn by
:func:`record_figure`. Top left: MB per minute of recording per J (log axis); top right: the
messages dropped by the recorder and lost (sent but not read back) per J, of those sent; bottom:
the replay speed-up over real time of the three ways, with the 100x target as a line.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from vdamp_dash.figures import pyplot, save_png

#: what a replay with re-estimation must reach, in multiples of real time
REPLAY_TARGET = 100.0

HELP = "recording at 1 kHz (J = 1, 100): loss and MB/min; replay with re-estimation speed-up"


def add_record_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--joints",
        type=int,
        nargs="+",
        default=[1, 100],
        metavar="J",
        help="joint counts J to record, one case each (default 1 100)",
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=20.0,
        metavar="S",
        help="seconds of publishing per case (default 20)",
    )
    parser.add_argument(
        "--rate", type=float, default=1000.0, metavar="HZ", help="sample rate, Hz (default 1000)"
    )
    parser.add_argument(
        "--replay-seconds",
        type=float,
        default=60.0,
        metavar="S",
        help="seconds of the one-joint recording replayed (default 60)",
    )
    parser.add_argument("--folder", default=None, help="where to write (default: a temp folder)")
    parser.add_argument(
        "--out", default="out/bench-record", metavar="DIR", help="folder for record.png"
    )
    parser.add_argument("--publisher", nargs=3, metavar=("EP", "J", "S"), help=argparse.SUPPRESS)


# --------------------------------------------------------------------------------------------
# The publisher (a separate process)
# --------------------------------------------------------------------------------------------


POOL = 2000  # distinct payloads the publisher cycles through: 2 s, four 0.5 s chunks


def _bodies(joints: int, count: int = POOL, rate: float = 1000.0, seed: int = 0):
    """``count`` samples and estimates of J joints (the fields after ``seq`` and ``stamp_ns``):
    smooth signals with sensor noise, written by the services' own encoders (shortest-exact
    floats), so the compression is that of a real session."""
    rng = np.random.default_rng(seed)
    t = np.arange(count)[:, None] / rate
    f = rng.uniform(0.2, 1.5, joints)
    ph = rng.uniform(0, 2 * np.pi, joints)
    vel = 1.5 * np.sin(2 * np.pi * f * t + ph) + rng.normal(0, 0.01, (count, joints))
    pos = np.cumsum(vel, axis=0) / rate
    tau = 3.0 * vel + 0.3 * np.tanh(vel / 0.02) + rng.normal(0, 0.02, vel.shape)
    force = 60 + 40 * np.sin(2 * np.pi * 0.1 * t + ph) + rng.normal(0, 0.5, vel.shape)
    ref = 1 + 1.4 * np.sin(0.05 * np.pi * t) ** 2 + 0 * vel
    d = 3.0 + rng.normal(0, 0.05, vel.shape)
    w2 = rng.normal(0, 0.01, vel.shape)
    lam = np.where(rng.random(vel.shape) < 0.8, 0.95, 1.0)
    std = np.abs(rng.normal(0.01, 0.002, vel.shape))
    err = rng.normal(0, 0.02, vel.shape)

    from vdamp_dash import wire

    samples, estimates = [], []
    up = [True] * joints
    for k in range(count):
        sample = {
            "position": pos[k].tolist(),
            "velocity": vel[k].tolist(),
            "torque": tau[k].tolist(),
            "normal_force": force[k].tolist(),
            "damping_ref": ref[k].tolist(),
        }
        samples.append(wire.sample_payload(sample)[1:])  # the fields after '{'
        weights = np.column_stack([d[k], w2[k]]).tolist()
        est = wire.estimate_payload(
            0, 0, d[k].tolist(), (tau[k] + err[k]).tolist(), lam[k].tolist(), weights,
            std[k].tolist(), up, 0, err[k].tolist(),
        )  # fmt: skip
        estimates.append(est[est.index(b',"damping"') + 1 :])
    return samples, estimates


def _publish(endpoint: str, joints: int, seconds: float, rate: float = 1000.0) -> None:
    import zenoh

    from vdamp_dash import wire
    from vdamp_dash.live.zenoh_conf import test_config

    sample_bodies, est_bodies = _bodies(joints, rate=rate)
    with zenoh.open(test_config(connect=endpoint)) as session:
        pubs = [
            session.declare_publisher(
                wire.key(kind, "bench"),
                encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
            for kind in ("sample", "estimate")
        ]
        print("ready", flush=True)
        sys.stdin.readline()  # go
        period = 1.0 / rate
        start = time.perf_counter()
        n = int(seconds * rate)
        for k in range(n):
            head = b'{"v":1,"seq":%d,"stamp_ns":%d,' % (k, time.time_ns())
            pubs[0].put(head + sample_bodies[k % POOL])
            pubs[1].put(head + est_bodies[k % POOL])
            delay = start + (k + 1) * period - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        late = time.perf_counter() - start - seconds
        print(json.dumps({"sent": 2 * n, "late_s": late}), flush=True)


# --------------------------------------------------------------------------------------------
# Cases
# --------------------------------------------------------------------------------------------


def record_case(joints: int, seconds: float, rate: float, folder: str) -> dict:
    import zenoh

    from vdamp_dash.live.zenoh_conf import free_tcp_endpoint, test_config
    from vdamp_dash.recording.reader import open_recording
    from vdamp_dash.recording.recorder import Recorder

    ep = free_tcp_endpoint()
    with zenoh.open(test_config(listen=ep)) as session:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "vdamp_dash.cli",
                "bench",
                "record",
                "--publisher",
                ep,
                str(joints),
                str(seconds),
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            assert proc.stdout.readline().strip() == "ready"
            time.sleep(0.5)
            with Recorder(session, folder, devices=["bench"], state_timeout_s=0) as rec:
                time.sleep(0.5)
                proc.stdin.write("go\n")
                proc.stdin.flush()
                report = json.loads(proc.stdout.readline())
                deadline = time.monotonic() + 30
                while rec.stats.received < report["sent"] and time.monotonic() < deadline:
                    time.sleep(0.05)
                time.sleep(0.3)
            stats = rec.stats
        finally:
            proc.wait(10)
    with open_recording(stats.path) as f:
        read = f.message_count
        duration = f.duration_s
    size = os.path.getsize(stats.path)
    return {
        "joints": joints,
        "sent": report["sent"],
        "received": stats.received,
        "written": stats.messages,
        "dropped": stats.dropped,
        "read_back": read,
        "lost": report["sent"] - read,
        "publisher_late_s": report["late_s"],
        "rate_hz": report["sent"] / 2 / (seconds + max(0.0, report["late_s"])),
        "seconds": duration,
        "mb_per_min": size / 1e6 / max(duration, 1e-9) * 60.0,
        "bytes": size,
    }


def make_replay_recording(path: str, seconds: float) -> float:
    """A simulated one-joint session with its estimates, written as the recorder writes."""
    from estimator import DampingEstimator, EstimatorParams
    from sim import simulate
    from vdamp_dash import wire
    from vdamp_dash.recording.format import SESSION_FORMAT
    from vdamp_dash.recording.reestimate import encode_estimates
    from vdamp_dash.recording.writer import RecordingWriter

    r = simulate(seconds, joints=1, seed=4, reference={"profile": "eq31"})
    out = DampingEstimator(EstimatorParams(), 1).run(r.velocity, r.torque)
    t0 = 1_765_000_000_000_000_000
    stamps = [t0 + k * 1_000_000 for k in range(r.t.size)]
    estimates = encode_estimates(r.seq.tolist(), stamps, out, 0)
    clock = [0.0]
    with open(path, "wb") as fh:
        w = RecordingWriter(fh, fsync=False, clock=lambda: clock[0])
        w.start({"format": SESSION_FORMAT})
        for k in range(r.t.size):
            clock[0] = k / 1000
            s = wire.Sample(
                seq=int(r.seq[k]),
                stamp_ns=stamps[k],
                position=r.position[k],
                velocity=r.velocity[k],
                torque=r.torque[k],
                normal_force=r.normal_force[k],
                damping_ref=r.damping_ref[k],
            )
            w.write(wire.sample_key("rig1"), s.to_json(), stamps[k] + 100_000, stamps[k])
            w.write(wire.estimate_key("rig1"), estimates[k], stamps[k] + 300_000, stamps[k])
        w.finish()
    return float(r.t[-1] - r.t[0])


class _NullPublisher:
    def put(self, data: bytes) -> None:
        pass

    def undeclare(self) -> None:
        pass


class _NullSession:
    def declare_publisher(self, *args, **kwargs) -> _NullPublisher:
        return _NullPublisher()


def replay_case(path: str, session, repeats: int = 3) -> tuple[float, int, int]:
    """The best speed-up over real time of ``repeats`` replays as fast as possible."""
    from vdamp_dash.recording.player import ReplayController

    best = 0.0
    for _ in range(repeats):
        with ReplayController(session, reestimate=True) as ctl:
            rec = ctl.load(path)
            ctl.speed = 0
            t = time.perf_counter()
            ctl.play()
            ctl.wait()
            wall = time.perf_counter() - t
            if ctl.error:
                raise RuntimeError(ctl.error)
            best = max(best, rec.duration_s / wall)
            published, reestimated = ctl.published, ctl.reestimated
    return best, published, reestimated


def run_record(args: argparse.Namespace) -> int:
    if args.publisher:
        ep, joints, seconds = args.publisher
        _publish(ep, int(joints), float(seconds), args.rate)
        return 0
    import zenoh

    from vdamp_dash.live.zenoh_conf import test_config
    from vdamp_dash.recording.reader import open_recording
    from vdamp_dash.recording.reestimate import reestimate

    folder = args.folder or tempfile.mkdtemp(prefix="vdamp-bench-record-")
    print(f"vdamp bench record: {os.cpu_count()} CPUs, files in {folder}")
    cases = []
    for joints in args.joints:
        print(f"  recording J={joints} ...", file=sys.stderr, flush=True)
        cases.append(record_case(joints, args.duration, args.rate, folder))
    path = os.path.join(folder, "replay_1joint.mcap")
    if os.path.exists(path):
        os.unlink(path)
    seconds = make_replay_recording(path, args.replay_seconds)  # also loads the compiled RLS
    print("  replaying ...", file=sys.stderr, flush=True)
    replays: list[dict] = []
    ratio, pub, re = replay_case(path, _NullSession())
    replays.append({"where": "in-process (publisher discards)", "x_real_time": ratio,
                    "messages": pub, "reestimates": re})  # fmt: skip
    with zenoh.open(test_config()) as session:
        ratio, pub, re = replay_case(path, session)
    replays.append({"where": "a Zenoh session, nobody subscribed", "x_real_time": ratio,
                    "messages": pub, "reestimates": re})  # fmt: skip
    with open_recording(path) as rec:
        wall = float("inf")
        for _ in range(3):
            t = time.perf_counter()
            out, _ = reestimate(rec)
            wall = min(wall, time.perf_counter() - t)
    replays.append({"where": "offline re-estimation only", "x_real_time": rec.duration_s / wall,
                    "messages": None, "reestimates": int(out["rig1"].seq.size)})  # fmt: skip
    results = {
        "bench": "record",
        "rate_hz": args.rate,
        "duration_s": args.duration,
        "replay_s": seconds,
        "cases": cases,
        "replays": replays,
    }
    print(render_record(results))
    title = (
        f"vdamp bench record: {args.rate:g} Hz, {args.duration:g} s per case; "
        f"replay of {seconds:.0f} s of one joint, best of 3"
    )
    fig = record_figure(cases, [(r["where"], r["x_real_time"]) for r in replays], title)
    print(f"figure: {save_png(fig, os.path.join(args.out, 'record.png'))}")
    with open(os.path.join(args.out, "results.json"), "w") as fh:
        json.dump(results, fh, indent=2)
    return 0


def render_record(results: dict) -> str:
    """The tables ``vdamp bench record`` prints, from its ``results.json`` (the README shows
    them)."""
    lines = [
        f"Recording at {results['rate_hz']:g} Hz (a sample and an estimate per period), "
        f"{results['duration_s']:g} s per case",
        "| J | rate (Hz) | sent | written | dropped | read back | lost | MB/min |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in results["cases"]:
        lines.append(
            f"| {r['joints']} | {r['rate_hz']:.0f} | {r['sent']:,} | {r['written']:,} | "
            f"{r['dropped']:,} | {r['read_back']:,} | {r['lost']:,} | {r['mb_per_min']:.2f} |"
        )
    lines += [
        "",
        f"Replay with re-estimation of a one-joint recording ({results['replay_s']:.0f} s, 1 kHz),"
        " speed 0, best of 3",
        "| where the replay publishes | x real time | messages | re-estimates |",
        "|---|---|---|---|",
    ]
    for r in results["replays"]:
        msgs = "-" if r["messages"] is None else f"{r['messages']:,}"
        lines.append(f"| {r['where']} | {r['x_real_time']:.0f} | {msgs} | {r['reestimates']:,} |")
    return "\n".join(lines)


def record_figure(
    cases: Sequence[dict],
    replays: Sequence[tuple[str, float]],
    title: str = "vdamp bench record",
    target: float = REPLAY_TARGET,
) -> Any:
    """The figure of ``vdamp bench record`` (not saved).

    ``cases`` are :func:`record_case`'s results (``joints``, ``sent``, ``dropped``, ``lost``,
    ``mb_per_min`` are drawn); ``replays`` the ways of replaying with their speed-up over real
    time. Top left: MB per minute per J (log axis); top right: dropped and lost messages per J,
    each bar labelled with its count, of the messages sent (under J); bottom: the speed-ups as horizontal bars
    (green where the ``target`` is met), the target as a red dashed line.
    """
    plt = pyplot()
    fig = plt.figure(figsize=(10, 7.5))
    grid = fig.add_gridspec(2, 2, height_ratios=[1, 0.9])
    size, loss, replay = (fig.add_subplot(grid[0, 0]), fig.add_subplot(grid[0, 1]),
                          fig.add_subplot(grid[1, :]))  # fmt: skip
    labels = [f"J={c['joints']}" for c in cases]
    x = np.arange(len(cases))

    mb = [c["mb_per_min"] for c in cases]
    bars = size.bar(x, mb, width=0.5, color="tab:blue")
    size.bar_label(bars, [f"{v:,.3g}" for v in mb], fontsize=8, padding=2)
    if cases and min(mb) > 0:
        from matplotlib.ticker import FuncFormatter, LogFormatter

        size.set_yscale("log")
        size.set_ylim(min(mb) / 3, max(mb) * 4)
        size.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        size.yaxis.set_minor_formatter(LogFormatter(labelOnlyBase=False))
    size.set_xticks(x, labels)
    size.set_ylabel("MB per minute of recording")
    size.set_title("recording size", fontsize=9)
    size.grid(axis="y", which="both", alpha=0.3)

    w = 0.35
    counts = {
        "dropped (recorder)": [c["dropped"] for c in cases],
        "lost (sent, not read back)": [c["lost"] for c in cases],
    }
    for k, (name, values) in enumerate(counts.items()):
        colour = ("tab:orange", "tab:red")[k]
        bars = loss.bar(x + (k - 0.5) * w, values, width=w, label=name, color=colour)
        # in the bar's colour: a bar of 0 is not seen, its label is
        loss.bar_label(bars, [f"{v:,}" for v in values], fontsize=8, padding=2, color=colour)
    high = max([1, *counts["dropped (recorder)"], *counts["lost (sent, not read back)"]])
    loss.set_ylim(min([0, *counts["lost (sent, not read back)"]]) * 1.3, high * 1.3)
    loss.set_xticks(x, [f"{j}\nof {c['sent']:,} sent" for j, c in zip(labels, cases, strict=True)])
    loss.set_ylabel("messages")
    loss.set_title("dropped and lost messages (must be 0)", fontsize=9)
    loss.legend(loc="upper left", fontsize=8)
    loss.grid(axis="y", alpha=0.3)

    ys = np.arange(len(replays))[::-1]
    speed = [v for _, v in replays]
    met = ["tab:green" if v >= target else "tab:gray" for v in speed]
    bars = replay.barh(ys, speed, height=0.55, color=met)
    replay.bar_label(bars, [f"{v:,.0f}x" for v in speed], fontsize=8, padding=3)
    replay.axvline(target, color="tab:red", ls="--", lw=1.5)
    top = len(replays) - 0.5  # room above the top bar for the target's label
    replay.text(target, top + 0.15, f" target >= {target:g}x", color="tab:red", fontsize=8,
                va="center")  # fmt: skip
    replay.set_ylim(-0.5, top + 0.35)
    replay.set_yticks(ys, [name for name, _ in replays], fontsize=8)
    replay.set_xlim(0, max([target, *speed]) * 1.15)
    replay.set_xlabel("replay with re-estimation, x real time (green: target met)")
    replay.set_title("replay speed-up", fontsize=9)
    replay.grid(axis="x", alpha=0.3)
    fig.suptitle(title, fontsize=9)
    return fig
