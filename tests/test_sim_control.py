"""The damping controller (eq. 25), the rig's model-error option and the rendered damping."""

from __future__ import annotations

import numpy as np
import pytest

import sim
from sim.control import (
    ControllerParams,
    DampingController,
    parse_model_error,
    rendered_damping,
    rendered_damping_of,
    static_torque,
)
from sim.friction import eq23_torque


def test_open_loop_law_is_eq25_clamped():
    c = DampingController(ControllerParams())
    v = np.array([-2.0, -0.5, 0.05, 0.3, 1.0, 3.0])
    d = 3.0
    f = c.law(d, v)
    raw = (d * np.abs(v) - 0.0969 * np.abs(v) - 0.4218) / (0.003253 * np.abs(v) + 0.01416)
    np.testing.assert_allclose(f, np.clip(raw, 0.0, 250.0), rtol=1e-12)
    ok = (raw > 0) & (raw < 250)
    # inside the range, eq. 23 with the same parameters is the viscous damper D v (eq. 24)
    np.testing.assert_allclose(eq23_torque(v[ok], f[ok]), d * v[ok], rtol=1e-12)


def test_rendered_damping_is_the_reference_with_an_exact_controller():
    p = sim.RigParams()
    v = np.linspace(0.4, 1.2, 9)
    np.testing.assert_allclose(rendered_damping(p, 3.0, v), 3.0, rtol=1e-4)
    np.testing.assert_allclose(rendered_damping(p, 3.0, -v), 3.0, rtol=1e-4)


def test_rendered_damping_is_the_slope_of_the_characteristic_under_model_error():
    """Against the analytic derivative of eq. 23 at eq. 25's force with other parameters
    (ideal plant: no Stribeck, no relaxation)."""
    err = {"C_p": 0.2, "C_a": -0.15, "mu_p": -0.25, "mu_a": 0.3}
    p = sim.RigParams.ideal(**{f"model_error_{k}": e for k, e in err.items()})
    hat = {k: getattr(p, k) * (1 + e) for k, e in err.items()}
    d, a = 2.0, np.linspace(0.4, 1.0, 7)
    num = (d - hat["C_p"]) * a - hat["mu_p"]
    den = hat["C_a"] * a + hat["mu_a"]
    force = num / den
    dforce = ((d - hat["C_p"]) * den - num * hat["C_a"]) / den**2
    slope = p.C_p + p.C_a * force + (p.C_a * a + p.mu_a) * dforce
    np.testing.assert_allclose(rendered_damping(p, d, a), slope, rtol=1e-6)
    assert np.abs(slope / d - 1).min() > 0.05  # the mismatch matters
    np.testing.assert_allclose(static_torque(p, d, -a), -static_torque(p, d, a))


def test_rig_controller_uses_the_wrong_model_and_saturation_follows_it():
    base = dict(duration=5.0, seed=3, reference={"profile": "constant", "value": 2.0})
    exact = sim.simulate(**base)
    # a wrong mu_p alone shifts the characteristic by a Coulomb offset (same slope); a wrong mu_a
    # scales the force, so the slope changes
    offset = sim.simulate(**base, params=sim.RigParams(model_error_mu_p=0.3))
    wrong = sim.simulate(**base, params=sim.RigParams(model_error_mu_a=0.3))
    assert not np.array_equal(exact.normal_force, wrong.normal_force)
    moving = (np.abs(exact.velocity[:, 0]) > 0.4) & ~exact.saturated[:, 0] & (exact.t > 1)
    np.testing.assert_allclose(rendered_damping_of(exact)[moving, 0], 2.0, rtol=1e-3)
    assert not np.array_equal(exact.torque, offset.torque)
    np.testing.assert_allclose(rendered_damping_of(offset)[moving, 0], 2.0, rtol=1e-3)
    rd = rendered_damping_of(wrong)[moving, 0]
    assert np.all(np.isfinite(rd)) and np.median(np.abs(rd / 2.0 - 1)) > 0.05


def test_model_error_is_validated_by_name():
    with pytest.raises(ValueError, match="model_error_mu_a"):
        sim.RigParams(model_error_mu_a=-1.0)
    assert parse_model_error("0.2") == {
        "model_error_C_p": 0.2, "model_error_C_a": 0.2,
        "model_error_mu_p": 0.2, "model_error_mu_a": 0.2,
    }  # fmt: skip
    assert parse_model_error("C_p=0.2, mu_a=-0.15") == {
        "model_error_C_p": 0.2,
        "model_error_mu_a": -0.15,
    }
    for bad, what in (
        ("mu=0.1", "NAME=E"),
        ("C_p=x", "not a number"),
        ("-1", "> -1"),
        ("", "empty"),
    ):
        with pytest.raises(ValueError, match=what):
            parse_model_error(bad)
    with pytest.raises(ValueError, match="mu_a"):
        ControllerParams(mu_a=0.0)
