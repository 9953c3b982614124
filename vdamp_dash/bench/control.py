"""``vdamp bench control``: open- and closed-loop damping control side by side (issue 22).

Every scenario runs twice on the same rig, seed and hand: with eq. 25 open loop (the rig's
controller model as given) and with :class:`sim.control.DampingController` closed loop (eq. 25
with the friction parameters it identifies online). Both are scored against the damping the rig
renders, :func:`sim.control.rendered_damping` at the measured velocity with the parameters the
controller used at each sample, where the force is not clamped, ``|v| > 0.3`` rad/s and after
2 s (the scoring of ``vdamp bench paper``'s accuracy tables, :mod:`vdamp_dash.bench.accuracy`).

Rigs: the physics family of the estimator's accuracy bench (eq. 23 friction with Stribeck and
pre-sliding the controller does not model, piezo lag, 12-bit encoder, second-order
differentiator, torque noise, holds). The controller's defaults were chosen on
:data:`~vdamp_dash.bench.accuracy.TUNE_RIGS` with ``TUNE_MISMATCH`` and seeds 1-2; the bench
reports :data:`~vdamp_dash.bench.accuracy.HELDOUT_RIGS` with the held-out model errors and
:data:`EXTRA_MISMATCH` (other signs and sizes, drawn once), seeds 11-13 (``--tuned`` adds the
tuning set, marked as such). Each run simulates :data:`JOINTS` independent joints.

Also measured: after each step of a stepped reference, the time in motion (``|v| > 0.3``, not
saturated) until the rendered damping stays within 10 % of the new reference; and over holds,
the largest commanded force while the link is still and how far the identified parameters
move across a hold (wind-up).

Prints one table, writes ``control.png`` and ``results.json`` into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim import Excitation, RigParams, simulate
from sim.control import FRICTION_NAMES, rendered_damping_of
from vdamp_dash.bench.accuracy import (
    HELDOUT_MISMATCH,
    HELDOUT_RIGS,
    STARTUP_S,
    TUNE_MISMATCH,
    TUNE_RIGS,
    V_SCORE,
)

#: joints (independent hands and noise) per run
JOINTS = 3
TUNE_SEED = 1
REPORT_SEED = 11
#: further held-out model errors, written down before any run: other signs and sizes in 15-30 %
EXTRA_MISMATCH: tuple[dict[str, float], ...] = (
    {"C_p": 0.27, "C_a": -0.18, "mu_p": 0.16, "mu_a": 0.29},
    {"C_p": -0.16, "C_a": 0.22, "mu_p": -0.28, "mu_a": 0.18},
    {"C_p": 0.22, "C_a": -0.29, "mu_p": -0.17, "mu_a": -0.24},
)
EQ31 = {"profile": "eq31"}
STEPS = {"profile": "steps", "values": [1.5, 4.0, 2.5, 5.0, 2.0], "period": 6.0}
HOLDS = Excitation(hold_duration=2.0, hold_every=8.0)
#: a step is met when the rendered damping stays within this of the new reference
STEP_TOL = 0.10
#: the link counts as still below this measured speed, rad/s (for the wind-up figures)
V_STILL = 0.05


@dataclass(frozen=True)
class Scenario:
    name: str
    cls: str  # "exact" or "mismatch"
    reference: dict[str, Any]
    excitation: Excitation
    error: dict[str, float]


def scenarios(mismatches: tuple[dict[str, float], ...]) -> list[Scenario]:
    none = dict.fromkeys(FRICTION_NAMES, 0.0)
    manual = Excitation()
    out = [
        Scenario("constant 3", "exact", {"profile": "constant", "value": 3.0}, manual, none),
        Scenario("eq31", "exact", EQ31, manual, none),
        Scenario("steps", "exact", STEPS, manual, none),
        Scenario("eq31 holds", "exact", EQ31, HOLDS, none),
    ]
    for k, err in enumerate(mismatches):
        tag = ",".join(f"{n}{err[n]:+.0%}" for n in FRICTION_NAMES)
        out.append(Scenario(f"m{k + 1} eq31 ({tag})", "mismatch", EQ31, manual, err))
        out.append(Scenario(f"m{k + 1} steps+holds", "mismatch", STEPS, HOLDS, err))
    return out


def run_pair(sc: Scenario, rig: dict[str, float], seed: int, duration: float) -> dict[str, Any]:
    """Both loops of one scenario on one rig: the scores and the time series of joint 0."""
    params = RigParams().replace(**rig, **{f"model_error_{n}": e for n, e in sc.error.items()})
    out: dict[str, Any] = {}
    for loop in ("open", "closed"):
        t0 = time.perf_counter()
        r = simulate(duration, JOINTS, seed, sc.excitation, sc.reference, params,
                     closed_loop=True if loop == "closed" else None)  # fmt: skip
        wall = time.perf_counter() - t0
        d_r = rendered_damping_of(r)
        rel = d_r / r.damping_ref - 1.0
        mask = (~r.saturated) & (np.abs(r.velocity) > V_SCORE) & (r.t[:, None] >= STARTUP_S)
        moving = (~r.saturated) & (np.abs(r.velocity) > V_SCORE)
        out[loop] = {
            "errors": np.abs(rel[mask]),
            "cold_s": cold_start(r, rel, moving),
            "steps": step_times(r, rel, mask) if sc.reference["profile"] == "steps" else [],
            "windup": windup(r),
            "nonfinite": int((~np.isfinite(r.normal_force)).sum()),
            "max_force": float(np.max(r.normal_force)),
            "wall_s": wall,
            "series": (r.t, r.damping_ref[:, 0], d_r[:, 0], mask[:, 0]),
        }
    return out


def step_times(r: Any, rel: np.ndarray, mask: np.ndarray) -> list[float]:
    """For each reference step after the first segment, each joint: the time in motion (scored
    samples) from the step until the error stays within :data:`STEP_TOL` for the rest of the
    segment, s (inf if it never does)."""
    d = r.damping_ref
    changes = np.flatnonzero(np.any(np.diff(d, axis=0) != 0, axis=1)) + 1
    bounds = [*changes.tolist(), d.shape[0]]
    out = []
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        for j in range(d.shape[1]):
            m = mask[a:b, j]
            bad = m & (np.abs(rel[a:b, j]) > STEP_TOL)
            if not m.any():
                continue
            last_bad = np.flatnonzero(bad)
            if last_bad.size == 0:
                out.append(0.0)
                continue
            k = int(last_bad[-1]) + 1
            out.append(float(m[:k].sum() / r.rate) if m[k:].any() else float("inf"))
    return out


def cold_start(r: Any, rel: np.ndarray, moving: np.ndarray) -> list[float]:
    """Per joint, the time in motion (``moving`` samples) from power-up until the error stays
    within :data:`STEP_TOL` for the rest of the run, s (the learning's start-up; not scored)."""
    out = []
    for j in range(rel.shape[1]):
        bad = np.flatnonzero(moving[:, j] & (np.abs(rel[:, j]) > STEP_TOL))
        out.append(float(moving[: bad[-1] + 1, j].sum() / r.rate) if bad.size else 0.0)
    return out


def windup(r: Any) -> dict[str, float]:
    """The largest force commanded while the link is still (N), and the largest change of the
    controller's parameters across a stretch of stillness longer than 0.5 s (relative)."""
    still = np.abs(r.velocity) < V_STILL
    force_still = float(np.max(np.where(still, r.normal_force, 0.0)))
    drift = 0.0
    if r.law_params is not None:
        for j in range(still.shape[1]):
            s = np.concatenate([[False], still[:, j], [False]]).astype(np.int8)
            starts = np.flatnonzero(np.diff(s) == 1)
            ends = np.flatnonzero(np.diff(s) == -1)
            for a, b in zip(starts, ends, strict=True):
                if b - a > 0.5 * r.rate and a > 0 and b < still.shape[0]:
                    before, after = r.law_params[a - 1, j], r.law_params[b, j]
                    drift = max(drift, float(np.max(np.abs(after / before - 1.0))))
    return {"force_still_N": force_still, "param_drift": drift}


def _pct(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q) * 100.0) if x.size else float("nan")


