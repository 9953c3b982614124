"""The damping band (damping_std) holds the rendered damping on the project's scenarios.

Target of issue 21: the +-2 sigma band holds the damping the rig renders on >= 80 % of the
scored samples (|v| > 0.3 rad/s, force not clamped, after 2 s) in every scenario, with an exact
controller and with one whose friction model is wrong. Seeds and rig variants here are not the
ones the defaults were tuned on.
"""

from __future__ import annotations

import numpy as np
import pytest

from estimator import DampingEstimator, EstimatorParams
from sim.control import rendered_damping_of
from vdamp_dash.bench import accuracy

SCENARIOS = {sc.name: sc for sc in accuracy.scenarios(accuracy.HELDOUT_MISMATCH[:1])}


def _coverage(sc, rig, seed, params):
    r = accuracy.simulate_scenario(sc, rig, seed, 40.0)
    vel, tau = r.velocity[:, 0], r.torque[:, 0]
    out = DampingEstimator(params).run(vel, tau)
    truth = rendered_damping_of(r)[:, 0]
    mask = (~r.saturated[:, 0]) & (np.abs(vel) > accuracy.V_SCORE) & (r.t >= accuracy.STARTUP_S)
    inside = np.abs(out.damping - truth) <= 2 * out.damping_std
    return float(inside[mask].mean()), mask.sum()


@pytest.mark.parametrize("name", ["eq31", "steps", "holds", "mismatch 1 steps"])
def test_two_sigma_band_holds_the_rendered_damping(name):
    cover, n = _coverage(SCENARIOS[name], accuracy.HELDOUT_RIGS["default"], 21, EstimatorParams())
    assert n > 5000
    assert cover >= 0.80, f"{name}: {100 * cover:.1f} % inside +-2 sigma"


def test_the_paper_band_alone_is_overconfident():
    """Without the band terms (the band before issue 21) the same band holds far fewer."""
    sc = SCENARIOS["mismatch 1 steps"]
    rig = accuracy.HELDOUT_RIGS["default"]
    bare = EstimatorParams(band_offset=0.0, band_floor=0.0)
    cover_bare, _ = _coverage(sc, rig, 21, bare)
    cover, _ = _coverage(sc, rig, 21, EstimatorParams())
    assert cover_bare < 0.5 < 0.8 <= cover
