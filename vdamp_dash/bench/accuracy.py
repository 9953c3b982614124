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


def _baseline(fn: Callable[..., tuple[np.ndarray, np.ndarray]], order: int, **kw: Any) -> Estimator:
    def run(vel: np.ndarray, tau: np.ndarray):
        d, w = fn(vel, tau, **kw)
        j = np.arange(1, w.shape[1] + 1)
        return d, None, (vel[:, None] ** (2 * j - 1) * w).sum(axis=1)

    return run


def estimators(order_today: int = 2) -> dict[str, Estimator]:
    """Every variant and baseline side by side: the defaults, the paper's algorithm as
    printed, the robust variant with the old defaults, and the three baselines of the bench."""
    old = EstimatorParams(order=order_today).replace(**OLD_DEFAULTS)
    return {
        "vdamp robust (defaults)": vdamp(EstimatorParams()),
        "vdamp paper": vdamp(EstimatorParams(variant="paper", order=2)),
        "vdamp robust (old defaults)": vdamp(old),
        "RLS, constant lambda 0.99": _baseline(ef_rls, 2, lam=0.99),
        "RLS, variable lambda": _baseline(ef_rls, 2, variable=True),
        "sliding-window LS, 200": _baseline(sliding_window_ls, 2, window=200),
    }


#: the robust variant's defaults before issue 21 (beyond ``order = 2``)
OLD_DEFAULTS: dict[str, Any] = {"order": 2}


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
