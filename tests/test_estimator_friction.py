"""Friction identification (eqs. 10, 23, 28-29) and the NRMSE of eq. 30."""

import numpy as np
import pytest

from estimator import identify_friction, nrmse


def test_nrmse_matches_equation_30():
    y = np.array([0.0, 1.0, 2.0, 4.0])
    yh = np.array([0.0, 1.5, 2.0, 3.0])
    expected = 100.0 / 4.0 * np.sqrt((0.25 + 1.0) / 4.0)
    assert nrmse(y, yh) == pytest.approx(expected)
    with pytest.raises(ValueError, match="constant"):
        nrmse(np.ones(4), np.ones(4))


def test_identify_recovers_table_one_parameters_from_noiseless_model():
    truth = dict(C_p=0.0969, C_a=0.003253, mu_p=0.4218, mu_a=0.01416)
    t = np.arange(0, 8, 1e-3)
    v = 2.0 * np.sin(2 * np.pi * 0.5 * t)
    v[v == 0] = 1e-3
    parts = []
    for level in (0.0, 55.0, 135.0, 230.0):
        f = np.full_like(v, level)
        tau = (truth["C_p"] + truth["C_a"] * f) * v + (truth["mu_p"] + truth["mu_a"] * f) * np.sign(
            v
        )
        parts.append((v, f, tau))
    v, f, tau = (np.concatenate(x) for x in zip(*parts, strict=True))
    fit = identify_friction(v, f, tau)
    for name, value in truth.items():
        assert getattr(fit, name) == pytest.approx(value, rel=1e-9)
    assert set(fit.nrmse_by_force) == {0.0, 55.0, 135.0, 230.0}
    assert max(fit.nrmse_by_force.values()) < 1e-9
    np.testing.assert_allclose(fit.torque(v, f), tau, atol=1e-12)


def test_identify_needs_two_force_levels():
    v = np.sin(np.linspace(0, 20, 1000))
    with pytest.raises(ValueError, match="normal_force"):
        identify_friction(v, np.full_like(v, 55.0), 3 * v)