def evaluate(rigs: dict[str, dict[str, float]], mismatches, seed: int, duration: float,
             label: str, file=None) -> dict[str, Any]:  # fmt: skip
    """Every scenario on every rig, both loops; per-run rows and per-class pooled scores."""
    rows, pooled, series = [], {}, None
    for rig_name, rig in rigs.items():
        for sc in scenarios(mismatches):
            pair = run_pair(sc, rig, seed, duration)
            row: dict[str, Any] = {"set": label, "rig": rig_name, "scenario": sc.name,
                                   "cls": sc.cls}  # fmt: skip
            for loop in ("open", "closed"):
                res = pair[loop]
                e = res["errors"]
                pooled.setdefault((sc.cls, loop), []).append(e)
                steps = [s for s in res["steps"] if np.isfinite(s)]
                row[loop] = {
                    "median_pct": _pct(e, 50),
                    "p95_pct": _pct(e, 95),
                    "scored": int(e.size),
                    "step_max_s": max(res["steps"]) if res["steps"] else None,
                    "step_median_s": float(np.median(steps)) if steps else None,
                    "steps_missed": sum(1 for s in res["steps"] if not np.isfinite(s)),
                    "cold_start_max_s": max(res["cold_s"]),
                    **res["windup"],
                    "max_force_N": res["max_force"],
                    "nonfinite": res["nonfinite"],
                    "wall_s": res["wall_s"],
                }
            if series is None and sc.cls == "mismatch" and "steps" in sc.name:
                series = {loop: pair[loop]["series"] for loop in ("open", "closed")}
                series["title"] = f"{rig_name}, {sc.name}"
            print(
                f"  {label:8s} {rig_name:13s} {sc.name:44s} open "
                f"{row['open']['median_pct']:5.2f}/{row['open']['p95_pct']:5.2f} %  closed "
                f"{row['closed']['median_pct']:5.2f}/{row['closed']['p95_pct']:5.2f} %",
                file=file or sys.stdout,
                flush=True,
            )
            rows.append(row)
    classes = {}
    for (cls, loop), parts in pooled.items():
        e = np.concatenate(parts)
        classes.setdefault(cls, {})[loop] = {"median_pct": _pct(e, 50), "p95_pct": _pct(e, 95),
                                             "scored": int(e.size)}  # fmt: skip
    return {"rows": rows, "classes": classes, "series": series}


