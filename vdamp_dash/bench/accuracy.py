"""Accuracy of the damping estimators against the damping the rig renders (issue 21).

Scenarios in two classes, each on rig variants of the same physics family (eq. 23 friction with
Stribeck and pre-sliding the controller does not model, piezo lag, 12-bit encoder, second-order
differentiator, torque noise, holds):

- ``exact``: the controller's friction model is the plant's (constant, eq. 31, steps, holds,
  noisy torque);
- ``mismatch``: the controller's four friction parameters wrong by 15-30 %, of either sign
  (eq. 31 and stepped references).

The ground truth is :func:`sim.control.rendered_damping` at the measured velocity (the local
slope of the rig's static torque-velocity characteristic; the reference itself where the
controller is exact). Samples are scored where the controller's force is not clamped, the
measured speed exceeds :data:`V_SCORE` and after :data:`STARTUP_S`: the relative error's median
and p95, the coverage of the ``+-2 damping_std`` band, and the torque NRMSE (eq. 30) over all
samples.

Rig variants: :data:`TUNE_RIGS` are the ones the defaults were chosen on (with
:data:`TUNE_SEEDS`); :data:`HELDOUT_RIGS` (other friction parameters, lags, noise levels,
differentiator constants and mismatch signs), scored on other seeds, are what the bench reports.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from estimator import DampingEstimator, EstimatorParams, nrmse
from estimator.baselines import ef_rls, sliding_window_ls
from sim import Excitation, RigParams, simulate
from sim.control import FRICTION_NAMES, rendered_damping_of

#: scored only above this measured speed, rad/s
V_SCORE = 0.3
#: scored only after this start-up, s
STARTUP_S = 2.0
#: seeds the defaults were tuned on, and the seeds reported
TUNE_SEEDS = (1, 2)
REPORT_SEEDS = (11, 12, 13)

#: rig variants as changes of :class:`sim.RigParams` (friction, lag, noise, filter)
TUNE_RIGS: dict[str, dict[str, float]] = {
    "default": {},
    "slow-piezo": {"force_lag": 0.006, "torque_noise": 0.03},
}
HELDOUT_RIGS: dict[str, dict[str, float]] = {
    "default": {},
    "stiff-plates": {
        "C_p": 0.13, "C_a": 0.0026, "mu_p": 0.55, "mu_a": 0.017, "stiction": 1.5,
        "force_lag": 0.002, "torque_noise": 0.01, "velocity_tau": 0.008,
    },
    "soft-plates": {
        "C_p": 0.07, "C_a": 0.004, "mu_p": 0.32, "mu_a": 0.011, "stiction": 0.6,
        "force_lag": 0.005, "torque_noise": 0.04, "velocity_tau": 0.015, "v_stribeck": 0.08,
    },
}  # fmt: skip

#: controller model errors of the mismatch class (relative, per friction parameter)
TUNE_MISMATCH: tuple[dict[str, float], ...] = (
    {"C_p": 0.2, "C_a": -0.15, "mu_p": -0.25, "mu_a": 0.3},
)
HELDOUT_MISMATCH: tuple[dict[str, float], ...] = (
    {"C_p": -0.3, "C_a": 0.25, "mu_p": 0.2, "mu_a": -0.15},
    {"C_p": 0.15, "C_a": 0.3, "mu_p": 0.3, "mu_a": 0.2},
    {"C_p": -0.2, "C_a": -0.2, "mu_p": -0.3, "mu_a": -0.25},
)

EQ31 = {"profile": "eq31"}
STEPS = {"profile": "steps", "values": [1.5, 4.0, 2.5, 5.0, 2.0], "period": 6.0}
HOLDS = Excitation(hold_duration=2.0, hold_every=8.0)


@dataclass(frozen=True)
class Scenario:
    """One run to score: a reference, a hand, and changes of the rig's parameters."""

    name: str
    cls: str  # "exact" or "mismatch"
    reference: dict[str, Any]
    excitation: Excitation = field(default_factory=Excitation)
    rig: dict[str, float] = field(default_factory=dict)


def scenarios(mismatches: Sequence[dict[str, float]]) -> list[Scenario]:
    """The exact-controller scenarios and, for each model error, two mismatch scenarios."""
    out = [
        Scenario("constant", "exact", {"profile": "constant", "value": 3.0}),
        Scenario("eq31", "exact", EQ31),
        Scenario("steps", "exact", STEPS),
        Scenario("holds", "exact", EQ31, HOLDS),
        Scenario("noisy torque", "exact", EQ31, rig={"torque_noise": 0.06}),
    ]
    for k, err in enumerate(mismatches):
        rig = {f"model_error_{n}": err[n] for n in FRICTION_NAMES}
        tag = ",".join(f"{n}{err[n]:+.0%}" for n in FRICTION_NAMES)
        out.append(Scenario(f"mismatch {k + 1} eq31 ({tag})", "mismatch", EQ31, rig=rig))
        out.append(Scenario(f"mismatch {k + 1} steps", "mismatch", STEPS, HOLDS, rig=rig))
    return out


