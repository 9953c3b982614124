"""`vdamp bench speed` and `vdamp bench soak` draw what they measured into a PNG in `--out`."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator

import numpy as np
import pytest
from matplotlib.collections import LineCollection

from estimator import EstimatorParams
from tests.conftest import assert_png
from vdamp_dash.bench import readme, speed
from vdamp_dash.bench.speed import SoakChecks, SpeedRun, soak_figure, speed_figure
from vdamp_dash.cli import main
from vdamp_dash.figures import pyplot, save_png


@pytest.fixture
def cores() -> Iterator[None]:
    """``vdamp bench speed`` pins its process to one core: give the test process its cores back."""
    saved = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    yield
    if saved is not None:
        os.sched_setaffinity(0, saved)


RUNS = [
    SpeedRun("padasip FilterRLS.run, J=1 (baseline)", 40_000.0, 1.0),
    SpeedRun("vdamp run, J=1", 10_000_000.0, 250.0, 800_000.0, "run >= 20x padasip"),
    SpeedRun("vdamp update, J=1", 80_000.0, 2.0),
    SpeedRun("vdamp run, J=1000", 4_000_000.0, None, 5e6, "J=1000 >= 5,000,000"),
]


def test_speed_figure_draws_each_run_its_ratio_and_its_target(tmp_path):
    fig = speed_figure(RUNS, "known numbers")
    (ax,) = fig.axes
    assert ax.get_xscale() == "log"
    bars = sorted(ax.patches, key=lambda p: -p.get_y())  # first run on top
    np.testing.assert_allclose([b.get_width() for b in bars], [r.rate for r in RUNS])
    names = [t.get_text() for t in sorted(ax.get_yticklabels(), key=lambda t: -t.get_position()[1])]
    assert names == [r.name for r in RUNS]
    # a target line across the bar of the run it applies to, and only there
    lines = [c for c in ax.collections if isinstance(c, LineCollection)]
    assert len(lines) == 2
    for line, bar, target in zip(lines, (bars[1], bars[3]), (800_000.0, 5e6), strict=True):
        (seg,) = line.get_segments()
        np.testing.assert_allclose(seg[:, 0], [target, target])
        y = bar.get_y() + bar.get_height() / 2
        assert seg[:, 1].min() < y < seg[:, 1].max()
        assert seg[:, 1].max() - seg[:, 1].min() < 1.0
    texts = [t.get_text() for t in ax.texts]
    assert "250.0x padasip, target met" in texts[1]
    assert "2.0x padasip" in texts[2] and "target" not in texts[2]
    assert texts[0] == "40,000/s\n1.0x padasip (baseline)"
    assert texts[3] == "4,000,000/s\ntarget NOT met"  # 4 M < 5 M
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend == [
        "target: run >= 20x padasip (800,000/s)",
        "target: J=1000 >= 5,000,000 (5,000,000/s)",
    ]
    assert ax.get_title() == "known numbers"
    path = save_png(fig, str(tmp_path / "speed.png"))
    assert_png(path)


def test_soak_checks_keep_every_check_of_p():
    checks = SoakChecks()
    checks.add(0.5, np.diag([2.0, 0.25]))
    checks.add(1.0, np.array([[1.0, 0.5], [0.5, 1.0]]))
    assert checks.hours == [0.5, 1.0]
    np.testing.assert_allclose(checks.min_eig, [0.25, 0.5])
    np.testing.assert_allclose(checks.trace, [2.25, 2.0])
    assert checks.asym == [0.0, 0.0]


def test_soak_figure_draws_min_eigenvalue_and_trace_against_hours(tmp_path):
    checks = SoakChecks(
        hours=[1.0, 2.0, 3.0, 4.0],
        min_eig=[1e-2, 2e-3, 5e-3, 1e-3],
        trace=[80.0, 1.0, 0.5, 2.0],
        asym=[0.0] * 4,
    )
    fig = soak_figure(checks, "known checks")
    top, bottom = fig.axes
    assert top.get_yscale() == "log" and bottom.get_yscale() == "log"
    (eig,) = top.get_lines()
    np.testing.assert_allclose(eig.get_xdata(), checks.hours)
    np.testing.assert_allclose(eig.get_ydata(), checks.min_eig)
    (trace,) = bottom.get_lines()
    np.testing.assert_allclose(trace.get_xdata(), checks.hours)
    np.testing.assert_allclose(trace.get_ydata(), checks.trace)
    assert "lowest 1.000e-03" in top.get_title()
    assert "highest 8.000e+01" in bottom.get_title()
    assert bottom.get_xlabel() == "simulated hours"
    assert_png(save_png(fig, str(tmp_path / "soak.png")))


def test_soak_figure_draws_each_blocks_damping_range_when_kept():
    checks = SoakChecks()
    for hours, d in ((1.0, [2.5, 3.5]), (2.0, [-22.7, 7.2]), (3.0, [2.9, 3.1])):
        checks.add(hours, np.eye(2), np.array(d))
    assert checks.damping_lo == [2.5, -22.7, 2.9] and checks.damping_hi == [3.5, 7.2, 3.1]
    fig = soak_figure(checks)
    *_, damping = fig.axes
    assert len(fig.axes) == 3
    lo, hi, _true = damping.get_lines()
    np.testing.assert_allclose(lo.get_ydata(), checks.damping_lo)
    np.testing.assert_allclose(hi.get_ydata(), checks.damping_hi)
    assert "lowest -22.70, highest 7.20" in damping.get_title()
    assert damping.get_xlabel() == "simulated hours"
    pyplot().close(fig)


def test_soak_figure_marks_checks_where_p_is_not_positive_definite():
    checks = SoakChecks(
        hours=[1.0, 2.0, 3.0],
        min_eig=[1e-2, -1e-4, 1e-3],
        trace=[1.0, 1.0, 1.0],
        asym=[0.0] * 3,
    )
    fig = soak_figure(checks)
    top, _ = fig.axes
    good, bad = top.get_lines()
    # the line breaks at the failed check rather than bridging it
    np.testing.assert_allclose(good.get_xdata(), [1.0, 2.0, 3.0])
    np.testing.assert_allclose(good.get_ydata(), [1e-2, np.nan, 1e-3])
    np.testing.assert_allclose(bad.get_xdata(), [2.0])
    assert bad.get_ydata()[0] < 1e-3  # drawn below every positive value, on the log axis
    assert "not positive definite (1 checks)" in top.get_legend().get_texts()[1].get_text()
    assert "lowest -1.000e-04" in top.get_title()
    pyplot().close(fig)


def test_bench_speed_short_run_writes_its_figure(tmp_path, capsys, cores, monkeypatch):
    drawn: list[list[SpeedRun]] = []

    def spy(runs, title):
        drawn.append(runs)
        return speed_figure(runs, title)

    monkeypatch.setattr(speed, "speed_figure", spy)
    out = tmp_path / "fig"
    argv = ["bench", "speed", "--samples", "2000", "--repeats", "1", "--out", str(out)]
    assert main(argv) == 0
    text = capsys.readouterr().out
    lines = text.splitlines()
    # what it printed is the rendering of its results.json (the README's block is rendered so)
    results = json.loads((out / "results.json").read_text())
    assert text.startswith(speed.render_speed(results) + "\nfigure: ")
    assert len(results["runs"]) == 4
    order = EstimatorParams().order
    assert lines[0].startswith(f"vdamp bench speed (2000 samples, variant robust, order {order}")
    assert lines[1].split() == ["run", "samples/s", "x", "padasip"]
    assert lines[2].startswith("padasip FilterRLS.run, J=1 (baseline)")
    assert lines[5].startswith("vdamp DampingEstimator.run, J=1000")
    assert lines[6].startswith("target: run >= 20x padasip: ")
    assert lines[-1] == f"figure: {out / 'speed.png'}"
    assert_png(out / "speed.png")
    # the figure has the runs of the table, with their targets
    (runs,) = drawn
    for run, line in zip(runs, lines[2:6], strict=True):
        assert line.startswith(run.name) and f"{run.rate:,.0f}" in line
    assert runs[1].target == pytest.approx(20 * runs[0].rate)
    assert runs[3].target == 5e6 and runs[3].ratio is None


def test_bench_soak_short_run_writes_its_figure(tmp_path, capsys, monkeypatch):
    drawn: list[SoakChecks] = []

    def spy(checks, title):
        drawn.append(checks)
        return soak_figure(checks, title)

    monkeypatch.setattr(speed, "soak_figure", spy)
    out = tmp_path / "fig"
    # 0.12 h at 1 kHz: 432,000 samples, three checks of P
    assert main(["bench", "soak", "--hours", "0.12", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    lines = text.splitlines()
    results = json.loads((out / "results.json").read_text())
    assert text.startswith(speed.render_soak(results) + "\nfigure: ")
    # seeded: the first two (whole) blocks are those of the README's 24 h run
    committed = readme.load("soak")["blocks"]
    assert {k: v[:2] for k, v in results["blocks"].items()} == pytest.approx(
        {k: v[:2] for k, v in committed.items()}, rel=1e-9
    )
    assert lines[0].startswith("vdamp bench soak: 432,000 samples (0.1 h at 1000 Hz) in ")
    (checks,) = drawn
    np.testing.assert_allclose(checks.hours, [200_000 / 3.6e6, 400_000 / 3.6e6, 0.12])
    assert min(checks.min_eig) > 0 and max(checks.asym) == 0
    # the figure has every check the printed worst values were taken from
    assert lines[1].startswith(f"  min eigenvalue of P {min(checks.min_eig):.3e} (must be > 0), ")
    assert f"max trace {max(checks.trace):.3e}," in lines[1]
    assert lines[2].startswith(
        f"  damping range after the first second: [{min(checks.damping_lo):.2f}, "
        f"{max(checks.damping_hi):.2f}] "
    )
    assert lines[-1] == f"figure: {out / 'soak.png'}"
    assert_png(out / "soak.png")
