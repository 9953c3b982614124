"""`vdamp bench pipeline` runs its processes with the config it is given (a short real run), and
draws its figure from the latencies it measured."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.conftest import PNG_SIGNATURE, assert_png
from vdamp_dash.bench.pipeline import (
    FIGURE,
    LATENCY_EDGES_MS,
    CaseResult,
    draw_results,
    exceedance,
    latency_histogram,
    plot_results,
    render_pipeline,
)
from vdamp_dash.cli import main


def _case(case: str, joints: int, lat_ms: np.ndarray, cpu: tuple[float, float, float], lost=0):
    return CaseResult(
        case=case,
        joints=joints,
        duration_s=10.0,
        samples=lat_ms.size,
        lost_samples=lost,
        estimates=lat_ms.size,
        lost_estimates=0,
        latency_p50_ms=float(np.percentile(lat_ms, 50)),
        latency_p99_ms=float(np.percentile(lat_ms, 99)),
        latency_max_ms=float(lat_ms.max()),
        sim_cpu_pct=cpu[0],
        estimator_cpu_pct=cpu[1],
        hub_cpu_pct=cpu[2],
        sim_late=0,
        sim_dropped=0,
        est_dropped=0,
        est_missing=0,
        est_rejected=0,
        est_p50_ms=None,
        est_p99_ms=None,
        sim_stop_s=0.1,
        estimator_stop_s=0.2,
        latency_counts=latency_histogram(lat_ms),
    )


# 900 estimates 0.11 ms late, 90 at 0.55 ms, 9 at 5.5 ms and one at 42 ms (none on a bin edge)
KNOWN = np.repeat([0.11, 0.55, 5.5, 42.0], [900, 90, 9, 1])


def _results():
    return [
        _case("estimator", 1, KNOWN, (11.0, 22.0, 33.0), lost=3),
        _case("relay", 1, KNOWN / 2, (12.0, 5.0, 30.0)),
        _case("estimator", 100, KNOWN * 2, (44.0, 55.0, 66.0)),
    ]


def test_the_histogram_counts_every_value_in_its_bin():
    lat = np.array([-0.5, -1e-4, 0.0, 5e-4, 1e-3, 0.2, 0.2, 3.0, 1e4, 2e4, np.nan])
    counts = latency_histogram(lat)
    assert counts.shape == (LATENCY_EDGES_MS.size + 1,)
    assert counts.sum() == 10  # the NaN left out
    assert counts[0] == 2  # negative
    assert counts[1] == 2  # from 0 to 1 us
    assert counts[-1] == 2  # from 10 s on
    k = int(np.searchsorted(LATENCY_EDGES_MS, 0.2, side="right"))
    assert LATENCY_EDGES_MS[k - 1] <= 0.2 < LATENCY_EDGES_MS[k] and counts[k] == 2


def test_the_exceedance_curve_is_the_fraction_at_or_above_each_edge():
    x, y = exceedance(latency_histogram(KNOWN))
    # against the straightforward count, at every edge drawn
    np.testing.assert_array_equal(y, [np.mean(KNOWN >= e) for e in x])
    assert y[0] == 1.0 and x[0] <= KNOWN.min() and x[1] > KNOWN.min()
    assert y[-1] == pytest.approx(1 / KNOWN.size) and x[-1] <= KNOWN.max()
    assert exceedance(latency_histogram([]))[0].size == 0
    assert exceedance(latency_histogram([-1.0, 0.0]))[0].size == 0  # nothing for a log axis


def test_negative_and_tiny_latencies_start_the_curve_below_one_and_are_counted():
    lat = np.concatenate([KNOWN, [-0.02, -0.01, 0.0]])
    x, y = exceedance(latency_histogram(lat))
    assert x[0] > 0 and y[0] == pytest.approx(KNOWN.size / lat.size)
    np.testing.assert_array_equal(y, [np.mean(lat >= e) for e in x])
    fig = draw_results([_case("estimator", 1, lat, (1.0, 2.0, 3.0))])
    legend = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert any("2 seen before their sample, 1 within 1 \u00b5s of it" in t for t in legend), legend


def test_the_figure_draws_the_measured_latencies_and_cpu(tmp_path):
    results = _results()
    fig = draw_results(results, "known numbers")
    lat_j1, cpu_j1, lat_j100, cpu_j100 = fig.axes
    lines = {ln.get_gid(): ln for ln in lat_j1.get_lines()}
    assert {"estimator", "relay"} <= set(lines)
    for case, lat in (("estimator", KNOWN), ("relay", KNOWN / 2)):
        x, y = lines[case].get_xdata(), lines[case].get_ydata()
        np.testing.assert_array_equal(y, [np.mean(lat >= e) for e in x])
        assert lines[case].get_drawstyle() == "steps-post"
    (j100,) = [ln for ln in lat_j100.get_lines() if ln.get_gid() == "estimator"]
    np.testing.assert_array_equal(
        j100.get_ydata(), [np.mean(KNOWN * 2 >= e) for e in j100.get_xdata()]
    )
    assert lat_j1.get_xscale() == "log" and lat_j1.get_yscale() == "log"
    # the targets: p50 <= 0.3 ms at a fraction of 0.5, p99 <= 1 ms at 0.01
    marks = [
        (float(ln.get_xdata()[0]), float(ln.get_ydata()[0]))
        for ln in lat_j1.get_lines()
        if ln.get_gid() == "target"
    ]
    assert marks == [(0.3, 0.5), (1.0, pytest.approx(0.01))]
    # the largest latency of each case, at 1/N
    for case, top in (("estimator", 42.0), ("relay", 21.0)):
        assert list(lines[f"max-{case}"].get_xydata()[0]) == [top, pytest.approx(1 / KNOWN.size)]
    legend = [t.get_text() for t in lat_j1.get_legend().get_texts()]
    assert any("estimator" in t and "lost 3 samples, 0 estimates" in t for t in legend), legend
    p99 = np.percentile(KNOWN, 99)  # 0.5995: between the 990th and 991st value
    assert any(f"p50 0.110, p99 {p99:.3f}, max 42.00 ms" in t for t in legend), legend
    assert any("J = 1" in a.get_title() for a in (lat_j1, cpu_j1))
    assert "J = 100" in lat_j100.get_title()

    def heights(ax, case):
        (bars,) = [c for c in ax.containers if c.patches[0].get_gid() == case]
        return [p.get_height() for p in bars.patches]

    assert heights(cpu_j1, "estimator") == [11.0, 22.0, 33.0]
    assert heights(cpu_j1, "relay") == [12.0, 5.0, 30.0]
    assert heights(cpu_j100, "estimator") == [44.0, 55.0, 66.0]
    assert "known numbers" in fig._suptitle.get_text()

    path = plot_results(results, str(tmp_path / "sub" / "fig.png"), "known numbers")
    assert path == str(tmp_path / "sub" / "fig.png")
    image = assert_png(path)
    assert image.ndim == 3 and image.shape[2] in (3, 4)
    assert image.shape[0] > 600 and image.shape[1] > 1000  # two rows of two panels
    assert image.shape[0] < image.shape[1] * 2


def test_a_case_without_latencies_is_drawn_as_such(tmp_path):
    empty = _case("estimator", 1, np.array([1.0]), (1.0, 2.0, 3.0))
    empty.latency_counts = latency_histogram([])
    fig = draw_results([empty])
    legend = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert any("no latency measured" in t for t in legend), legend
    path = plot_results([empty], str(tmp_path / "empty.png"))
    assert open(path, "rb").read(8) == PNG_SIGNATURE


def test_a_missing_zenoh_config_is_named(tmp_path, capsys):
    missing = tmp_path / "nope.json5"
    assert main(["bench", "pipeline", "--zenoh-config", str(missing), "--duration", "1"]) == 2
    assert f"--zenoh-config {missing}: no such file" in capsys.readouterr().err


def test_out_naming_a_file_is_refused_before_running(tmp_path, capsys):
    file = tmp_path / "a-file"
    file.write_text("")
    assert main(["bench", "pipeline", "--out", str(file), "--duration", "1"]) == 2
    assert f"--out {file}: is a file" in capsys.readouterr().err


def test_a_short_run_with_a_config_reaches_every_process_and_writes_the_figure(tmp_path, capsys):
    # One real run (each takes about 20 s) checks both. The config is a namespace: had it
    # reached the services but not the bench's watcher (or the other way round), their keys
    # would differ and no sample or estimate arrive. (Not the low-latency transport of the
    # README's figures: in one full run its estimator received no sample at all.)
    conf = tmp_path / "namespace.json5"
    conf.write_text('{namespace: "bench-ns"}')
    out = tmp_path / "figs"
    summary = tmp_path / "r.json"
    # (the warm-up counts from the first sample, however long a loaded machine's sim takes)
    argv = ["bench", "pipeline", "--joints", "1", "--duration", "2", "--warmup", "1"]
    argv += ["--baseline", "1", "--zenoh-config", str(conf), "--json", str(summary)]
    main([*argv, "--out", str(out)])
    captured = capsys.readouterr()
    cases = json.loads(summary.read_text())["cases"]
    assert [(c["case"], c["joints"]) for c in cases] == [("estimator", 1), ("relay", 1)]
    assert cases[0]["samples"] > 0 and cases[0]["estimates"] > 0, cases[0]
    assert all("latency_counts" not in c for c in cases)  # --json is what it was
    # what it printed is the rendering of its results.json (the README's block is rendered so)
    results = json.loads((out / "results.json").read_text())
    assert captured.out == render_pipeline(results) + "\n"
    assert [c["case"] for c in results["cases"]] == ["estimator", "relay"]
    png = out / FIGURE
    assert f"figure: {png}" in captured.err
    image = assert_png(png)
    assert image.ndim == 3 and image.shape[0] > 300 and image.shape[1] > 1000
