"""The rig: controller physics, saturation, sensors as eq. 22 sees them, determinism, tick == batch,
joints, live changes, API validation."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim import Excitation, Rig, RigParams, RigSample, SimResult, simulate
from sim.friction import desired_force, eq23_torque
from sim.rig import SIGNALS, TRUE_DAMPING_V_MIN

IDEAL = RigParams.ideal()


def _scale(r: SimResult) -> np.ndarray:
    """Size of the torque terms summed, for float64 tolerances."""
    p = r.params
    f = r.normal_force
    return (p.C_p + p.C_a * f) * np.abs(r.true_velocity) + p.mu_p + p.mu_a * f


# ---------------------------------------------------------------- physics


@settings(max_examples=8, deadline=None)
@given(
    st.integers(0, 2**31),
    st.sampled_from(
        [
            {"profile": "constant", "value": 3.0},
            {"profile": "eq31"},
            {"profile": "steps", "values": [1.0, 6.0, 2.5], "period": 1.5},
            {"profile": "sine", "mean": 3.0, "amplitude": 1.5, "frequency": 0.3},
        ]
    ),
)
def test_ideal_rig_produces_the_reference_damping_where_not_saturated(seed, ref):
    r = simulate(6.0, joints=2, seed=seed, reference=ref, params=IDEAL)
    ok = ~r.saturated
    assert ok.mean() > 0.3
    err = np.abs(r.true_torque - r.damping_ref * r.true_velocity)
    assert np.all(err[ok] <= 1e-13 * _scale(r)[ok])
    # and the rig's eq. 22 then reports exactly the damper's torque
    np.testing.assert_allclose(r.torque, r.true_torque, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.true_damping[ok], r.damping_ref[ok], rtol=1e-12)


def test_ideal_rig_force_is_the_clamped_eq25():
    r = simulate(6.0, seed=2, reference={"profile": "eq31"}, params=IDEAL)
    fd = desired_force(r.damping_ref, r.velocity)
    np.testing.assert_array_equal(r.normal_force, np.clip(fd, 0.0, IDEAL.F_max))
    np.testing.assert_array_equal(r.saturated, (fd < 0) | (fd > IDEAL.F_max))
    # both sides of the clamp occur with the default hand
    assert np.any(fd < 0) and np.any(fd > IDEAL.F_max)
    # eq. 27: below the minimum velocity mu_p / (D - C_p) the force is clamped at 0
    slow = np.abs(r.velocity) < IDEAL.mu_p / (r.damping_ref - IDEAL.C_p)
    assert np.all(r.normal_force[slow] == 0.0) and np.all(r.saturated[slow])


def test_saturated_rig_produces_less_than_asked_at_high_speed():
    r = simulate(6.0, seed=2, reference={"profile": "constant", "value": 8.0}, params=IDEAL)
    top = r.normal_force == IDEAL.F_max
    assert top.any()
    assert np.all(np.abs(r.true_torque[top]) < 8.0 * np.abs(r.true_velocity[top]))
    assert np.all(r.saturated[top])


def test_ideal_rig_in_force_mode_is_eq23():
    r = simulate(4.0, seed=5, params=IDEAL, force=135.0)
    assert np.all(r.normal_force == 135.0) and not r.saturated.any()
    np.testing.assert_allclose(r.true_torque, eq23_torque(r.true_velocity, 135.0), atol=1e-13)


def test_force_mode_clamps_and_flags():
    r = simulate(0.5, joints=3, params=IDEAL, force=[-5.0, 100.0, 400.0])
    np.testing.assert_array_equal(r.normal_force[0], [0.0, 100.0, IDEAL.F_max])
    np.testing.assert_array_equal(r.saturated[0], [True, False, True])


def test_piezo_lag_is_first_order():
    tau = 0.003
    params = IDEAL.replace(force_lag=tau)
    r = simulate(0.05, params=params, force=200.0)
    k = np.arange(1, 51)
    np.testing.assert_allclose(
        r.normal_force[:, 0], 200.0 * (1 - np.exp(-k * 1e-3 / tau)), rtol=1e-12
    )


def test_reported_torque_is_eq22_with_the_encoder_angle():
    """tau_d = tau_t - K phi_enc: the error is K times the quantisation error (plus noise)."""
    p = RigParams(torque_noise=0.0)
    r = simulate(3.0, seed=4, params=p)
    np.testing.assert_allclose(
        r.torque - r.true_torque, p.K * (r.true_position - r.position), rtol=0, atol=1e-12
    )
    # with noise: the residual has the sensor's standard deviation
    r = simulate(10.0, seed=4, params=RigParams(torque_noise=0.02, encoder_bits=0))
    assert np.std(r.torque - r.true_torque) == pytest.approx(0.02, rel=0.05)


def test_spring_error_leaves_a_position_proportional_torque():
    p = RigParams.ideal(spring_error=0.02)
    r = simulate(3.0, seed=4, params=p)
    np.testing.assert_allclose(r.torque - r.true_torque, 0.02 * p.K * r.true_position, atol=1e-12)


def test_torque_spikes_when_switched_on():
    r = simulate(10.0, seed=0, params=RigParams.ideal(spike_rate=2.0, spike_amplitude=3.0))
    jumps = np.abs(r.torque - r.true_torque)
    hits = np.flatnonzero(jumps > 1.0)
    assert 5 <= hits.size <= 40  # about 20 expected
    np.testing.assert_allclose(jumps[hits], 3.0, atol=1e-12)
    assert np.all(jumps[jumps <= 1.0] < 1e-12)


def test_true_damping_definition_and_never_nan():
    r = simulate(8.0, seed=3, excitation=Excitation(hold_duration=1.0, hold_every=3.0))
    assert np.all(np.isfinite(r.true_damping))
    moving = np.abs(r.true_velocity) >= TRUE_DAMPING_V_MIN
    assert (~moving).any() and moving.any()
    np.testing.assert_allclose(
        r.true_damping[moving], r.true_torque[moving] / r.true_velocity[moving], rtol=1e-15
    )
    np.testing.assert_array_equal(r.true_damping[~moving], r.damping_ref[~moving])
    for name in SIGNALS:
        assert np.all(np.isfinite(getattr(r, name)))


def test_default_rig_tracks_a_constant_damping_like_the_paper():
    """Sec. III-C-1: D_d = 3 gives a torque-velocity trend slope of 3.02 (NRMSE 2.74 %)."""
    r = simulate(30.0, seed=0)
    v, tau = r.velocity[1000:, 0], r.torque[1000:, 0]
    slope = (v @ tau) / (v @ v)
    nrmse = 100 * np.sqrt(np.mean((tau - slope * v) ** 2)) / np.ptp(tau)
    assert 2.7 < slope < 3.3
    assert 0.5 < nrmse < 6.0


def _subnormals(r: SimResult) -> dict[str, int]:
    """Per float signal of ``r``, how many of its values are subnormal (0 < |x| < 2.2e-308)."""
    out = {}
    for f in dataclasses.fields(r):
        a = getattr(r, f.name)
        if isinstance(a, np.ndarray) and a.dtype.kind == "f":
            out[f.name] = int(((a != 0) & (np.abs(a) < np.finfo(np.float64).tiny)).sum())
    return out


@pytest.mark.parametrize(
    "params",
    [RigParams(), RigParams().replace(relax_time=0.01), IDEAL.replace(velocity_tau=0.01)],
    ids=["default", "fast-relaxing bristles", "ideal with filter"],
)
def test_holding_still_settles_to_exact_zeros_not_subnormals(params):
    """Held still after moving, the filtered velocity, the released piezo force and the bristle
    state decay to 0; they reach exactly 0 (below the floors) instead of sinking through the
    subnormal floats (5e-324), which blanked the dashboard's charts."""
    rig = Rig(params, 2, 0, 1000.0, Excitation(kind="sine", amplitude=0.5, frequency=1.0))
    rig.run(2000)
    rig.set_excitation(Excitation(kind="hold"))
    r = rig.run(30_000)
    assert _subnormals(r) == dict.fromkeys(_subnormals(r), 0)
    assert np.all(r.velocity[-1000:] == 0.0) and np.all(r.normal_force[-1000:] == 0.0)
    if params.presliding > 0 and params.relax_time < 1.0:  # the bristles relaxed too
        assert np.all(r.true_torque[-1000:] == 0.0)


