"""vdamp_dash.bench.accuracy: the scoring against the rendered damping, and the report's parts."""

from __future__ import annotations

import json

import numpy as np

from sim.control import rendered_damping_of
from tests.conftest import assert_png
from vdamp_dash.bench import accuracy


def _run(name="eq31", seconds=6.0, seed=5):
    sc = {s.name: s for s in accuracy.scenarios(accuracy.HELDOUT_MISMATCH[:1])}[name]
    return accuracy.simulate_scenario(sc, {}, seed, seconds)


def test_score_of_the_truth_is_zero_error_and_full_coverage():
    r = _run()
    truth = rendered_damping_of(r)[:, 0]
    row = accuracy.score_run(r, truth, np.full_like(truth, 1e-9), r.torque[:, 0])
    assert row["median"] == row["p95"] == row["bias"] == 0.0
    assert row["cover2"] == 100.0 and row["torque_nrmse"] == 0.0 and row["count"] > 500
    biased = accuracy.score_run(r, 1.1 * truth, None, r.torque[:, 0])
    assert abs(biased["median"] - 10.0) < 1e-9 and abs(biased["bias"] - 10.0) < 1e-9
    assert "cover2" not in biased


def test_only_unsaturated_moving_samples_after_startup_are_scored():
    r = _run()
    truth = rendered_damping_of(r)[:, 0]
    wrong = truth.copy()
    skip = r.saturated[:, 0] | (np.abs(r.velocity[:, 0]) <= accuracy.V_SCORE)
    skip |= r.t < accuracy.STARTUP_S
    wrong[skip] = 1e6  # never looked at
    assert accuracy.score_run(r, wrong, None, r.torque[:, 0])["p95"] == 0.0


def test_report_parts_are_json_and_the_figure_a_png(tmp_path, monkeypatch):
    monkeypatch.setattr(accuracy, "HELDOUT_RIGS", {"default": {}})
    monkeypatch.setattr(accuracy, "HELDOUT_MISMATCH", accuracy.HELDOUT_MISMATCH[:1])
    monkeypatch.setattr(accuracy, "TUNE_RIGS", {"default": {}})
    monkeypatch.setattr(accuracy, "REPORT_SEEDS", (11,))
    monkeypatch.setattr(accuracy, "TUNE_SEEDS", (1,))
    res = accuracy.run_accuracy(5.0, str(tmp_path))
    text = json.dumps(res)  # the bench writes it into results.json
    assert "vdamp robust (defaults)" in text
    summary = res["report"]["summary"]
    assert {r["cls"] for r in summary} == {"exact", "mismatch"}
    assert len(summary) == 2 * len(accuracy.estimators())
    curves = res["error_by_speed"]["curves"]
    assert len(curves) == 2 * len(accuracy.estimators())
    assert_png(tmp_path / "accuracy_speed.png")
