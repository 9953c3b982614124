"""The hand: sine/chirp formulas, manual strokes, holds, smooth live changes, Excitation validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim import Excitation, Rig, RigParams, SimResult, simulate

DT = 1e-3


def _smooth(r: SimResult, a_max: float, j_max: float) -> None:
    """Position, velocity and acceleration continuous: velocity is d phi/dt, |acceleration| below
    ``a_max`` and |jerk| (from finite differences of the velocity) below ``j_max``."""
    p, v = r.true_position, r.true_velocity
    # the trapezoidal rule integrates the velocity into the position to within dt^3 / 12 * jerk
    np.testing.assert_allclose(
        np.diff(p, axis=0), DT * (v[1:] + v[:-1]) / 2, atol=DT**3 / 12 * j_max
    )
    acc = np.diff(v, axis=0) / DT
    assert np.max(np.abs(acc)) < a_max
    assert np.max(np.abs(np.diff(acc, axis=0))) / DT < j_max


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[start, stop)`` of every run of True in ``mask``."""
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def test_sine_is_the_formula():
    exc = Excitation(kind="sine", amplitude=0.7, frequency=0.4, offset=0.1)
    r = simulate(5.0, joints=2, excitation=exc)
    w = 2 * math.pi * 0.4
    t = np.broadcast_to(r.t[:, None], (5000, 2))
    np.testing.assert_allclose(r.true_position, 0.1 + 0.7 * np.sin(w * t), atol=1e-12)
    np.testing.assert_allclose(r.true_velocity, 0.7 * w * np.cos(w * t), atol=1e-12)


def test_chirp_sweeps_smoothly_between_f_min_and_f_max():
    exc = Excitation(kind="chirp", amplitude=0.3, f_min=0.2, f_max=1.5, sweep=4.0)
    r = simulate(8.0, excitation=exc)
    w = 2 * math.pi * 1.5
    _smooth(r, a_max=0.3 * w**2 * 1.2, j_max=0.3 * w**3 * 1.5)
    # theta' = 2 pi f(t) with f(t) = f_min + (f_max - f_min)(1 - cos(pi t / S)) / 2
    phi, v = r.true_position[:, 0] / 0.3, r.true_velocity[:, 0] / 0.3
    f = np.hypot(v / (2 * math.pi), 0.0) / np.maximum(np.sqrt(np.clip(1 - phi**2, 0, 1)), 1e-300)
    f_exact = 0.2 + 1.3 * (1 - np.cos(math.pi * r.t / 4.0)) / 2
    good = np.abs(phi) < 0.9
    np.testing.assert_allclose(f[good], f_exact[good], rtol=1e-6)