def targets(rep: dict[str, Any]) -> list[tuple[str, str, bool]]:
    """The issue's targets against a report set's figures: (target, figure, met)."""
    c, out = rep["classes"], []
    mo, mc = c["mismatch"]["open"], c["mismatch"]["closed"]
    out.append(("mismatch: closed median <= 1 %", f"{mc['median_pct']:.2f} %",
                mc["median_pct"] <= 1.0))  # fmt: skip
    out.append(("mismatch: closed median <= open median / 5",
                f"{mc['median_pct']:.2f} vs {mo['median_pct']:.2f} / 5",
                mc["median_pct"] <= mo["median_pct"] / 5))  # fmt: skip
    out.append(("mismatch: closed p95 <= 5 %", f"{mc['p95_pct']:.2f} %", mc["p95_pct"] <= 5.0))
    eo, ec = c["exact"]["open"], c["exact"]["closed"]
    out.append(("exact: closed median <= open + 0.5 points",
                f"{ec['median_pct']:.2f} vs {eo['median_pct']:.2f}",
                ec["median_pct"] <= eo["median_pct"] + 0.5))  # fmt: skip
    out.append(("exact: closed p95 <= open + 2 points",
                f"{ec['p95_pct']:.2f} vs {eo['p95_pct']:.2f}",
                ec["p95_pct"] <= eo["p95_pct"] + 2.0))  # fmt: skip
    steps = [
        r["closed"]["step_max_s"] for r in rep["rows"] if r["closed"]["step_max_s"] is not None
    ]
    worst = max(steps) if steps else float("nan")
    out.append(("steps: within 10 % in < 1 s of motion (closed, worst step)",
                f"{worst:.2f} s", bool(steps) and worst < 1.0))  # fmt: skip
    drift = max(r["closed"]["param_drift"] for r in rep["rows"])
    fstill = max(r["closed"]["force_still_N"] for r in rep["rows"])
    fstill_open = max(r["open"]["force_still_N"] for r in rep["rows"])
    nonfinite = sum(r["closed"]["nonfinite"] for r in rep["rows"])
    out.append(("holds: parameters still across holds (closed, largest change)",
                f"{drift:.1e}", drift < 1e-9))  # fmt: skip
    out.append(("holds/reversals: force while still, largest, closed <= open + 5 N",
                f"{fstill:.1f} vs {fstill_open:.1f} N", fstill <= fstill_open + 5.0))  # fmt: skip
    out.append(("non-finite commands (closed)", str(nonfinite), nonfinite == 0))
    return out


def render(results: dict[str, Any]) -> str:
    """The tables and targets ``vdamp bench control`` prints, from its ``results.json`` (the
    block of docs/control.md is rendered so)."""
    lines: list[str] = []
    p = lines.append
    for label, rep in results["sets"].items():
        p(f"{label} rigs (seed {rep['seed']}, {results['joints']} joints, "
          f"{results['duration']:g} s each)")  # fmt: skip
        p(f"{'class':10s} {'open median':>12s} {'open p95':>9s} {'closed median':>14s} "
          f"{'closed p95':>11s} {'scored':>9s}")  # fmt: skip
        for cls, d in rep["classes"].items():
            o, c = d["open"], d["closed"]
            p(f"{cls:10s} {o['median_pct']:11.2f}% {o['p95_pct']:8.2f}% "
              f"{c['median_pct']:13.2f}% {c['p95_pct']:10.2f}% {c['scored']:9d}")  # fmt: skip
        p("")
    for label, rep in results["sets"].items():
        cold = [r["closed"]["cold_start_max_s"] for r in rep["rows"] if r["cls"] == "mismatch"]
        p(f"{label}: closed loop from power-up with a wrong model, motion until within 10 % "
          f"for good (worst joint per run): median {np.median(cold):.2f} s, "
          f"worst {max(cold):.2f} s (not scored: the first 2 s are left out)")  # fmt: skip
    p("")
    p("targets (held-out set)")
    for name, fig, ok in results["targets"]:
        p(f"  {'met    ' if ok else 'NOT MET'}  {name}: {fig}")
    return "\n".join(lines)


