"""``vdamp bench paper``: the paper's experiments (Sec. III) reproduced on the simulated rig.

1. Constant damping, D_d = 3 Nms/rad (Figs. 5, 7, 8), and time-variant damping, eq. 31
   (Figs. 9, 10), with manual-like motion of the link: the paper's estimator (both variants) and
   three baselines on identical data. Torque NRMSE (eq. 30) and the damping error against the
   reference where the rig can physically produce it (the damping controller's normal force is
   not clamped at 0 or F_max, eq. 27), after a 2 s start-up.
2. A Table I / II analogue: constant normal forces 0, 55, 135, 230 N with harmonic motion,
   eq. 23 identified by batch least squares (eqs. 10, 28-29).

Prints one table, writes PNG figures and ``results.json`` into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from estimator import (
    DampingEstimator,
    EstimatorParams,
    damping_error_stats,
    identify_friction,
    nrmse,
)
from estimator.baselines import ef_rls, sliding_window_ls
from sim import Excitation, simulate

PAPER = {
    "constant": {"nrmse": 2.89, "damping": "max about 5 %"},
    "eq31": {"nrmse": 3.17, "damping": "<10 % high D, up to 30 % low D"},
    "table1": {"C_p": 0.0969, "C_a": 0.003253, "mu_p": 0.4218, "mu_a": 0.01416},
    "table2": {0.0: 22.83, 55.0: 13.66, 135.0: 17.87, 230.0: 19.79},
}
REFERENCES = {
    "constant": {"profile": "constant", "value": 3.0},
    "eq31": {"profile": "eq31"},
}
FORCES = (0.0, 55.0, 135.0, 230.0)
STARTUP_S = 2.0
SW_WINDOW = 200


def add_paper_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--duration",
        type=float,
        default=120.0,
        help="simulated seconds of each of the two estimation experiments (default %(default)s)",
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=1,
        help="seed of the simulated rig's noise and motion (default %(default)s)",
    )
    parser.add_argument(
        "--out",
        default="out/bench-paper",
        help="folder for the PNG figures, table.txt and results.json (default %(default)s)",
    )
    parser.add_argument(
        "--no-figures", action="store_true", help="no PNG figures: the table and JSON only"
    )


@dataclass
class Run:
    label: str
    damping: np.ndarray
    torque_est: np.ndarray
    weights: np.ndarray


def run_estimators(vel: np.ndarray, tau: np.ndarray) -> list[Run]:
    runs = []
    for variant in ("robust", "paper"):
        out = DampingEstimator(EstimatorParams(variant=variant)).run(vel, tau)
        runs.append(Run(f"vdamp {variant}", out.damping, out.torque_est, out.weights))
    V = np.column_stack([vel, vel**3])
    for label, (d, w) in (
        ("RLS, constant lambda 0.95", ef_rls(vel, tau, lam=0.95)),
        ("RLS, constant lambda 0.99", ef_rls(vel, tau, lam=0.99)),
        ("RLS, variable lambda, no directional", ef_rls(vel, tau, variable=True)),
        (f"sliding-window LS, {SW_WINDOW} samples", sliding_window_ls(vel, tau, SW_WINDOW)),
    ):
        runs.append(Run(label, d, (V * w).sum(axis=1), w))
    return runs


def _stats(run: Run, tau: np.ndarray, ref: np.ndarray, mask: np.ndarray) -> dict:
    finite = np.isfinite(run.torque_est)
    row = {"estimator": run.label}
    row["torque_nrmse"] = nrmse(tau[finite], run.torque_est[finite]) if finite.any() else np.nan
    row["nan_samples"] = int((~np.isfinite(run.damping)).sum())
    row.update(damping_error_stats(run.damping, ref, mask))
    return row


def experiment(name: str, duration: float, seed: int) -> dict:
    r = simulate(duration, joints=1, seed=seed, reference=REFERENCES[name])
    vel, tau = r.velocity[:, 0], r.torque[:, 0]
    ref, sat = r.damping_ref[:, 0], r.saturated[:, 0]
    mask = (~sat) & (r.t >= STARTUP_S)
    runs = run_estimators(vel, tau)
    rows = [_stats(run, tau, ref, mask) for run in runs]
    slope = float(np.dot(vel, tau) / np.dot(vel, vel))  # Fig. 5 trend line through the origin
    return {
        "name": name,
        "sim": r,
        "runs": runs,
        "rows": rows,
        "trend_slope": slope,
        "trend_nrmse": nrmse(tau, slope * vel),
        "producible_fraction": float(mask.mean()),
    }


def friction_tables(seed: int, seconds: float = 20.0) -> dict:
    parts = []
    exc = Excitation(kind="sine", amplitude=0.5, frequency=0.5)
    for k, force in enumerate(FORCES):
        r = simulate(seconds, joints=1, seed=seed + k, excitation=exc, force=force)
        parts.append((r.velocity[:, 0], r.normal_force[:, 0], r.torque[:, 0]))
    v, f, tau = (np.concatenate(x) for x in zip(*parts, strict=True))
    fit = identify_friction(v, f, tau, levels=FORCES)
    return {"fit": fit, "forces": FORCES, "velocity": v, "force": f, "torque": tau}


def print_table(exps: list[dict], fr: dict, file=None) -> None:
    file = file or sys.stdout

    def p(*a):
        print(*a, file=file)

    p("vdamp bench paper: the paper's experiments on the simulated CompAct VPDA")
    p("damping error = |D_est - D_ref| / D_ref where the rig can produce D_ref, after 2 s\n")
    head = f"{'experiment':<10} {'estimator':<38} {'torque NRMSE':>12} {'median':>8} {'p95':>8} {'max':>9}"
    p(head)
    p("-" * len(head))
    for e in exps:
        paper = PAPER[e["name"]]
        for row in e["rows"]:
            nan = f"  ({row['nan_samples']} NaN)" if row["nan_samples"] else ""
            p(
                f"{e['name']:<10} {row['estimator']:<38} {row['torque_nrmse']:11.2f}% "
                f"{row['median']:7.2f}% {row['p95']:7.2f}% {row['max']:8.1f}%{nan}"
            )
        p(f"{e['name']:<10} {'paper (real rig)':<38} {paper['nrmse']:11.2f}%   {paper['damping']}")
        if e["name"] == "constant":
            p(
                f"{'':<10} trend line of torque vs velocity (Fig. 5): "
                f"D = {e['trend_slope']:.3f} Nms/rad, NRMSE {e['trend_nrmse']:.2f}% "
                "(paper: 3.02, 2.74%)"
            )
        p(
            f"{'':<10} samples where the rig can produce D_ref: {100 * e['producible_fraction']:.0f}%"
        )
        p("")
    fit = fr["fit"]
    p("Table I analogue (batch LS of eq. 23 on constant-force runs)")
    p(f"{'':<14} {'C_p Nms/rad':>12} {'C_a ms/rad':>12} {'mu_p Nm':>10} {'mu_a m':>10}")
    p(f"{'simulated':<14} {fit.C_p:12.4f} {fit.C_a:12.6f} {fit.mu_p:10.4f} {fit.mu_a:10.5f}")
    t1 = PAPER["table1"]
    p(f"{'paper':<14} {t1['C_p']:12.4f} {t1['C_a']:12.6f} {t1['mu_p']:10.4f} {t1['mu_a']:10.5f}")
    p("Table II analogue (model NRMSE, eq. 30)")
    p(f"{'F_n [N]':<14}" + "".join(f"{f:>9.0f}" for f in FORCES))
    p(f"{'simulated':<14}" + "".join(f"{fit.nrmse_by_force.get(f, np.nan):8.2f}%" for f in FORCES))
    p(f"{'paper':<14}" + "".join(f"{PAPER['table2'][f]:8.2f}%" for f in FORCES))


def run_paper(args: argparse.Namespace) -> int:
    steps = ["constant", "eq31", "friction", "figures"]
    exps: list[dict] = []
    with tqdm(total=len(steps), desc="bench paper", unit="step", file=sys.stderr) as bar:
        for name in ("constant", "eq31"):
            bar.set_postfix_str(name)
            exps.append(experiment(name, args.duration, args.seed))
            bar.update()
        bar.set_postfix_str("friction")
        fr = friction_tables(args.seed)
        bar.update()
        os.makedirs(args.out, exist_ok=True)
        if not args.no_figures:
            bar.set_postfix_str("figures")
            from vdamp_dash.bench import paper_figures

            paper_figures.write_all(exps, fr, args.out)
        bar.update()
    print_table(exps, fr)
    with open(os.path.join(args.out, "table.txt"), "w") as fh:
        print_table(exps, fr, file=fh)
    results = {
        "experiments": [
            {k: e[k] for k in ("name", "rows", "trend_slope", "trend_nrmse", "producible_fraction")}
            for e in exps
        ],
        "table1": {k: getattr(fr["fit"], k) for k in ("C_p", "C_a", "mu_p", "mu_a")},
        "table2": {str(k): v for k, v in fr["fit"].nrmse_by_force.items()},
    }
    with open(os.path.join(args.out, "results.json"), "w") as fh:
        json.dump(results, fh, indent=2)
    print(f"\nfigures and results in {args.out}/", file=sys.stderr)
    return 0