# derandomized: how often a random hand reverses is itself random (a stroke crosses to the other
# side with probability 0.85), so the examples are fixed rather than drawn afresh in every run
@settings(max_examples=10, deadline=None, derandomize=True)
@given(st.integers(0, 2**31), st.floats(0.3, 1.0), st.floats(1.0, 3.0))
def test_manual_motion_is_smooth_bounded_and_reverses(seed, amplitude, v_max):
    exc = Excitation(amplitude=amplitude, v_max=v_max, pause_probability=0.2)
    r = simulate(30.0, joints=2, seed=seed, excitation=exc)
    # min-jerk strokes: |jerk| <= 60 d / T^3 and |acc| <= 5.78 d / T^2, with the stroke time
    # T >= max(1 / (2 f_max), 1.875 d / v_max), hence |jerk| <= 32 v_max (2 f_max)^2
    f_max = exc.f_max
    _smooth(r, a_max=3.1 * v_max * 2 * f_max, j_max=1.01 * 32 * v_max * (2 * f_max) ** 2)
    assert np.all(np.abs(r.true_position) <= 1.5 * amplitude + 1e-12)
    assert np.max(np.abs(r.true_velocity)) <= v_max * (1 + 1e-9)
    # the longest stroke: half a period at f_min, or longer where v_max caps a stroke of up to
    # 3 amplitudes (1.875 d / T <= v_max); then a pause of at most 0.5 s
    longest = max(0.5 / exc.f_min, 1.875 * 3 * amplitude / v_max) + 0.5
    strokes = int(30.0 // longest)
    for j in range(2):
        v = r.true_velocity[:, j]
        moving = v[v != 0]
        reversals = np.count_nonzero(np.diff(np.sign(moving)) != 0)
        assert reversals >= strokes // 2  # most strokes cross to the other side (0.85)


def test_manual_pauses_are_exactly_still():
    r = simulate(40.0, seed=2, excitation=Excitation(pause_probability=1.0))
    long_runs = [(a, b) for a, b in _runs(r.true_velocity[:, 0] == 0.0) if b - a > 50]
    assert len(long_runs) >= 5
    for a, b in long_runs:
        assert 90 <= b - a <= 510  # pauses of 0.1-0.5 s
        assert np.ptp(r.true_position[a:b, 0]) == 0.0
    r = simulate(20.0, seed=2, excitation=Excitation(pause_probability=0.0))
    still = r.true_velocity[:, 0] == 0.0
    assert np.count_nonzero(still[1:] & still[:-1]) == 0  # only momentary stops at reversals


def test_holds_are_exactly_still_for_their_duration():
    exc = Excitation(hold_duration=1.5, hold_every=4.0, blend=0.4)
    params = RigParams(torque_noise=0.0)
    r = simulate(16.5, joints=2, seed=9, excitation=exc, params=params)
    for j in range(2):
        v = r.true_velocity[:, j]
        for i in range(1, 5):  # every period of 4 s ends with a 1.5 s hold
            a, b = round((4.0 * i - 1.5) * 1000), round(4.0 * i * 1000)
            assert np.all(v[a:b] == 0.0)
            assert np.ptp(r.true_position[a:b, j]) == 0.0
            assert np.ptp(r.position[a:b, j]) == 0.0
            assert np.any(v[a - 300 : a - 1] != 0.0)  # it was moving before
            assert np.any(v[b + 1 : b + 300] != 0.0)  # and moves again after
            vm = np.abs(r.velocity[a + 300 : b, j])
            assert np.all(vm < 1e-6)  # the differentiator decays to tiny
            assert np.all(np.isfinite(r.torque[a:b, j]))
            # stuck plates: the held friction torque relaxes and never exceeds static friction
            tau = np.abs(r.true_torque[a:b, j])
            assert np.all(np.diff(tau) <= 1e-15)
            f_c = params.mu_p + params.mu_a * r.normal_force[a:b, j]
            assert np.all(tau <= (1 + params.stiction) * f_c + 1e-12)


def test_hold_kind_stops_within_the_blend_and_stays():
    rig = Rig(seed=4, excitation=Excitation(kind="sine", amplitude=0.5, frequency=0.7))
    rig.run(1234)
    rig.set_excitation({"kind": "hold", "blend": 0.3})
    r = rig.run(2000)
    assert np.any(r.true_velocity[:300, 0] != 0.0)
    assert np.all(r.true_velocity[300:, 0] == 0.0)
    assert np.ptp(r.true_position[300:, 0]) == 0.0


def test_live_changes_never_jump():
    rig = Rig(joints=2, seed=1, excitation=Excitation(kind="sine", amplitude=0.5, frequency=0.7))
    parts = [rig.run(1111)]
    for exc in (
        Excitation(kind="chirp", amplitude=0.4),
        Excitation(kind="manual"),
        Excitation(kind="hold"),
        Excitation(kind="sine", amplitude=0.9, frequency=0.3, offset=0.4),
        Excitation(kind="manual", hold_duration=1.0, hold_every=2.5),
    ):
        rig.set_excitation(exc)
        parts.append(rig.run(1777))
    # two changes at the same sample: the second one wins, still smooth
    rig.set_excitation(Excitation(kind="chirp"))
    rig.set_excitation(Excitation(kind="sine", amplitude=0.2, frequency=1.0))
    parts.append(rig.run(1500))
    r = SimResult(
        t=np.concatenate([p.t for p in parts]),
        seq=np.concatenate([p.seq for p in parts]),
        params=rig.params,
        rate=rig.rate,
        **{
            n: np.concatenate([getattr(p, n) for p in parts])
            for n in ("position", "velocity", "torque", "normal_force", "damping_ref")
            + ("true_position", "true_velocity", "true_torque", "true_damping", "saturated")
        },
    )
    _smooth(r, a_max=50.0, j_max=2000.0)
    assert rig.excitation == Excitation(kind="sine", amplitude=0.2, frequency=1.0)
    # the last sine, once blended in, is the phase-matched formula around offset 0
    tail = r.true_position[-500:, 0]
    assert np.max(np.abs(tail)) <= 0.2 + 1e-12


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        (dict(kind="walk"), "kind"),
        (dict(amplitude=-0.1), "amplitude"),
        (dict(frequency=0.0), "frequency"),
        (dict(f_min=0.0), "f_min"),
        (dict(f_min=2.0, f_max=1.0), "f_max"),
        (dict(sweep=-1.0), "sweep"),
        (dict(v_max=0.0), "v_max"),
        (dict(pause_probability=1.5), "pause_probability"),
        (dict(offset=float("nan")), "offset"),
        (dict(blend=0.0), "blend"),
        (dict(hold_duration=-1.0), "hold_duration"),
        (dict(hold_duration=2.0, hold_every=2.5), "hold_every"),
        (dict(amplitude="big"), "amplitude"),
        (dict(amplitude=True), "amplitude"),
        (dict(amplitude=1e308), "amplitude"),
        (dict(offset=-1e308), "offset"),
        (dict(frequency=21.0), "frequency"),
        (dict(f_max=100.0), "f_max"),
        (dict(v_max=1e3), "v_max"),
    ],
)
def test_excitation_validation_names_the_field(changes, field):
    with pytest.raises(ValueError, match=f"^{field}"):
        Excitation(**changes)


