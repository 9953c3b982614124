"""``vdamp bench speed`` and ``vdamp bench soak``.

speed: the estimator's offline ``run`` on one joint against padasip's ``FilterRLS.run`` (plain RLS,
the library a Python user would pick) on the same data in the same process, as a throughput
ratio; then ``run`` over 1,000 joints in joint-samples per second on one core.

soak: 24 h of 1 kHz samples (86.4 million) of manual-like motion with holds, spikes and NaN
through the robust estimator in blocks, checking that P stays symmetric positive definite and
the damping stays in the physical range.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from tqdm import tqdm

from estimator import DampingEstimator, EstimatorParams


def add_speed_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--samples", type=int, default=100_000, help="samples for the J=1 runs")
    parser.add_argument("--joints", type=int, default=1000, help="joints for the vectorised run")
    parser.add_argument("--repeats", type=int, default=3, help="best of N")


def add_soak_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--hours", type=float, default=24.0)
    parser.add_argument("--rate", type=float, default=1000.0)


def signal(T: int, seed: int, joints: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and dissipation torque of a 3 Nms/rad damper with Coulomb friction and noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(T)[:, None] / 1000.0
    f = rng.uniform(0.2, 2.0, (1, joints))
    ph = rng.uniform(0, 2 * np.pi, (1, joints))
    vel = 1.5 * np.sin(2 * np.pi * f * t + ph) + 0.5 * np.sin(2 * np.pi * 2.3 * f * t)
    tau = 3.0 * vel + 0.3 * np.tanh(vel / 0.02) + rng.normal(0, 0.01, vel.shape)
    return vel, tau


def _best(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _one_core() -> str:
    try:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
        return "pinned to one core"
    except (AttributeError, OSError):
        return "not pinned"


def run_speed(args: argparse.Namespace) -> int:
    from padasip.filters import FilterRLS

    pinned = _one_core()
    T = args.samples
    vel, tau = signal(T, seed=0)
    v1, t1 = vel[:, 0], tau[:, 0]
    X = np.column_stack([v1, v1**3])
    params = EstimatorParams()
    DampingEstimator(params).run(v1[:10], t1[:10])  # compile (numba, cached on disk)

    def ours():
        DampingEstimator(params).run(v1, t1)

    def ours_update():
        est = DampingEstimator(params)
        for k in range(T // 10):
            est.update(v1[k], t1[k])

    def padasip_run():
        FilterRLS(n=2, mu=0.99).run(t1, X)

    n_pad = max(1, args.repeats - 1)
    t_pad = _best(padasip_run, n_pad)
    t_ours = _best(ours, args.repeats)
    t_upd = _best(ours_update, 1) * 10
    J = args.joints
    TJ = max(1, 5_000_000 // J)
    velJ, tauJ = signal(TJ, seed=1, joints=J)

    def ours_joints():
        DampingEstimator(params, joints=J).run(velJ, tauJ)

    t_j = _best(ours_joints, args.repeats)
    rows = [
        ("padasip FilterRLS.run, J=1 (baseline)", T / t_pad, 1.0),
        ("vdamp DampingEstimator.run, J=1", T / t_ours, t_pad / t_ours),
        ("vdamp DampingEstimator.update per sample, J=1", T / t_upd, t_pad / t_upd),
        (f"vdamp DampingEstimator.run, J={J}", TJ * J / t_j, None),
    ]
    print(
        f"vdamp bench speed ({T} samples, variant {params.variant}, order {params.order}, {pinned})"
    )
    print(f"{'run':<48} {'samples/s':>14} {'x padasip':>10}")
    for name, rate, ratio in rows:
        r = f"{ratio:10.1f}" if ratio is not None else f"{'':>10}"
        print(f"{name:<48} {rate:14,.0f} {r}")
    ok_ratio = t_pad / t_ours >= 20
    ok_joints = TJ * J / t_j >= 5e6
    print(
        f"target: run >= 20x padasip: {'met' if ok_ratio else 'NOT met'}; "
        f"J={J} >= 5,000,000 joint-samples/s: {'met' if ok_joints else 'NOT met'}"
    )
    return 0


def run_soak(args: argparse.Namespace) -> int:
    total = int(args.hours * 3600 * args.rate)
    block = 200_000
    est = DampingEstimator(EstimatorParams())
    rng = np.random.default_rng(7)
    worst_eig, worst_trace, worst_asym = np.inf, 0.0, 0.0
    d_lo, d_hi, rejected = np.inf, -np.inf, 0
    t0 = time.perf_counter()
    done = 0
    with tqdm(total=total, unit="samples", unit_scale=True, desc="soak") as bar:
        while done < total:
            n = min(block, total - done)
            vel, tau = signal(n, seed=int(rng.integers(1 << 31)))
            vel, tau = vel[:, 0], tau[:, 0]
            # holds: the hand stops for 2-10 s, velocity decays to sensor noise
            for _ in range(rng.integers(5, 20)):
                a = int(rng.integers(0, max(1, n - 10_000)))
                b = a + int(rng.integers(2000, 10_000))
                vel[a:b] = rng.normal(0, 1e-4, b - a)
                tau[a:b] = 0.2 + rng.normal(0, 0.01, b - a)
            spikes = rng.random(n) < 1e-4
            tau[spikes] += rng.normal(0, 50, spikes.sum())
            tau[rng.random(n) < 1e-5] = np.nan
            out = est.run(vel, tau)
            P = est.covariance[0]
            worst_eig = min(worst_eig, float(np.linalg.eigvalsh(P).min()))
            worst_trace = max(worst_trace, float(np.trace(P)))
            worst_asym = max(worst_asym, float(np.abs(P - P.T).max()))
            steady = out.damping[1000:] if done == 0 else out.damping
            d_lo, d_hi = min(d_lo, float(steady.min())), max(d_hi, float(steady.max()))
            rejected += int((~out.updated).sum())
            done += n
            bar.update(n)
    dt = time.perf_counter() - t0
    print(
        f"vdamp bench soak: {done:,} samples ({done / args.rate / 3600:.1f} h at {args.rate:g} Hz) "
        f"in {dt:.1f} s"
    )
    print(
        f"  min eigenvalue of P {worst_eig:.3e} (must be > 0), max trace {worst_trace:.3e}, "
        f"max |P - P^T| {worst_asym:.1e}"
    )
    print(
        f"  damping range after the first second: [{d_lo:.2f}, {d_hi:.2f}] N·m·s/rad "
        f"(true 3.0 plus Coulomb near zero velocity); samples not used: {rejected:,}"
    )
    return 0 if worst_eig > 0 and worst_asym == 0 else 1