# ---------------------------------------------------------------- determinism, tick == batch


def _equal(a: SimResult, b: SimResult) -> None:
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.seq, b.seq)
    for name in SIGNALS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def _stack(samples: list[RigSample], params: RigParams, rate: float) -> SimResult:
    seq = np.array([s.seq for s in samples], dtype=np.int64)
    cols = {name: np.stack([getattr(s, name) for s in samples]) for name in SIGNALS}
    return SimResult(t=np.array([s.t for s in samples]), seq=seq, params=params, rate=rate, **cols)


def test_same_seed_same_arrays_other_seed_other_arrays():
    kw = dict(joints=2, reference={"profile": "eq31"}, params=RigParams(spike_rate=1.0))
    a, b, c = simulate(3.0, seed=7, **kw), simulate(3.0, seed=7, **kw), simulate(3.0, seed=8, **kw)
    _equal(a, b)
    assert not np.array_equal(a.true_position, c.true_position)
    assert not np.array_equal(a.torque - a.true_torque, c.torque - c.true_torque)


def test_tick_api_equals_batch_api():
    kw = dict(joints=2, seed=11, reference={"profile": "eq31"})
    rig = Rig(**kw)
    samples = [rig.step() for _ in range(1234)]
    _equal(_stack(samples, rig.params, rig.rate), simulate(1.234, **kw))


