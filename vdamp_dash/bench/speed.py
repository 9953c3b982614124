"""``vdamp bench speed`` and ``vdamp bench soak``.

speed: the estimator's offline ``run`` on one joint against padasip's ``FilterRLS.run`` (plain RLS,
the library a Python user would pick) on the same data in the same process, as a throughput
ratio; then ``run`` over 1,000 joints in joint-samples per second on one core.

soak: 24 h of 1 kHz samples (86.4 million) of manual-like motion with holds, spikes and NaN
through the robust estimator in blocks, checking that P stays symmetric positive definite and
the damping stays in the physical range.

Figures (PNG, into ``--out``; the path is printed last):

- speed: ``--out``/speed.png (default ``out/bench-speed``), the samples per second of each run
  as horizontal bars on a log axis, labelled with the ratio to padasip; each target (``run`` >=
  20x padasip, ``run`` over J joints >= 5,000,000 joint-samples/s) is a dashed line across the
  bar it applies to (:func:`speed_figure`).
- soak: ``--out``/soak.png (default ``out/bench-soak``), the checks made after every block of
  200,000 samples against simulated hours: the minimum eigenvalue of P (log axis; a value not
  > 0, which a log axis cannot show, is marked at the bottom) and trace(P) (log axis too if every
  value is > 0) (:func:`soak_figure`).
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from tqdm import tqdm

from estimator import DampingEstimator, EstimatorParams
from vdamp_dash.figures import pyplot, save_png

#: what ``run`` on one joint must reach, in multiples of padasip's samples per second
TARGET_RATIO = 20.0
#: what ``run`` over ``--joints`` joints must reach, in joint-samples per second
TARGET_JOINT_RATE = 5e6
#: samples between two checks of P in the soak
SOAK_BLOCK = 200_000


def add_speed_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--samples", type=int, default=100_000, help="samples for the J=1 runs (default 100000)"
    )
    parser.add_argument(
        "--joints", type=int, default=1000, help="joints for the vectorised run (default 1000)"
    )
    parser.add_argument(
        "--repeats", type=int, default=3, help="repeats; the fastest counts (default 3)"
    )
    parser.add_argument(
        "--out", default="out/bench-speed", metavar="DIR", help="folder for speed.png"
    )


def add_soak_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--hours", type=float, default=24.0, help="simulated hours of samples (default 24)"
    )
    parser.add_argument("--rate", type=float, default=1000.0, help="sample rate, Hz (default 1000)")
    parser.add_argument(
        "--out", default="out/bench-soak", metavar="DIR", help="folder for soak.png"
    )


@dataclass(frozen=True)
class SpeedRun:
    """One run of ``vdamp bench speed``: a row of its table and a bar of its figure."""

    name: str
    #: samples per second (joint-samples per second for more than one joint)
    rate: float
    #: ``rate`` over padasip's; None where not comparable (more than one joint)
    ratio: float | None
    #: the rate the run must reach, None if it has no target
    target: float | None = None
    #: what the target is, for the figure's legend
    target_label: str = ""


@dataclass
class SoakChecks:
    """The checks of ``vdamp bench soak``, one entry per block of samples."""

    #: simulated hours at the end of the block
    hours: list[float] = field(default_factory=list)
    #: the smallest eigenvalue of P (must be > 0)
    min_eig: list[float] = field(default_factory=list)
    #: trace(P)
    trace: list[float] = field(default_factory=list)
    #: max |P - P^T| (must be 0)
    asym: list[float] = field(default_factory=list)
    #: the lowest and highest damping estimate of the block (empty if not given)
    damping_lo: list[float] = field(default_factory=list)
    damping_hi: list[float] = field(default_factory=list)

    def add(self, hours: float, P: np.ndarray, damping: np.ndarray | None = None) -> None:
        self.hours.append(hours)
        self.min_eig.append(float(np.linalg.eigvalsh(P).min()))
        self.trace.append(float(np.trace(P)))
        self.asym.append(float(np.abs(P - P.T).max()))
        if damping is not None:
            self.damping_lo.append(float(np.min(damping)))
            self.damping_hi.append(float(np.max(damping)))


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
    runs = [
        SpeedRun("padasip FilterRLS.run, J=1 (baseline)", T / t_pad, 1.0),
        SpeedRun(
            "vdamp DampingEstimator.run, J=1",
            T / t_ours,
            t_pad / t_ours,
            TARGET_RATIO * T / t_pad,
            f"run >= {TARGET_RATIO:g}x padasip",
        ),
        SpeedRun("vdamp DampingEstimator.update per sample, J=1", T / t_upd, t_pad / t_upd),
        SpeedRun(
            f"vdamp DampingEstimator.run, J={J}",
            TJ * J / t_j,
            None,
            TARGET_JOINT_RATE,
            f"J={J} >= {TARGET_JOINT_RATE:,.0f} joint-samples/s",
        ),
    ]
    title = (
        f"vdamp bench speed ({T} samples, variant {params.variant}, order {params.order}, {pinned})"
    )
    print(title)
    print(f"{'run':<48} {'samples/s':>14} {'x padasip':>10}")
    for run in runs:
        r = f"{run.ratio:10.1f}" if run.ratio is not None else f"{'':>10}"
        print(f"{run.name:<48} {run.rate:14,.0f} {r}")
    ok_ratio = t_pad / t_ours >= TARGET_RATIO
    ok_joints = TJ * J / t_j >= TARGET_JOINT_RATE
    print(
        f"target: run >= 20x padasip: {'met' if ok_ratio else 'NOT met'}; "
        f"J={J} >= 5,000,000 joint-samples/s: {'met' if ok_joints else 'NOT met'}"
    )
    path = save_png(speed_figure(runs, title), os.path.join(args.out, "speed.png"))
    print(f"figure: {path}")
    return 0


def speed_figure(runs: Sequence[SpeedRun], title: str = "vdamp bench speed") -> Any:
    """The figure of ``vdamp bench speed`` (not saved): one horizontal bar per run, first on top,
    on a log axis of samples per second, labelled with the rate, the ratio to padasip and whether
    the target is met; each target is a red dashed line across the bar of the run it applies to."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(10, 1.8 + 0.75 * len(runs)))
    ys = np.arange(len(runs))[::-1]
    rates = [r.rate for r in runs]
    colors = ["0.6" if r.ratio == 1.0 else "tab:blue" for r in runs]
    ax.barh(ys, rates, height=0.6, color=colors)
    styles = iter(["--", ":", "-.", (0, (5, 1, 1, 1))])
    for y, run in zip(ys, runs, strict=True):
        notes = []
        if run.ratio is not None:
            notes.append(f"{run.ratio:.1f}x padasip" + (" (baseline)" if run.ratio == 1.0 else ""))
        if run.target is not None:
            notes.append(f"target {'met' if run.rate >= run.target else 'NOT met'}")
            label = f"target: {run.target_label} ({run.target:,.0f}/s)"
            ax.vlines(run.target, y - 0.45, y + 0.45, colors="tab:red", linestyles=next(styles),
                      lw=1.5, label=label)  # fmt: skip
        text = f"{run.rate:,.0f}/s" + ("\n" + ", ".join(notes) if notes else "")
        ax.text(run.rate * 1.15, y, text, va="center", fontsize=8)
    values = rates + [r.target for r in runs if r.target is not None]
    ax.set_xscale("log")
    ax.set_xlim(min(values) / 3, max(values) * 25)
    ax.set_yticks(ys, [r.name for r in runs], fontsize=8)
    ax.set_ylim(-0.7, len(runs) - 0.3)
    ax.set_xlabel("samples per second (joint-samples per second for J > 1), log scale")
    ax.grid(axis="x", which="both", alpha=0.3)
    if any(r.target is not None for r in runs):
        ax.legend(loc="upper right", fontsize=8)
    ax.set_title(title, fontsize=9)
    return fig


