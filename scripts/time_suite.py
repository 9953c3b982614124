"""Time the README's test command and write ``docs/bench/suite.json`` (the README's suite block).

    python scripts/time_suite.py --runs 2 --note "the idle 2-core build VM"

Runs ``bash scripts/test.sh`` (installs included) ``--runs`` times, takes each run's outcome
and pytest's own time from pytest's last line (``1816 passed in 398.30s``), then renders the
blocks (``scripts/readme_figures.py``). A run that fails is recorded as it is.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time

from vdamp_dash.bench import readme

_SUMMARY = re.compile(r"^=*\s*(?P<counts>.*?) in (?P<seconds>[0-9.]+)s\b")
_COUNT = re.compile(r"(?P<n>\d+) (?P<what>passed|failed|error|errors|skipped)")


def one_run(extra: list[str]) -> dict[str, float | int]:
    """Run the test command once; its outcome and times."""
    t0 = time.monotonic()
    done = subprocess.run(
        ["bash", str(readme.ROOT / "scripts" / "test.sh"), "-q", "-p", "no:cacheprovider", *extra],
        capture_output=True,
        text=True,
        cwd=readme.ROOT,
    )
    total = time.monotonic() - t0
    last = next((m for ln in reversed(done.stdout.splitlines()) if (m := _SUMMARY.match(ln))), None)
    if last is None:
        sys.stderr.write(done.stdout[-4000:] + done.stderr[-4000:])
        raise SystemExit(f"scripts/test.sh exited {done.returncode} with no pytest summary")
    counts = {m["what"]: int(m["n"]) for m in _COUNT.finditer(last["counts"])}
    failed = counts.get("failed", 0) + counts.get("error", 0) + counts.get("errors", 0)
    for line in done.stdout.splitlines():  # a run that failed says what failed
        if line.startswith(("FAILED ", "ERROR ")):
            sys.stderr.write(f"  {line}\n")
    return {
        "passed": counts.get("passed", 0),
        "failed": failed,
        "pytest_s": float(last["seconds"]),
        "total_s": total,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1, help="how many runs (default 1)")
    parser.add_argument("--note", default="", help="where and how it ran, kept in the JSON")
    parser.add_argument("extra", nargs="*", help="arguments for pytest (after --)")
    args = parser.parse_args()
    commit = readme.head_commit()
    runs = []
    for k in range(args.runs):
        print(f"run {k + 1} of {args.runs}: bash scripts/test.sh", file=sys.stderr, flush=True)
        runs.append(one_run(args.extra))
        print(f"  {runs[-1]}", file=sys.stderr, flush=True)
    results = {
        "commit": commit,
        "workers": int(os.environ.get("VDAMP_TEST_WORKERS", "3")),
        "runs": runs,
        "run": readme.run_entry("", args.note),
    }
    readme.save("suite", results)
    return subprocess.run(
        [sys.executable, str(readme.ROOT / "scripts" / "readme_figures.py")]
    ).returncode


if __name__ == "__main__":
    sys.exit(main())