def test_tick_equals_batch_with_live_changes():
    """The same changes at the same samples give the same arrays, stepped or run in batches."""

    def drive(rig: Rig, advance) -> SimResult:
        parts = [advance(rig, 333)]
        rig.set_reference({"profile": "steps", "values": [2.0, 5.0], "period": 0.4})
        parts.append(advance(rig, 250))
        rig.set_excitation(Excitation(kind="sine", amplitude=0.4, frequency=1.1))
        rig.set_reference({"profile": "constant", "value": 1.0, "joint": 1})
        parts.append(advance(rig, 401))
        rig.set_force(60.0)
        parts.append(advance(rig, 7))
        rig.set_excitation({"kind": "hold"})
        rig.set_force(None)
        parts.append(advance(rig, 900))
        return SimResult(
            t=np.concatenate([p.t for p in parts]),
            seq=np.concatenate([p.seq for p in parts]),
            params=rig.params,
            rate=rig.rate,
            **{n: np.concatenate([getattr(p, n) for p in parts]) for n in SIGNALS},
        )

    def ticks(rig: Rig, n: int) -> SimResult:
        return _stack([rig.step() for _ in range(n)], rig.params, rig.rate)

    def batch(rig: Rig, n: int) -> SimResult:
        return rig.run(n)

    a = drive(Rig(joints=2, seed=3), ticks)
    b = drive(Rig(joints=2, seed=3), batch)
    _equal(a, b)
    np.testing.assert_array_equal(a.seq, np.arange(a.seq.size))


def test_rewind_recomputes_from_an_earlier_sample_as_if_never_run_ahead():
    """A real-time loop runs the rig ahead, then a change must apply from an earlier sample."""
    a, b = Rig(joints=2, seed=5), Rig(joints=2, seed=5)
    a.run(120)
    assert a.computed_ahead() == 80  # the rest of the first block of 200
    a.run(30)  # ahead of where the change applies
    a.rewind(137)
    assert a.seq == 137
    a.set_reference({"profile": "constant", "value": 6.0})
    b.run(137)
    b.set_reference({"profile": "constant", "value": 6.0})
    _equal(a.run(400), b.run(400))
    with pytest.raises(ValueError, match="seq: 10 is not within"):
        a.rewind(10)  # that block is gone
    with pytest.raises(ValueError, match="seq"):
        Rig().rewind(0)