#: an estimator under test: (velocity, torque) -> (damping, damping_std or None, torque_est)
Estimator = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray | None, np.ndarray]]


def vdamp(params: EstimatorParams) -> Estimator:
    def run(vel: np.ndarray, tau: np.ndarray):
        out = DampingEstimator(params).run(vel, tau)
        return out.damping, out.damping_std, out.torque_est

    return run


def _baseline(fn: Callable[..., tuple[np.ndarray, np.ndarray]], **kw: Any) -> Estimator:
    """A baseline of :mod:`estimator.baselines` (the paper's n = 2), no uncertainty."""

    def run(vel: np.ndarray, tau: np.ndarray):
        if fn is ef_rls:
            d, w = fn(vel, tau, params=EstimatorParams(order=2), **kw)
        else:
            d, w = fn(vel, tau, order=2, **kw)
        j = np.arange(1, w.shape[1] + 1)
        return d, None, (vel[:, None] ** (2 * j - 1) * w).sum(axis=1)

    return run


#: the robust variant's defaults before issue 21 (the band terms did not exist: 0 is "off")
OLD_DEFAULTS: dict[str, Any] = {"order": 2, "band_offset": 0.0, "band_floor": 0.0}


def estimators() -> dict[str, Estimator]:
    """Every variant and baseline side by side: the defaults, the paper's algorithm as printed
    (n = 2), the robust variant with the defaults before issue 21, and the bench's baselines."""
    return {
        "vdamp robust (defaults)": vdamp(EstimatorParams()),
        "vdamp paper (n = 2)": vdamp(EstimatorParams(variant="paper", order=2)),
        "vdamp robust, old defaults": vdamp(EstimatorParams().replace(**OLD_DEFAULTS)),
        "RLS, constant lambda 0.99": _baseline(ef_rls, lam=0.99),
        "RLS, variable lambda": _baseline(ef_rls, variable=True),
        "sliding-window LS, 200": _baseline(sliding_window_ls, window=200),
    }


def simulate_scenario(sc: Scenario, rig: dict[str, float], seed: int, duration: float):
    params = RigParams().replace(**{**rig, **sc.rig})
    return simulate(duration, seed=seed, reference=sc.reference, excitation=sc.excitation,
                    params=params)  # fmt: skip


def score_run(r, d: np.ndarray, std: np.ndarray | None, t_est: np.ndarray) -> dict[str, float]:
    """Median and p95 of the relative error (%), band coverage (% within 1 and 2 sigma), bias
    (median signed error, %), torque NRMSE (%), count of non-finite outputs."""
    vel, tau = r.velocity[:, 0], r.torque[:, 0]
    truth = rendered_damping_of(r)[:, 0]
    mask = (~r.saturated[:, 0]) & (np.abs(vel) > V_SCORE) & (r.t >= STARTUP_S)
    mask &= np.isfinite(d) & (truth > 0)
    rel = (d[mask] - truth[mask]) / truth[mask]
    row = {
        "median": 100 * float(np.median(np.abs(rel))),
        "p95": 100 * float(np.percentile(np.abs(rel), 95)),
        "bias": 100 * float(np.median(rel)),
        "count": int(mask.sum()),
        "nonfinite": int((~np.isfinite(d)).sum()),
    }
    finite = np.isfinite(t_est)
    row["torque_nrmse"] = nrmse(tau[finite], t_est[finite]) if finite.sum() > 1 else float("nan")
    if std is not None:
        z = np.abs(d[mask] - truth[mask]) / np.maximum(std[mask], 1e-300)
        row["cover1"] = 100 * float(np.mean(z <= 1.0))
        row["cover2"] = 100 * float(np.mean(z <= 2.0))
    return row


def evaluate(
    ests: dict[str, Estimator],
    scs: Sequence[Scenario],
    rigs: dict[str, dict[str, float]],
    seeds: Sequence[int],
    duration: float,
    progress: Callable[[], None] | None = None,
) -> list[dict[str, Any]]:
    """One row per (estimator, scenario, rig, seed)."""
    rows = []
    for sc in scs:
        for rig_name, rig in rigs.items():
            for seed in seeds:
                r = simulate_scenario(sc, rig, seed, duration)
                vel, tau = r.velocity[:, 0], r.torque[:, 0]
                for est_name, fn in ests.items():
                    row = score_run(r, *fn(vel, tau))
                    row.update(estimator=est_name, scenario=sc.name, cls=sc.cls,
                               rig=rig_name, seed=seed)  # fmt: skip
                    rows.append(row)
                if progress:
                    progress()
    return rows


