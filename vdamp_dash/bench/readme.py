"""The README's (and docs') benchmark blocks, rendered from the benches' committed results.

Each block of ``README.md`` and ``docs/*.md`` between ``<!-- bench:NAME -->`` and ``<!-- /bench:NAME -->`` is made
from ``docs/bench/NAME.json`` (a run's ``results.json``, with a ``run`` entry saying when and
where it ran) by the bench's own rendering function, the one its printout uses, so the README
shows what the command printed. ``scripts/readme_figures.py`` rewrites the blocks (and reruns a
bench first to refresh its JSON and PNG); ``tests/test_readme_figures.py`` fails while a block
differs from its rendering.
"""

from __future__ import annotations

import datetime
import importlib
import json
import os
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
RESULTS = ROOT / "docs" / "bench"
#: the files whose marked blocks are rendered: the README and the docs beside it
FILES = (README, *sorted((ROOT / "docs").glob("*.md")))

#: block name -> (module, rendering function, PNG the bench writes into --out or None)
BENCHES: dict[str, tuple[str, str, str | None]] = {
    "paper": ("vdamp_dash.bench.paper", "render", None),
    "speed": ("vdamp_dash.bench.speed", "render_speed", "speed.png"),
    "soak": ("vdamp_dash.bench.speed", "render_soak", "soak.png"),
    "pipeline": ("vdamp_dash.bench.pipeline", "render_pipeline", "latency-cpu.png"),
    "record": ("vdamp_dash.bench.record", "render_record", "record.png"),
    "control": ("vdamp_dash.bench.control", "render", "control.png"),
    "wire": ("vdamp_dash.bench.wire", "render_wire", "wire.png"),
}

_BLOCK = re.compile(
    r"(<!-- bench:(?P<name>[a-z-]+) -->\n)(?P<body>.*?)(<!-- /bench:(?P=name) -->)", re.S
)


def run_entry(what: str, note: str) -> dict[str, str]:
    """The ``run`` entry of a result committed to ``docs/bench/``: when it ran (UTC) and where
    (``what`` ran, with this machine's CPUs and load average at the end, then ``note``)."""
    now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    where = f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at the end"
    where = f"{what}, {where}" if what else where
    return {"date": now, "note": f"{where}; {note}" if note else where}


def head_commit() -> str:
    """The checkout's commit, short (what a timing committed to ``docs/bench/`` ran)."""
    done = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT
    )
    return done.stdout.strip()


def bench_results(name: str, out: str | Path, extra: list[str]) -> dict[str, Any]:
    """Run ``vdamp bench NAME --out OUT`` (then ``extra``) and return its ``results.json``;
    exit if it failed (1 is a run that missed a target: its figures stand)."""
    cmd = [sys.executable, "-m", "vdamp_dash.cli", "bench", name, "--out", str(out), *extra]
    print("running:", " ".join(cmd), file=sys.stderr, flush=True)
    done = subprocess.run(cmd, cwd=ROOT)
    if done.returncode not in (0, 1):
        raise SystemExit(f"vdamp bench {name} exited {done.returncode}")
    with open(Path(out) / "results.json") as fh:
        return json.load(fh)


def save(name: str, results: dict[str, Any]) -> None:
    """Write ``docs/bench/NAME.json``."""
    with open(RESULTS / f"{name}.json", "w") as fh:
        json.dump(results, fh, indent=2)
        fh.write("\n")


def load(name: str) -> dict[str, Any]:
    """``docs/bench/NAME.json``."""
    with open(RESULTS / f"{name}.json") as fh:
        return json.load(fh)


def renderer(name: str) -> Callable[[dict[str, Any]], str]:
    modname, func, _ = BENCHES[name]
    return getattr(importlib.import_module(modname), func)


def _provenance(results: dict[str, Any]) -> str:
    run = results.get("run") or {}
    if not run:
        return ""
    return f"Run of {run['date']}: {run['note']}\n\n"


def block(name: str) -> str:
    """The text between a block's markers: where the run comes from, then the printout."""
    if name == "summary":
        return summary()
    if name == "suite":
        return suite()
    results = load(name)
    return f"{_provenance(results)}```\n{renderer(name)(results)}\n```\n"


def _pct(a: float, b: float) -> str:
    return f"{a:.1f}" if f"{a:.1f}" == f"{b:.1f}" else f"{a:.1f}-{b:.1f}"