def test_rewind_goes_back_into_the_block_before_the_last():
    """The simulator keeps up to 109 samples computed ahead, so a change may have to apply
    from a sample of the block before the one computed last: the samples again, and a change
    there, are what a rig driven to that sample directly gives (noise blocks of 1000 too)."""
    for k_run, k_change, change in (
        (440, 380, ("set_reference", {"profile": "constant", "value": 6.0})),
        (449, 385, ("set_excitation", {"kind": "chirp"})),
        (1040, 950, ("set_reference", {"profile": "constant", "value": 1.0})),  # noise block 0
    ):
        direct, ahead = Rig(joints=3, seed=7), Rig(joints=3, seed=7)
        direct.run(k_change)
        ahead.run(k_run)  # into the block after the one holding k_change
        ahead.rewind(k_change)
        _equal(ahead.run(300), direct.run(300))  # the same samples again
        direct, ahead = Rig(joints=3, seed=7), Rig(joints=3, seed=7)
        direct.run(k_change)
        ahead.run(k_run)
        ahead.rewind(k_change)
        for rig in (direct, ahead):
            getattr(rig, change[0])(change[1])
        _equal(ahead.run(900), direct.run(900))
    rig = Rig(seed=7)
    rig.run(650)  # blocks [400, 600) and [600, 800)
    with pytest.raises(ValueError, match="seq: 390 is not within the samples computed last"):
        rig.rewind(390)
    rig.rewind(450)  # back into [400, 600), which is the last block again
    with pytest.raises(ValueError, match="seq: 399 is not within"):
        rig.rewind(399)
    rig.set_reference({"profile": "constant", "value": 2.0})
    with pytest.raises(ValueError, match="seq: 449 is not within"):
        rig.rewind(449)  # nor before a change


def test_joints_are_independent_and_shapes_right():
    one = simulate(2.0, joints=1, seed=5)
    three = simulate(2.0, joints=3, seed=5)
    assert three.t.shape == (2000,) and three.seq.shape == (2000,)
    for name in SIGNALS:
        assert getattr(three, name).shape == (2000, 3), name
        np.testing.assert_array_equal(getattr(three, name)[:, :1], getattr(one, name), err_msg=name)
    assert three.saturated.dtype == bool
    pos = three.true_position
    assert not np.array_equal(pos[:, 0], pos[:, 1]) and not np.array_equal(pos[:, 1], pos[:, 2])


def test_step_sample_fields():
    rig = Rig(joints=2, seed=0)
    s0, s1 = rig.step(), rig.step()
    assert (s0.seq, s0.t, s1.seq, s1.t) == (0, 0.0, 1, 0.001)
    assert rig.seq == 2 and rig.t == 0.002
    assert [f.name for f in dataclasses.fields(RigSample)][2:] == list(SIGNALS)
    for name in SIGNALS:
        assert getattr(s1, name).shape == (2,)
    assert s1.saturated.dtype == bool
    with pytest.raises(dataclasses.FrozenInstanceError):
        s1.seq = 5  # type: ignore[misc]


def test_run_zero_samples():
    r = Rig(joints=2).run(0)
    assert r.t.shape == (0,) and r.torque.shape == (0, 2) and r.saturated.dtype == bool


# ---------------------------------------------------------------- live settings


def test_set_reference_applies_from_the_next_sample_with_time_restarting():
    rig = Rig(joints=2, params=IDEAL)
    rig.run(500)
    rig.set_reference({"profile": "ramp", "start": 1.0, "end": 5.0, "duration": 1.0})
    r = rig.run(1000)
    np.testing.assert_allclose(r.damping_ref[:, 0], 1.0 + 4.0 * np.arange(1000) / 1000, atol=1e-12)
    rig.set_reference({"profile": "constant", "value": 7.0}, joint=1)
    r = rig.run(10)
    np.testing.assert_allclose(r.damping_ref[:, 0], 5.0)
    np.testing.assert_allclose(r.damping_ref[:, 1], 7.0)
    assert rig.references[1].to_dict() == {"profile": "constant", "value": 7.0}


