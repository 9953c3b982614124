"""The paper's experiments on the simulator: the claims `vdamp bench paper` prints hold."""

from __future__ import annotations

import json

import numpy as np
import pytest

from estimator import DampingEstimator, EstimatorParams
from estimator.baselines import ef_rls, sliding_window_ls
from vdamp_dash.bench import paper
from vdamp_dash.bench.paper import PAPER, experiment, friction_tables
from vdamp_dash.cli import main


@pytest.fixture(scope="module", params=["constant", "eq31"])
def exp(request):
    return experiment(request.param, duration=60.0, seed=3)


def test_robust_variant_meets_the_paper_figures(exp):
    robust = exp["rows"][0]
    assert robust["estimator"] == "vdamp robust"
    assert robust["nan_samples"] == 0
    assert robust["torque_nrmse"] <= PAPER[exp["name"]]["nrmse"]
    assert robust["median"] <= (5.0 if exp["name"] == "constant" else 10.0)


def test_robust_variant_is_at_least_as_accurate_as_the_paper_variant(exp):
    """Robust over every sample vs paper over the samples where it is still finite: as accurate
    in the bulk (median, p95 within 5 %), far better at the worst, and never NaN."""
    robust, paper = exp["rows"][0], exp["rows"][1]
    assert paper["estimator"] == "vdamp paper"
    assert robust["median"] <= 1.05 * paper["median"]
    assert robust["p95"] <= 1.05 * paper["p95"]
    assert robust["max"] <= paper["max"]
    assert robust["nan_samples"] == 0 <= paper["nan_samples"]


def test_robust_damping_stays_physical_while_held_or_reversing(exp):
    r = exp["sim"]
    slow = (np.abs(r.true_velocity[:, 0]) < 0.2) & (r.t > 2.0)
    assert slow.sum() > 1000  # the hand does reverse and pause
    d = exp["runs"][0].damping[slow]
    ref_max = r.damping_ref[:, 0].max()
    assert np.isfinite(d).all()
    assert d.min() > -1.0 and d.max() < 2.0 * ref_max


def test_baselines_fit_the_same_polynomial():
    t = np.arange(5000) / 1000.0
    vel = 1.5 * np.sin(2 * np.pi * 0.7 * t) + 0.1
    tau = 2.0 * vel + 0.3 * vel**3
    d_sw, w_sw = sliding_window_ls(vel, tau, 100)
    np.testing.assert_allclose(w_sw[-1], [2.0, 0.3], rtol=1e-6)
    np.testing.assert_allclose(d_sw[-1], 2.0 + 0.9 * vel[-1] ** 2, rtol=1e-6)
    d_ef, w_ef = ef_rls(vel, tau, lam=0.99)
    np.testing.assert_allclose(w_ef[-1], [2.0, 0.3], rtol=1e-4)
    # with lambda = 1 exponential forgetting RLS is the RLS of the estimator's paper variant
    p = EstimatorParams(variant="paper", lambda_min=1.0, delta=0.0)
    ours = DampingEstimator(p).run(vel, tau)
    _, w1 = ef_rls(vel, tau, params=p, lam=1.0)
    np.testing.assert_allclose(w1, ours.weights, rtol=1e-9)


def test_friction_table_analogue_recovers_table_one_order_of_magnitude():
    fr = friction_tables(seed=0, seconds=10.0)
    fit = fr["fit"]
    for name, value in PAPER["table1"].items():
        assert 0.5 * value < getattr(fit, name) < 2.0 * value, name
    assert set(fit.nrmse_by_force) == {0.0, 55.0, 135.0, 230.0}


def test_bench_paper_command_writes_table_and_figures(tmp_path, capsys):
    argv = ["bench", "paper", "--duration", "5", "--out", str(tmp_path)]
    # (no accuracy tables: the command prints render(results) whole, and the accuracy tables'
    # rendering is checked on the committed JSON by tests/test_readme_figures.py)
    assert main([*argv, "--accuracy-duration", "0"]) == 0
    out = capsys.readouterr().out
    assert "vdamp robust" in out and "Table II analogue" in out
    # what it printed is the rendering of its results.json (the README's block is rendered so)
    results = json.loads((tmp_path / "results.json").read_text())
    assert paper.render(results) + "\n" == out
    names = {p.name for p in tmp_path.iterdir()}
    for fig in (
        "fig5_torque_velocity.png",
        "fig7_constant_torque.png",
        "fig8_constant_damping.png",
        "fig10_timevariant_damping.png",
        "fig3_friction_model.png",
    ):
        assert fig in names
        assert (tmp_path / fig).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "results.json" in names and "table.txt" in names
