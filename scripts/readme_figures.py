"""Rewrite the benchmark blocks of README.md and docs/*.md from the results in docs/bench/.

    python scripts/readme_figures.py                 # render docs/bench/*.json into README.md
    python scripts/readme_figures.py --check         # exit 1 if a block differs (what the test checks)
    python scripts/readme_figures.py --run paper --note "the 2-core build VM, otherwise idle"
    python scripts/readme_figures.py --run pipeline --note "..." -- --duration 600 --baseline 60

``--run NAME`` first runs ``vdamp bench NAME`` (with the arguments after ``--``) into a
temporary folder, copies its ``results.json`` to ``docs/bench/NAME.json`` (with the date and
``--note`` as its ``run``) and its PNG to ``docs/bench/NAME.png``, then renders the blocks.
The blocks are marked in README.md as ``<!-- bench:NAME -->`` ... ``<!-- /bench:NAME -->``.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

from vdamp_dash.bench import readme


def run_bench(name: str, note: str, extra: list[str]) -> None:
    _, _, png = readme.BENCHES[name]
    with tempfile.TemporaryDirectory(prefix=f"vdamp-readme-{name}-") as out:
        results = readme.bench_results(name, out, extra)
        results["run"] = readme.run_entry(f"`vdamp bench {' '.join([name, *extra])}`", note)
        readme.save(name, results)
        if png is not None:
            shutil.copyfile(Path(out) / png, readme.RESULTS / f"{name}.png")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only check; exit 1 if stale")
    parser.add_argument("--run", choices=sorted(readme.BENCHES), help="rerun this bench first")
    parser.add_argument("--note", default="", help="where and how it ran, kept in the JSON")
    parser.add_argument("extra", nargs="*", help="arguments for the bench (after --)")
    args = parser.parse_args()
    if args.run:
        run_bench(args.run, args.note, args.extra)
    stale = []
    for path in readme.FILES:
        text = path.read_text()
        new = readme.rendered(text)
        if new == text:
            continue
        stale.append(path)
        if not args.check:
            path.write_text(new)
            print(f"{path.name}: blocks {', '.join(readme.names(new))} rendered", file=sys.stderr)
    if args.check and stale:
        names = ", ".join(p.name for p in stale)
        print(f"{names}: benchmark blocks differ from docs/bench/*.json", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