def test_excitation_dict_round_trip():
    e = Excitation(kind="chirp", amplitude=0.4, f_min=0.1, hold_duration=1.0, hold_every=5.0)
    assert Excitation.from_dict(e.to_dict()) == e
    assert Excitation.from_dict({"kind": "sine"}) == Excitation(kind="sine")
    with pytest.raises(ValueError, match="^speed"):
        Excitation.from_dict({"speed": 2.0})
    with pytest.raises(ValueError, match="^excitation"):
        Excitation.from_dict([1, 2])  # type: ignore[arg-type]


def test_manual_joints_evaluated_together_are_each_joints_strokes():
    """Manual.evaluate works on all joints at once; every (sample, joint) must still be the
    minimum-jerk formula of that joint's own stroke, found by searching that joint alone."""
    from sim.excitation import Manual, smoothstep

    rngs = [np.random.default_rng(s) for s in (1, 2, 3, 4, 5)]
    traj = Manual(Excitation(pause_probability=0.3), 0.0, np.zeros(5), rngs)
    for t in (np.arange(0, 2000) / 1000.0, np.arange(2000, 2003) / 1000.0, np.array([7.5])):
        phi, vel = traj.evaluate(t)
        assert phi.shape == vel.shape == (t.shape[0], 5)
        for j in range(5):
            t0s, dur, p0, p1 = (np.array(a[j]) for a in (traj.t0s, traj.dur, traj.p0, traj.p1))
            i = np.maximum(np.searchsorted(t0s, t, side="right") - 1, 0)
            s, ds = smoothstep((t - t0s[i]) / dur[i])
            d = p1[i] - p0[i]
            np.testing.assert_array_equal(phi[:, j], p0[i] + d * s)
            np.testing.assert_array_equal(vel[:, j], d * ds / dur[i])
    # the joints move differently (the columns are not one joint's copied)
    phi = traj.evaluate(np.arange(0, 2000) / 1000.0)[0]
    assert all(not np.array_equal(phi[:, 0], phi[:, j]) for j in range(1, 5))
