"""``vdamp bench control``'s parts on a small set: the scores, the targets and the figure."""

from __future__ import annotations

import json
import math

import numpy as np

from tests.conftest import assert_png
from vdamp_dash.bench import control as bench
from vdamp_dash.bench.accuracy import HELDOUT_MISMATCH


def test_a_small_set_scores_both_loops_and_names_every_target(tmp_path):
    rep = bench.evaluate({"default": {}}, HELDOUT_MISMATCH[:1], 11, 14.0, "test")
    names = [r["scenario"] for r in rep["rows"]]
    assert len(names) == 6 and sum("m1" in n for n in names) == 2
    for r in rep["rows"]:
        for loop in ("open", "closed"):
            assert r[loop]["scored"] > 1000 and r[loop]["nonfinite"] == 0
            assert math.isfinite(r[loop]["median_pct"])
    c = rep["classes"]
    # the model error shows open loop and is corrected closed loop; exact stays exact
    assert c["mismatch"]["open"]["median_pct"] > 2.0  # (3.8 % with this model error)
    assert c["mismatch"]["closed"]["median_pct"] < c["mismatch"]["open"]["median_pct"] / 5
    assert c["exact"]["open"]["median_pct"] < 1e-3
    steps = [r for r in rep["rows"] if "steps" in r["scenario"]]
    assert all(r["closed"]["step_max_s"] is not None for r in steps)
    targets = bench.targets(rep)
    assert len(targets) == 9 and all(isinstance(ok, bool) for _, _, ok in targets)
    results = {"duration": 14.0, "joints": bench.JOINTS, "sets": {"held-out": {**rep, "seed": 11}},
               "targets": targets}  # fmt: skip
    # what it prints, from what its results.json holds (the block of docs/control.md is so)
    text = bench.render(
        json.loads(
            json.dumps(
                {
                    **results,
                    "sets": {
                        "held-out": {
                            k: v for k, v in results["sets"]["held-out"].items() if k != "series"
                        }
                    },
                },
                default=float,
            )
        )
    )
    assert text.startswith("held-out rigs (seed 11, 3 joints, 14 s each)\nclass ")
    assert text.count("\n  met    ") + text.count("\n  NOT MET") == 9
    from vdamp_dash.figures import save_png

    assert_png(save_png(bench.figure(results), str(tmp_path / "control.png")))


def test_step_times_count_motion_until_the_error_stays_within_tolerance():
    class R:
        rate = 10.0

    r = R()
    r.damping_ref = np.array([[1.0]] * 5 + [[2.0]] * 10)
    rel = np.zeros((15, 1))
    rel[5:9, 0] = 0.5  # four samples off after the step, then within 10 %
    mask = np.ones((15, 1), bool)
    mask[6, 0] = False  # one not in motion: not counted
    assert bench.step_times(r, rel, mask) == [0.3]  # (the first segment is no step)
    rel[14, 0] = 0.5  # off at the very end: never settles
    assert bench.step_times(r, rel, mask) == [float("inf")]
