"""Friction damper and controller law: eq. 23, gamma (eq. 26), eq. 25 inverting eq. 23, eq. 27,
and the Stribeck / pre-sliding additions against their analytic solutions."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.friction import (
    C_A,
    C_P,
    MU_A,
    MU_P,
    desired_force,
    eq23_torque,
    gamma,
    presliding_step,
    stribeck_ratio,
)

SPEED = st.floats(1e-6, 50.0, allow_nan=False)
VELOCITY = SPEED.flatmap(lambda v: st.sampled_from([v, -v]))
FORCE = st.floats(0.0, 250.0, allow_nan=False)


def test_table_one():
    assert (C_P, C_A, MU_P, MU_A) == (0.0969, 0.003253, 0.4218, 0.01416)


def test_eq23_by_hand():
    # 2 rad/s at 100 N: (0.0969 + 0.3253) * 2 + (0.4218 + 1.416)
    expected = math.fsum([0.0969 * 2, 0.3253 * 2, 0.4218, 1.416])
    assert math.isclose(eq23_torque(2.0, 100.0), expected, rel_tol=1e-14)
    assert eq23_torque(0.0, 100.0) == 0.0


@given(VELOCITY, FORCE)
def test_eq23_is_odd(v, f):
    assert eq23_torque(-v, f) == -eq23_torque(v, f)


@given(VELOCITY)
def test_gamma_is_even_and_positive(v):
    g = gamma(v)
    assert g > 0
    assert g == gamma(-v)
    assert g == 1.0 / abs(v)


def test_gamma_is_guarded_at_zero():
    g = gamma(np.array([0.0, -0.0]))
    assert np.all(np.isfinite(g)) and np.all(g > 0)


@settings(max_examples=500)
@given(st.floats(0.0, 100.0), VELOCITY)
def test_eq25_inverts_eq23(d, v):
    """With F_n = F_nd of eq. 25, eq. 23 gives exactly the viscous torque D_d phidot (eq. 24)."""
    f = desired_force(d, v)
    tau = eq23_torque(v, f)
    scale = (C_P + C_A * abs(f)) * abs(v) + MU_P + MU_A * abs(f)  # size of the terms summed
    assert abs(tau - d * v) <= 1e-14 * scale + 1e-300


@given(st.floats(0.0, 100.0), VELOCITY)
def test_eq25_equals_its_printed_form(d, v):
    g = gamma(v)
    printed = (d - C_P - MU_P * g) / (C_A + MU_A * g)
    assert math.isclose(desired_force(d, v), printed, rel_tol=1e-9, abs_tol=1e-9)


@given(st.floats(0.0, 100.0), VELOCITY)
def test_eq27_is_where_the_force_is_nonnegative(d, v):
    f = desired_force(d, v)
    lhs, rhs = (d - C_P) / MU_P, gamma(v)
    if not math.isclose(lhs, rhs, rel_tol=1e-9):
        assert (f >= 0) == (lhs >= rhs)


def test_eq25_limits():
    # at rest: -mu_p / mu_a (Coulomb friction alone exceeds any viscous torque); fast: (D - C_p)/C_a
    assert desired_force(3.0, 0.0) == -MU_P / MU_A
    assert math.isclose(desired_force(3.0, 1e12), (3.0 - C_P) / C_A, rel_tol=1e-9)
    # eq. 27's minimum velocity mu_p / (D - C_p) gives exactly zero force
    assert abs(desired_force(3.0, MU_P / (3.0 - C_P))) < 1e-12


def test_stribeck_ratio():
    v = np.array([0.0, 0.05, -0.05, 1.0])
    r = stribeck_ratio(v, stiction=1.0, v_stribeck=0.05)
    np.testing.assert_allclose(r, [2.0, 1 + math.exp(-1), 1 + math.exp(-1), 1 + math.exp(-400)])
    np.testing.assert_array_equal(stribeck_ratio(v, 0.0, 0.05), 1.0)


def _rk4(v, z0, t, delta, tau_r, s, vs, steps=20000):
    r = float(stribeck_ratio(v, s, vs))

    def f(z):
        return v / delta - (abs(v) / (delta * r) + 1.0 / tau_r) * z

    h, z = t / steps, z0
    for _ in range(steps):
        k1 = f(z)
        k2 = f(z + h / 2 * k1)
        k3 = f(z + h / 2 * k2)
        k4 = f(z + h * k3)
        z += h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return z


def test_presliding_step_is_the_exact_solution():
    for v, z0 in [(0.01, -1.5), (-0.003, 0.7), (0.0, 1.2), (0.2, 0.0)]:
        a, b = presliding_step(
            v, 1e-3, presliding=5e-5, relax_time=2.0, stiction=1.0, v_stribeck=0.05
        )
        z_ref = _rk4(v, z0, 1e-3, 5e-5, 2.0, 1.0, 0.05)
        assert math.isclose(a * z0 + b, z_ref, rel_tol=1e-9, abs_tol=1e-12)


def test_presliding_sliding_and_stuck_limits():
    delta, tau_r, s, vs = 5e-5, 2.0, 1.0, 0.05
    v = np.array([1.0, -0.5, 0.02])
    a, b = presliding_step(v, 1.0, delta, tau_r, s, vs)  # a long step reaches steady state
    r = stribeck_ratio(v, s, vs)
    z_ss = np.sign(v) * r / (1 + delta * r / (np.abs(v) * tau_r))
    np.testing.assert_allclose(a * 0.3 + b, z_ss, rtol=1e-12)
    # held still: the stuck friction relaxes with tau_r, from whatever it was
    a0, b0 = presliding_step(0.0, 1e-3, delta, tau_r, s, vs)
    assert b0 == 0.0 and math.isclose(a0, math.exp(-1e-3 / tau_r), rel_tol=1e-15)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-5.0, 5.0), min_size=1, max_size=300), st.floats(-2.0, 2.0))
def test_presliding_state_is_bounded_by_static_friction(vs_, z0):
    """|z| <= 1 + s: the friction torque never exceeds static friction (once within it)."""
    v = np.array(vs_)
    a, b = presliding_step(v, 1e-3, 5e-5, 2.0, 1.0, 0.05)
    z = z0
    for ai, bi in zip(a, b, strict=True):
        z_new = ai * z + bi
        assert abs(z_new) <= max(abs(z), 2.0) + 1e-12
        z = z_new