def summary() -> str:
    """The table of every live-system bench against its target, from the committed JSONs."""
    from vdamp_dash.bench import dash as dash_bench
    from vdamp_dash.bench import pipeline as pipe_bench
    from vdamp_dash.bench import record as rec_bench

    pipe, rec, dash = load("pipeline"), load("record"), load("dash")
    cpu_budget, refresh_budget = dash_bench.CPU_BUDGET, dash_bench.REFRESH_BUDGET
    (q50, t50), (q99, t99) = pipe_bench.LATENCY_TARGETS_MS
    rows = ["| bench | target | figures | met |", "|---|---|---|---|"]
    cases = {(c["case"], c["joints"]): c for c in pipe["cases"]}
    for j in sorted({c["joints"] for c in pipe["cases"]}):
        e, b = cases[("estimator", j)], cases.get(("relay", j))
        lost = e["lost_samples"] + e["lost_estimates"]
        lat = f"p50 {e['latency_p50_ms']:.3f} ms, p99 {e['latency_p99_ms']:.3f} ms"
        if b is not None:
            lat += f" (the bare relay {b['latency_p50_ms']:.3f} / {b['latency_p99_ms']:.3f})"
        target = "zero loss"
        met = lost == 0
        if j == 1:
            target += f"; latency p{100 * q50:.0f} ≤ {t50:g} ms, p{100 * q99:.0f} ≤ {t99:g} ms"
            met = met and e["latency_p50_ms"] <= t50 and e["latency_p99_ms"] <= t99
        rows.append(
            f"| `vdamp bench pipeline`, J = {j}, {e['duration_s']:.0f} s | {target} | "
            f"{lost:,} lost of {e['samples']:,}; {lat}; CPU: sim {e['sim_cpu_pct']:.1f} %, "
            f"estimator {e['estimator_cpu_pct']:.1f} % of a core | {'yes' if met else 'NO'} |"
        )
    runs = dash["runs"]
    cpu = [r["demo_cpu_pct"] for r in runs if r["demo_cpu_pct"] is not None]
    shown = [r["shown_hz"] for r in runs]
    # met where both were measured: a run whose CPU was not recorded does not count as met
    ok = [r for r in runs if r["shown_hz"] >= refresh_budget
          and r["demo_cpu_pct"] is not None and r["demo_cpu_pct"] <= cpu_budget]  # fmt: skip
    missing = f" (not recorded in {len(runs) - len(cpu)})" if len(cpu) < len(runs) else ""
    rows.append(
        f"| `vdamp bench dash`, {len(runs)} runs | demo CPU ≤ {cpu_budget:g} % of a "
        f"core; ≥ {refresh_budget:g} chart refreshes shown a second | demo "
        f"{_pct(min(cpu), max(cpu))} %{missing}; {_pct(min(shown), max(shown))}"
        f" shown | in {len(ok)} of {len(runs)} runs |"
    )
    cases = rec["cases"]
    lost = sum(c["lost"] for c in cases)
    reps = {r["where"]: r["x_real_time"] for r in rec["replays"]}
    rows.append(
        f"| `vdamp bench record` | no loss at J = {max(c['joints'] for c in cases)}; replay with "
        f"re-estimation ≥ {rec_bench.REPLAY_TARGET:g}x real time | {lost:,} lost; "
        + ", ".join(f"J = {c['joints']}: {c['mb_per_min']:.1f} MB per minute" for c in cases)
        + "; replay: "
        + "; ".join(f"{w} {x:.0f}x" for w, x in reps.items())
        + f" | {'yes' if lost == 0 and min(reps.values()) >= rec_bench.REPLAY_TARGET else 'NO'} |"
    )
    run = dash["run"]
    sources = [
        f"pipeline and record: {pipe['run']['date']} and {rec['run']['date']}, the runs of their "
        "blocks below",
        f"dash: {run['date']}, {run['note']}",
    ]
    return "\n".join(rows) + "\n\n" + "\n".join(f"- {s}" for s in sources) + "\n"


def _minutes(seconds: float) -> str:
    m, s = divmod(round(seconds), 60)
    return f"{m} min {s:02d} s"


def suite() -> str:
    """How long the README's test command takes, from ``docs/bench/suite.json`` (written by
    ``scripts/time_suite.py``, which runs it)."""
    results = load("suite")
    runs = []
    for r in results["runs"]:
        outcome = f"{r['passed']:,} passed" + (f", {r['failed']:,} failed" if r["failed"] else "")
        runs.append(
            f"{outcome} in {_minutes(r['pytest_s'])} of pytest "
            f"({_minutes(r['total_s'])} with test.sh's install steps, nothing left to install)"
        )
    return (
        f"`bash scripts/test.sh` at commit {results['commit']}, {results['workers']} pytest-xdist "
        f"workers, {results['run']['date']} ({results['run']['note']}): " + "; ".join(runs) + ".\n"
    )


def rendered(text: str) -> str:
    """``text`` (the README) with every marked block replaced by its rendering."""

    def sub(m: re.Match[str]) -> str:
        return m.group(1) + block(m.group("name")) + m.group(4)

    return _BLOCK.sub(sub, text)


def names(text: str) -> list[str]:
    """The blocks marked in ``text``, in order."""
    return [m.group("name") for m in _BLOCK.finditer(text)]