def test_reference_with_joint_key_only_touches_that_joint():
    rig = Rig(joints=3, reference={"profile": "constant", "value": 5.0, "joint": 2})
    s = rig.step()
    np.testing.assert_array_equal(s.damping_ref, [3.0, 3.0, 5.0])
    assert rig.references[2].joint == 2


def test_set_force_and_back_to_control():
    rig = Rig(params=IDEAL, seed=1)
    rig.run(100)
    rig.set_force(55.0)
    assert rig.force is not None
    np.testing.assert_array_equal(rig.run(100).normal_force, 55.0)
    rig.set_force(None)
    assert rig.force is None
    r = rig.run(100)
    np.testing.assert_array_equal(
        r.normal_force, np.clip(desired_force(r.damping_ref, r.velocity), 0, IDEAL.F_max)
    )


@pytest.mark.parametrize(
    ("call", "field"),
    [
        (lambda r: r.set_reference({"profile": "constant", "value": 1.0}, joint=5), "joint"),
        (
            lambda r: r.set_reference({"profile": "constant", "value": 1.0, "joint": 0}, joint=1),
            "joint",
        ),
        (lambda r: r.set_reference({"profile": "constant", "value": -1.0}), "value"),
        (lambda r: r.set_force(float("nan")), "force"),
        (lambda r: r.set_excitation({"kind": "walk"}), "kind"),
        (lambda r: r.set_excitation({"speed": 1.0}), "speed"),
        (lambda r: r.run(-1), "n"),
    ],
)
def test_live_setting_errors_name_the_field(call, field):
    with pytest.raises(ValueError, match=f"^{field}"):
        call(Rig(joints=2))


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        (dict(joints=0), "joints"),
        (dict(seed=-1), "seed"),
        (dict(rate=0.0), "rate"),
        (dict(params={"K": 1.0}), "params"),
    ],
)
def test_rig_arguments_are_validated(kwargs, field):
    with pytest.raises(ValueError, match=f"^{field}"):
        Rig(**kwargs)


# ---------------------------------------------------------------- RigParams


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        (dict(K=-1.0), "K"),
        (dict(mu_a=0.0), "mu_a"),
        (dict(F_max=0.0), "F_max"),
        (dict(v_stribeck=0.0), "v_stribeck"),
        (dict(relax_time=0.0), "relax_time"),
        (dict(force_lag=float("inf")), "force_lag"),
        (dict(encoder_bits=12.5), "encoder_bits"),
        (dict(encoder_bits=40), "encoder_bits"),
        (dict(torque_noise="0.1"), "torque_noise"),
        (dict(velocity_tau=True), "velocity_tau"),
        (dict(spring_error=-1.0), "spring_error"),
        (dict(bogus=1.0), "bogus"),
    ],
)
def test_rig_params_validation_names_the_field(changes, field):
    with pytest.raises(ValueError, match=f"^{field}"):
        RigParams().replace(**changes)


def test_rig_params_round_trip_and_ideal():
    p = RigParams(K=25.0, encoder_bits=14)
    assert RigParams.from_dict(p.to_dict()) == p
    ideal = RigParams.ideal()
    assert (ideal.stiction, ideal.presliding, ideal.force_lag, ideal.torque_noise) == (0, 0, 0, 0)
    assert (ideal.encoder_bits, ideal.velocity_tau, ideal.spike_rate) == (0, 0, 0)
    assert RigParams.ideal(force_lag=0.002).force_lag == 0.002
    assert RigParams().encoder_bits == 12 and math.isclose(RigParams().velocity_tau, 0.01)