# -- the report --------------------------------------------------------------------------------

#: |v| bins of the error-against-speed figure, rad/s
SPEED_BINS = (0.3, 0.45, 0.6, 0.8, 1.0, 1.3, 1.7, 2.2, 3.0)
#: every this many scored samples is kept for the figure
_FIG_STRIDE = 5


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (class, estimator): the worst run's median and p95, the lowest +-2 sigma coverage,
    the worst torque NRMSE and the paper variant's for comparison, non-finite outputs."""
    out = []
    for cls in ("exact", "mismatch"):
        names = list(dict.fromkeys(r["estimator"] for r in rows if r["cls"] == cls))
        for name in names:
            rs = [r for r in rows if r["cls"] == cls and r["estimator"] == name]
            row: dict[str, Any] = {"cls": cls, "estimator": name, "runs": len(rs)}
            for k in ("median", "p95"):
                vals = [r[k] for r in rs]
                row[f"{k}_min"], row[f"{k}_max"] = float(min(vals)), float(max(vals))
            row["bias_max"] = float(max(abs(r["bias"]) for r in rs))
            row["cover2_min"] = min((r["cover2"] for r in rs if "cover2" in r), default=None)
            row["cover1_min"] = min((r["cover1"] for r in rs if "cover1" in r), default=None)
            row["torque_nrmse_max"] = float(max(r["torque_nrmse"] for r in rs))
            row["nonfinite"] = int(sum(r["nonfinite"] for r in rs))
            out.append(row)
    return out


def nrmse_against_paper(rows: list[dict[str, Any]], name: str, paper: str) -> dict[str, float]:
    """Largest excess of ``name``'s torque NRMSE over ``paper``'s on the same run (points of %)."""
    by_run = {}
    for r in rows:
        by_run.setdefault((r["scenario"], r["rig"], r["seed"]), {})[r["estimator"]] = r
    excess = [d[name]["torque_nrmse"] - d[paper]["torque_nrmse"] for d in by_run.values()]
    return {"max_excess": float(max(excess)), "runs_worse": int(sum(e > 0 for e in excess))}


def print_summary(title: str, summary: list[dict[str, Any]], file=None) -> None:
    def p(*a):
        print(*a, file=file)

    p(title)
    head = (
        f"{'class':<9} {'estimator':<28} {'runs':>4} {'median %':>12} {'p95 %':>13} "
        f"{'|bias| %':>8} {'2sd cover':>9} {'1sd cover':>9} {'NRMSE %':>8} {'non-fin':>7}"
    )
    p(head)
    p("-" * len(head))
    for r in summary:
        c2 = "-" if r["cover2_min"] is None else f"{r['cover2_min']:.0f}%"
        c1 = "-" if r["cover1_min"] is None else f"{r['cover1_min']:.0f}%"
        p(
            f"{r['cls']:<9} {r['estimator']:<28} {r['runs']:>4} "
            f"{r['median_min']:5.2f}-{r['median_max']:5.2f} {r['p95_min']:5.2f}-{r['p95_max']:6.2f} "
            f"{r['bias_max']:8.2f} {c2:>9} {c1:>9} {r['torque_nrmse_max']:8.2f} {r['nonfinite']:>7}"
        )
    p("(median, p95: range over the runs; |bias|, NRMSE: worst run; cover: lowest run)")


def error_by_speed(samples: dict[tuple[str, str], list[np.ndarray]]) -> dict[str, Any]:
    """Median and p95 of |error| (%) per |v| bin, per (class, estimator)."""
    edges = np.array(SPEED_BINS)
    out: dict[str, Any] = {"bins": list(SPEED_BINS), "curves": []}
    for (cls, name), parts in samples.items():
        a = np.concatenate(parts, axis=1)
        idx = np.digitize(a[0], edges) - 1
        med, p95 = [], []
        for b in range(len(edges) - 1):
            e = a[1][idx == b]
            med.append(float(np.median(e)) if e.size > 20 else None)
            p95.append(float(np.percentile(e, 95)) if e.size > 20 else None)
        out["curves"].append({"cls": cls, "estimator": name, "median": med, "p95": p95})
    return out