def figure(results: dict[str, Any]) -> Any:
    from vdamp_dash.figures import pyplot

    plt = pyplot()
    rep = results["sets"]["held-out"]
    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(11, 8))
    rows = rep["rows"]
    x = np.arange(len(rows))
    for k, (loop, color) in enumerate((("open", "tab:red"), ("closed", "tab:blue"))):
        med = [r[loop]["median_pct"] for r in rows]
        p95 = [r[loop]["p95_pct"] for r in rows]
        ax0.bar(x + (k - 0.5) * 0.4, p95, 0.4, color=color, alpha=0.35, label=f"{loop} p95")
        ax0.bar(x + (k - 0.5) * 0.4, med, 0.4, color=color, label=f"{loop} median")
    ax0.axhline(1.0, color="k", lw=0.8, ls=":")
    ax0.axhline(5.0, color="k", lw=0.8, ls="--")
    ax0.set_xticks(x, [f"{r['rig']}\n{r['scenario'][:18]}" for r in rows], rotation=90,
                   fontsize=6)  # fmt: skip
    ax0.set_ylabel("|rendered / reference - 1|, %")
    ax0.set_title("rendered damping error, held-out rigs (dotted 1 %, dashed 5 %)")
    ax0.legend(fontsize=7, ncol=4)
    s = rep["series"]
    if s is not None:
        t, ref, d_open, m_open = s["open"]
        _, _, d_closed, m_closed = s["closed"]
        ax1.plot(t, ref, "k", lw=1.2, label="reference")
        ax1.plot(t, np.where(m_open, d_open, np.nan), ".", color="tab:red", ms=1,
                 label="rendered, open loop")  # fmt: skip
        ax1.plot(t, np.where(m_closed, d_closed, np.nan), ".", color="tab:blue", ms=1,
                 label="rendered, closed loop")  # fmt: skip
        ax1.set_title(f"{s['title']} (joint 0; scored samples only)")
        ax1.set_xlabel("t, s")
        ax1.set_ylabel("damping, N m s/rad")
        ax1.legend(fontsize=7, markerscale=8)
    return fig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=30.0, help="s per run (default 30)")
    parser.add_argument("--out", default="out/bench-control", help="folder for PNG and JSON")
    parser.add_argument("--tuned", action="store_true",
                        help="also run the tuning rigs and seeds (reported apart)")  # fmt: skip
    parser.add_argument("--no-figures", action="store_true", help="no PNG")


def run(args: argparse.Namespace) -> int:
    from vdamp_dash.errors import CliError
    from vdamp_dash.figures import out_folder_problem, save_png

    if not (np.isfinite(args.duration) and 5.0 <= args.duration <= 3600.0):
        raise CliError(f"--duration {args.duration}: must be in [5, 3600] s")
    problem = out_folder_problem(args.out)
    if problem:
        raise CliError(problem)
    results: dict[str, Any] = {"duration": args.duration, "joints": JOINTS, "sets": {}}
    sets = [("held-out", HELDOUT_RIGS, (*HELDOUT_MISMATCH, *EXTRA_MISMATCH), REPORT_SEED)]
    if args.tuned:
        sets.insert(0, ("tuned", TUNE_RIGS, TUNE_MISMATCH, TUNE_SEED))
    for label, rigs, mism, seed in sets:
        rep = evaluate(rigs, mism, seed, args.duration, label)
        rep["seed"] = seed
        results["sets"][label] = rep
    results["targets"] = targets(results["sets"]["held-out"])
    print(render(results))
    os.makedirs(args.out, exist_ok=True)
    if not args.no_figures:
        path = save_png(figure(results), os.path.join(args.out, "control.png"))
        print(f"figure: {path}")
    for rep in results["sets"].values():
        rep.pop("series", None)
    path = os.path.join(args.out, "results.json")
    with open(path, "w") as fh:
        json.dump(results, fh, indent=1, default=float)
    print(f"results: {path}")
    return 0
