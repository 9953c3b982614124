"""Tables I and II on the simulated rig: batch LS of eq. 23 (eqs. 10, 28-30) on constant-force runs.

The ideal rig is eq. 23, so LS recovers Table I exactly; the default rig adds what eq. 23 leaves
out (Stribeck, pre-sliding, lag of the measured velocity, quantisation, noise), so the model error
is no longer negligible, as on the real rig (Table II: 13.66 % to 22.83 %).
"""

from __future__ import annotations

import numpy as np
import pytest

from sim import Excitation, RigParams, simulate
from sim.friction import C_A, C_P, MU_A, MU_P

FORCES = (0.0, 55.0, 135.0, 230.0)
HARMONIC = Excitation(kind="sine", amplitude=0.5, frequency=0.5)


def _identify(params: RigParams, duration: float = 10.0, skip: int = 1000):
    """Batch LS (eq. 10) with w = [C_p, C_a, mu_p, mu_a] and v = [v, F v, sign v, F sign v] (28-29)
    over all force levels together; NRMSE (eq. 30) per level, in percent."""
    rows, ys = [], []
    for f in FORCES:
        r = simulate(duration, seed=1, excitation=HARMONIC, params=params, force=f)
        v, y, fn = r.velocity[skip:, 0], r.torque[skip:, 0], r.normal_force[skip:, 0]
        rows.append(np.stack([v, fn * v, np.sign(v), fn * np.sign(v)], axis=1))
        ys.append(y)
    w = np.linalg.lstsq(np.concatenate(rows), np.concatenate(ys), rcond=None)[0]
    nrmse = [
        100 * np.sqrt(np.mean((y - a @ w) ** 2)) / np.ptp(y) for a, y in zip(rows, ys, strict=True)
    ]
    return w, np.array(nrmse)


def test_ideal_rig_gives_table_one_exactly():
    w, nrmse = _identify(RigParams.ideal(), duration=4.0, skip=0)
    np.testing.assert_allclose(w, [C_P, C_A, MU_P, MU_A], rtol=1e-9)
    assert np.all(nrmse < 1e-9)


def test_default_rig_has_a_model_error_like_table_two():
    w, nrmse = _identify(RigParams())
    assert np.all((nrmse > 3.0) & (nrmse < 30.0)), nrmse
    # the identified parameters stay near Table I (what the controller uses)
    np.testing.assert_allclose(w, [C_P, C_A, MU_P, MU_A], rtol=0.6)


@pytest.mark.parametrize("effect", ["stiction", "presliding", "velocity_tau"])
def test_each_unmodelled_effect_alone_adds_model_error(effect):
    base = RigParams.ideal()
    params = base.replace(**{effect: RigParams().to_dict()[effect]})
    _, nrmse = _identify(params, duration=4.0, skip=1000)
    assert np.all(nrmse > 0.3), nrmse