def speed_figure(curves: dict[str, Any]) -> Any:
    """The error against speed: one panel per class, median (solid) and p95 (dashed)."""
    from vdamp_dash.figures import pyplot

    plt = pyplot()
    edges = np.array(curves["bins"])
    mid = 0.5 * (edges[1:] + edges[:-1])
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), sharey=True)
    for ax, cls in zip(axes, ("exact", "mismatch"), strict=True):
        for k, c in enumerate(x for x in curves["curves"] if x["cls"] == cls):
            color = f"C{k}"
            med = np.array([np.nan if v is None else v for v in c["median"]])
            p95 = np.array([np.nan if v is None else v for v in c["p95"]])
            ax.plot(mid, med, "-o", ms=3, color=color, label=c["estimator"])
            ax.plot(mid, p95, "--", color=color, lw=0.8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("|measured velocity| [rad/s]")
        ax.set_title(f"{cls} controller: |D_est - D_rendered| / D_rendered")
        ax.grid(alpha=0.3, which="both")
    axes[0].set_ylabel("error [%] (median solid, p95 dashed)")
    axes[1].legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    return fig


def run_accuracy(duration: float, out: str | None, figures: bool = True, file=None) -> dict:
    """The accuracy tables of ``vdamp bench paper``: the held-out rigs and seeds (reported) and
    the rigs and seeds the defaults were tuned on; prints both and returns the results."""
    import os

    from tqdm import tqdm

    ests = estimators()
    report_scs = scenarios(HELDOUT_MISMATCH)
    tune_scs = scenarios(TUNE_MISMATCH)
    n_runs = len(report_scs) * len(HELDOUT_RIGS) * len(REPORT_SEEDS)
    n_runs += len(tune_scs) * len(TUNE_RIGS) * len(TUNE_SEEDS)
    samples: dict[tuple[str, str], list[np.ndarray]] = {}

    def keep(sc: Scenario, r, name: str, d: np.ndarray) -> None:
        vel = r.velocity[:, 0]
        truth = rendered_damping_of(r)[:, 0]
        mask = (~r.saturated[:, 0]) & (np.abs(vel) > V_SCORE) & (r.t >= STARTUP_S)
        mask &= np.isfinite(d)
        err = 100 * np.abs(d[mask] - truth[mask]) / truth[mask]
        pair = np.stack([np.abs(vel[mask]), err])[:, ::_FIG_STRIDE]
        samples.setdefault((sc.cls, name), []).append(pair)

    with tqdm(total=n_runs, desc="bench paper: accuracy", unit="run", file=sys.stderr) as bar:
        report = []
        for sc in report_scs:
            for rig_name, rig in HELDOUT_RIGS.items():
                for seed in REPORT_SEEDS:
                    r = simulate_scenario(sc, rig, seed, duration)
                    vel, tau = r.velocity[:, 0], r.torque[:, 0]
                    for name, fn in ests.items():
                        res = fn(vel, tau)
                        row = score_run(r, *res)
                        row.update(estimator=name, scenario=sc.name, cls=sc.cls, rig=rig_name,
                                   seed=seed)  # fmt: skip
                        report.append(row)
                        keep(sc, r, name, res[0])
                    bar.update()
        tuned = evaluate(ests, tune_scs, TUNE_RIGS, TUNE_SEEDS, duration, progress=bar.update)
    results = {
        "duration_s": duration,
        "v_score": V_SCORE,
        "startup_s": STARTUP_S,
        "report": {
            "rigs": HELDOUT_RIGS,
            "mismatches": list(HELDOUT_MISMATCH),
            "seeds": list(REPORT_SEEDS),
            "summary": summarise(report),
            "nrmse_vs_paper": nrmse_against_paper(
                report, "vdamp robust (defaults)", "vdamp paper (n = 2)"
            ),  # fmt: skip
            "rows": report,
        },
        "tuned": {
            "rigs": TUNE_RIGS,
            "mismatches": list(TUNE_MISMATCH),
            "seeds": list(TUNE_SEEDS),
            "summary": summarise(tuned),
            "nrmse_vs_paper": nrmse_against_paper(
                tuned, "vdamp robust (defaults)", "vdamp paper (n = 2)"
            ),  # fmt: skip
            "rows": tuned,
        },
        "error_by_speed": error_by_speed(samples),
    }
    print_accuracy(results, file=file)
    if figures and out is not None:
        from vdamp_dash.figures import save_png

        save_png(speed_figure(results["error_by_speed"]), os.path.join(out, "accuracy_speed.png"))
    return results


def print_accuracy(results: dict, file=None) -> None:
    def p(*a):
        print(*a, file=file)

    p("")
    p(
        "Accuracy against the damping the rig renders (slope of its static torque-velocity "
        f"characteristic at the measured velocity), |v| > {V_SCORE} rad/s, force not clamped, "
        f"after {STARTUP_S:g} s, {results['duration_s']:g} s per run"
    )
    for key, what in (
        ("report", "rigs and seeds NOT tuned on"),
        ("tuned", "rigs and seeds the defaults were chosen on"),
    ):
        part = results[key]
        p("")
        rigs = ", ".join(part["rigs"])
        print_summary(f"{what}: rigs {rigs}; seeds {part['seeds']}", part["summary"], file=file)
        x = part["nrmse_vs_paper"]
        p(
            f"torque NRMSE, defaults minus paper variant on the same run: at most "
            f"{x['max_excess']:+.2f} points ({x['runs_worse']} runs worse)"
        )
