"""The README's benchmark blocks are what the benches print: rendered from the committed
results in docs/bench/ by the benches' own rendering functions, and bench paper (seeded,
deterministic) still reproduces its committed results."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from vdamp_dash.bench import paper, readme

BLOCKS = {"suite", "paper", "speed", "soak", "pipeline", "record", "summary"}


def test_every_bench_block_of_the_readme_is_the_rendering_of_its_committed_json():
    text = readme.README.read_text()
    assert set(readme.names(text)) == BLOCKS
    assert readme.rendered(text) == text, (
        "README.md's benchmark blocks differ from docs/bench/*.json: "
        "run `python scripts/readme_figures.py`"
    )


def test_the_docs_blocks_are_the_rendering_of_the_committed_json_too():
    docs = {p.name: p.read_text() for p in readme.FILES if p != readme.README}
    assert "record" in readme.names(docs["recording.md"])
    for name, text in docs.items():
        assert readme.rendered(text) == text, f"docs/{name}: run `python scripts/readme_figures.py`"


def test_a_figure_changed_by_hand_in_a_block_is_caught():
    text = readme.README.read_text()
    row = next(ln for ln in text.splitlines() if ln.startswith("constant   vdamp robust"))
    stale = text.replace(row, row.replace("%", "0%", 1))
    assert stale != text
    assert readme.rendered(stale) == text


def test_the_script_checks_the_readme():
    done = subprocess.run(
        [sys.executable, str(readme.ROOT / "scripts" / "readme_figures.py"), "--check"],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr


def _same(a, b, path="results"):
    """Equal ints and strings, floats to 1e-9 relative (NaN equal to NaN)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _same(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{path}[{k}]")
    elif isinstance(a, float) or isinstance(b, float):
        assert (math.isnan(a) and math.isnan(b)) or math.isclose(a, b, rel_tol=1e-9), path
    else:
        assert a == b, path


@pytest.mark.slow
def test_bench_paper_today_reproduces_the_committed_results():
    """A change to the estimator or the rig that moves the paper's figures fails here until the
    README is regenerated (`python scripts/readme_figures.py --run paper`)."""
    committed = readme.load("paper")
    d, seed = committed["duration_s"], committed["seed"]
    exps = [paper.experiment(name, d, seed) for name in ("constant", "eq31")]
    today = paper.results_of(exps, paper.friction_tables(seed), d, seed)
    today = json.loads(json.dumps(today))
    committed.pop("run")
    # the accuracy tables (127 runs on other rigs and seeds) are not rerun here: their block in
    # the README is checked against this JSON's rendering, and bench accuracy has its own tests
    committed.pop("accuracy", None)
    _same(today, committed)
    assert paper.render(today) == paper.render(committed)


# That each bench prints the rendering of the results.json it writes is checked where its own
# tests run it (tests/test_bench_paper.py, test_bench_speed.py, test_bench_record.py,
# test_bench_pipeline.py), on the run they make anyway.


def test_bench_dash_prints_the_rendering_of_its_results_json(capsys):
    import argparse

    from vdamp_dash.bench import dash

    parser = argparse.ArgumentParser()
    dash.add_dash_arguments(parser)
    args = parser.parse_args([])
    r = dash.Result(cpu=16.0, threads={"sim-rig1": 9.0}, load=(1.0, 0.5, 0.2), shown_hz=19.0,
                    raf_hz=30.0, probe_ms=(30.0, 31.0), timeline=dash.Timeline.empty())  # fmt: skip
    assert dash._report(args, r) == 1  # 19 shown < 20
    results = json.loads(json.dumps(dash.results_of(args, r)))
    assert capsys.readouterr().out == dash.render_dash(results) + "\n"
    assert "| NO" in dash.render_dash(results)
