"""Run ``vdamp bench dash`` several times and write ``docs/bench/dash.json`` (the README's row).

    python scripts/time_dash.py --runs 5 --note "the idle 2-core build VM"

Each run is ``vdamp bench dash`` with its defaults (a fresh demo, one tab), into a folder of its
own; its ``results.json`` gives the run's demo CPU, chart refreshes shown and the machine's speed
(the bench's fixed loop, before and after). The last run's figure becomes
``docs/bench/dash.png``. Then the README's blocks are rendered (``scripts/readme_figures.py``).
A run whose budgets are missed is recorded as it is.
"""

from __future__ import annotations

import argparse
import math
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from vdamp_dash.bench import readme


def _rounded(x: float, digits: int) -> float | None:
    """``x`` to ``digits`` decimals; None (JSON null) where not measured (NaN: no tab)."""
    return None if math.isnan(x) else round(x, digits or None)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="how many runs (default 5)")
    parser.add_argument("--note", default="", help="where and how it ran, kept in the JSON")
    parser.add_argument("extra", nargs="*", help="arguments for vdamp bench dash (after --)")
    args = parser.parse_args()
    commit = readme.head_commit()
    runs = []
    with tempfile.TemporaryDirectory(prefix="vdamp-time-dash-") as tmp:
        for k in range(args.runs):
            print(f"run {k + 1} of {args.runs}: vdamp bench dash", file=sys.stderr, flush=True)
            out = Path(tmp) / f"run{k + 1}"
            r = readme.bench_results("dash", out, args.extra)
            runs.append(
                {
                    "what": f"vdamp bench dash {' '.join(args.extra)}".strip()
                    + f", code of commit {commit}",
                    "demo_cpu_pct": _rounded(r["cpu"], 1),
                    "shown_hz": _rounded(r["shown_hz"], 1),
                    "ws_kbytes_s": _rounded(r.get("ws_kbytes_s", math.nan), 0),
                    "probe_ms": [round(x) for x in r["probe_ms"]],
                }
            )
            print(f"  {runs[-1]}", file=sys.stderr, flush=True)
        shutil.copy(out / "dash.png", readme.RESULTS / "dash.png")
    speeds = [x for run in runs for x in run["probe_ms"]]
    note = f"the bench's fixed loop {min(speeds)}-{max(speeds)} ms over the runs"
    results = {
        "bench": "dash",
        "commit": commit,
        "runs": runs,
        "run": readme.run_entry(
            f"`vdamp bench dash` {args.runs} times", f"{note}; {args.note}" if args.note else note
        ),
    }
    readme.save("dash", results)
    return subprocess.run(
        [sys.executable, str(readme.ROOT / "scripts" / "readme_figures.py")]
    ).returncode


if __name__ == "__main__":
    sys.exit(main())