def run_soak(args: argparse.Namespace) -> int:
    total = int(args.hours * 3600 * args.rate)
    block = SOAK_BLOCK
    est = DampingEstimator(EstimatorParams())
    rng = np.random.default_rng(7)
    worst_eig, worst_trace, worst_asym = np.inf, 0.0, 0.0
    d_lo, d_hi, rejected = np.inf, -np.inf, 0
    checks = SoakChecks()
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
            steady = out.damping[1000:] if done == 0 else out.damping
            checks.add((done + n) / args.rate / 3600, est.covariance[0], steady)
            worst_eig = min(worst_eig, checks.min_eig[-1])
            worst_trace = max(worst_trace, checks.trace[-1])
            worst_asym = max(worst_asym, checks.asym[-1])
            d_lo, d_hi = min(d_lo, checks.damping_lo[-1]), max(d_hi, checks.damping_hi[-1])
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
    title = (
        f"vdamp bench soak: {done:,} samples ({done / args.rate / 3600:.1f} h at {args.rate:g} Hz)"
        f", P checked every {block:,} samples"
    )
    path = save_png(soak_figure(checks, title), os.path.join(args.out, "soak.png"))
    print(f"figure: {path}")
    return 0 if worst_eig > 0 and worst_asym == 0 else 1


def soak_figure(checks: SoakChecks, title: str = "vdamp bench soak") -> Any:
    """The figure of ``vdamp bench soak`` (not saved), against simulated hours. Top: the smallest
    eigenvalue of P at each check, log axis; values not > 0 (P not positive definite) break the
    line and are marked with red triangles at the bottom. Middle: trace(P) at each check (log axis
    if all are > 0). Bottom, when the checks have them: the lowest and highest damping estimate
    of each block."""
    plt = pyplot()
    hours = np.asarray(checks.hours, dtype=float)
    eig = np.asarray(checks.min_eig, dtype=float)
    trace = np.asarray(checks.trace, dtype=float)
    damping = len(checks.damping_lo) == len(hours) > 0
    fig, axes = plt.subplots(3 if damping else 2, 1, figsize=(9, 8.5 if damping else 6),
                             sharex=True)  # fmt: skip
    top, bottom = axes[0], axes[1]
    good = eig > 0
    ms = 3 if len(hours) <= 1000 else 1.5
    # NaN where P fails: the line breaks there instead of bridging the failed checks
    shown = np.where(good, eig, np.nan)
    top.plot(hours, shown, ".-", ms=ms, lw=0.6, label="min eigenvalue of P")
    if good.any():
        top.set_yscale("log")
    top.set_ylabel("min eigenvalue of P" + (" (log)" if good.any() else ""))
    if not good.all():
        floor = eig[good].min() / 10 if good.any() else 1.0
        top.plot(hours[~good], np.full((~good).sum(), floor), "v", color="tab:red", ms=6,
                 label=f"not > 0: P not positive definite ({(~good).sum()} checks)")  # fmt: skip
    worst = f"{eig.min():.3e}" if eig.size else "-"
    asym = f"{max(checks.asym):.1e}" if checks.asym else "-"
    top.set_title(f"{title}\nmin eigenvalue of P (must stay > 0): lowest {worst}; "
                  f"max |P - P^T| {asym}", fontsize=9)  # fmt: skip
    if not good.all():  # one series otherwise, named by the axis
        top.legend(loc="upper right", fontsize=8)
    top.grid(alpha=0.3, which="both")
    bottom.plot(hours, trace, ".-", ms=ms, lw=0.6, color="tab:green", label="trace(P)")
    peak = f"{trace.max():.3e}" if trace.size else "-"
    bottom.set_title(f"trace(P): highest {peak}", fontsize=9)
    if trace.size and (trace > 0).all():
        from matplotlib.ticker import FuncFormatter, LogFormatter

        bottom.set_yscale("log")
        bottom.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        bottom.yaxis.set_minor_formatter(LogFormatter(labelOnlyBase=False))
        bottom.set_ylabel("trace(P) (log)")
    else:
        bottom.set_ylabel("trace(P)")
    bottom.grid(alpha=0.3, which="both")
    if damping:
        ax = axes[2]
        lo, hi = np.asarray(checks.damping_lo), np.asarray(checks.damping_hi)
        ax.fill_between(hours, lo, hi, step="mid", alpha=0.35, label="lowest to highest")
        ax.plot(hours, lo, ".", ms=ms, color="tab:blue")
        ax.plot(hours, hi, ".", ms=ms, color="tab:blue")
        ax.axhline(3.0, color="k", lw=0.8, ls=":", label="true damping, 3.0")
        ax.set_ylabel("N·m·s/rad")
        ax.set_title(f"damping estimates of each block: lowest {lo.min():.2f}, highest "
                     f"{hi.max():.2f}", fontsize=9)  # fmt: skip
        ax.legend(loc="lower right", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("simulated hours")
    return fig
