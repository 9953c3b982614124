"""Sensors: 12-bit encoder quantisation and the Tustin second-order differentiator."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sim import Excitation, RigParams, simulate
from sim.sensors import Differentiator, encoder_step, lag_coefficient, quantise

DT = 1e-3
TAU = 0.01


def test_encoder_step_is_2pi_over_4096():
    assert encoder_step(12) == 2 * math.pi / 4096


@given(st.floats(-100.0, 100.0))
def test_quantise_rounds_to_the_nearest_count(a):
    q = encoder_step(12)
    y = quantise(a, 12)
    assert abs(y - a) <= q / 2 * (1 + 1e-12)
    assert abs(y / q - round(y / q)) < 1e-9
    assert quantise(a, 0) == a


def test_rig_positions_are_whole_counts():
    r = simulate(3.0, seed=1, excitation=Excitation(kind="sine", amplitude=0.5, frequency=1.0))
    q = 2 * math.pi / 4096
    counts = r.position / q
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)
    steps = np.unique(np.round(np.abs(np.diff(counts[:, 0]))))
    assert steps[0] == 0 and steps[1] == 1  # the smallest change of reading is one count
    assert np.max(np.abs(r.position - r.true_position)) <= q / 2 * (1 + 1e-9)


def _run(u, tau=TAU):
    d = Differentiator(tau, DT)
    y, _ = d.run(np.asarray(u, dtype=float)[:, None], d.rest_state([u[0]]))
    return y[:, 0]


def test_differentiator_dc_gain_is_zero():
    y = _run(np.full(500, 0.7))
    assert np.all(y == 0.0)


def test_differentiator_gives_the_slope_of_a_ramp_after_settling():
    slope = 1.7
    k = np.arange(2000)
    y = _run(0.3 + slope * k * DT)
    np.testing.assert_allclose(y[1000:], slope, rtol=1e-9)


def test_differentiator_velocity_step_follows_the_time_constant():
    """Ramp from rest at t = 0: v_m(t) = 1 - (1 + t/tau) exp(-t/tau) for s/(tau s + 1)^2."""
    k = np.arange(200)
    t = k * DT
    y = _run(np.maximum(t, 0.0))
    exact = 1 - (1 + t / TAU) * np.exp(-t / TAU)
    np.testing.assert_allclose(y, exact, atol=3e-3)
    # at one time constant: 1 - 2/e
    assert y[10] == pytest.approx(1 - 2 / math.e, abs=3e-3)


def test_differentiator_gain_at_the_corner_frequency():
    """|H(j w)| = w / (1 + (w tau)^2): at w = 1/tau the output is half the true velocity."""
    w = 1 / TAU
    t = np.arange(3000) * DT
    y = _run(np.sin(w * t))
    assert np.max(np.abs(y[2000:])) == pytest.approx(0.5 * w, rel=2e-3)


def test_differentiator_matches_its_discrete_frequency_response_in_the_rig():
    """Ideal rig but with the filter on: measured velocity = H(e^{jwT}) applied to the sine."""
    a, f = 0.5, 0.8
    params = RigParams.ideal(velocity_tau=TAU)
    r = simulate(4.0, excitation=Excitation(kind="sine", amplitude=a, frequency=f), params=params)
    d = Differentiator(TAU, DT)
    w = 2 * math.pi * f
    z = np.exp(1j * w * DT)
    h = d.b0 * (1 - z**-2) / (1 + d.a1 / z + d.a2 / z**2)
    t = r.t[2000:]
    expected = np.imag(h * a * np.exp(1j * w * t))  # input a sin(w t) = Im(a e^{jwt})
    np.testing.assert_allclose(r.velocity[2000:, 0], expected, atol=1e-9)


def test_step_equals_run():
    d = Differentiator(TAU, DT)
    u = np.random.default_rng(0).normal(size=(50, 3)).cumsum(axis=0)
    y, end = d.run(u, d.rest_state(u[0]))
    state = d.rest_state(u[0])
    for k in range(50):
        yk, state = d.step(u[k], state)
        np.testing.assert_array_equal(yk, y[k])
    for a, b in zip(state, end, strict=True):
        np.testing.assert_array_equal(a, b)


def test_differentiator_validates():
    with pytest.raises(ValueError, match="^tau"):
        Differentiator(0.0, DT)
    with pytest.raises(ValueError, match="^dt"):
        Differentiator(TAU, float("nan"))
    with pytest.raises(ValueError, match="^floor"):
        Differentiator(TAU, DT, floor=-1.0)


def test_lag_coefficient():
    assert lag_coefficient(0.0, DT) == 1.0
    assert lag_coefficient(0.003, DT) == pytest.approx(1 - math.exp(-1 / 3), rel=1e-15)


def test_differentiator_reaches_exact_zero_after_a_move():
    """After a step the output decays to exactly 0 (below ``floor``), never to subnormals."""
    u = np.concatenate([np.zeros(10), np.full(20_000, 0.3)])
    y = _run(u)
    assert np.all(y[-1000:] == 0.0)
    tiny = np.finfo(np.float64).tiny
    assert not np.any((y != 0) & (np.abs(y) < tiny))
    assert np.all((y == 0) | (np.abs(y) >= Differentiator(TAU, DT).floor))
