"""The services' sans-IO parts: seq tracking, rate-limited logging, encoders, DeviceEstimator.

No Zenoh here: these are the decisions the services make, tested against the wire module and a
plain :class:`estimator.DampingEstimator` run by hand.
"""

from __future__ import annotations

import json
import logging
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from estimator import DampingEstimator, EstimatorParams
from vdamp_dash import wire
from vdamp_dash.estimator_service import DeviceEstimator, encode_estimate
from vdamp_dash.publisher import SampleEncoder
from vdamp_dash.service import (
    LatencyStats,
    Periodic,
    RateLimitedLog,
    Seq,
    SeqTracker,
)

# --------------------------------------------------------------------------------------------
# SeqTracker
# --------------------------------------------------------------------------------------------


def test_seq_tracker_classifies_and_counts_missing():
    t = SeqTracker(restart_gap=100)
    assert t.check(10) == (Seq.FIRST, 0)
    assert t.check(11) == (Seq.NEXT, 0)
    assert t.check(15) == (Seq.GAP, 3)
    assert t.check(15) == (Seq.DUPLICATE, 0)
    assert t.check(12) == (Seq.OUT_OF_ORDER, 0)
    assert t.last == 15  # ignored samples do not move the reference
    assert t.check(16) == (Seq.NEXT, 0)
    assert t.check(0) == (Seq.OUT_OF_ORDER, 0)  # back by 16 <= 100: late, not a restart
    assert t.check(200) == (Seq.GAP, 183)
    assert t.check(5) == (Seq.RESTART, 0)  # back by 195 > 100
    assert t.check(6) == (Seq.NEXT, 0)


def test_seq_tracker_boot_change_is_a_restart_whatever_the_seq():
    t = SeqTracker()
    t.check(0, "a")
    t.check(1, "a")
    assert t.check(2, "b") == (Seq.RESTART, 0)
    assert t.check(3, "b") == (Seq.NEXT, 0)
    assert t.check(4) == (Seq.NEXT, 0)  # a sample without boot: compared by seq only


# --------------------------------------------------------------------------------------------
# Logging without flooding, status figures
# --------------------------------------------------------------------------------------------


class _Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_rate_limited_log_first_then_one_summary_per_period(caplog):
    clock = _Clock()
    logger = logging.getLogger("vdamp.test")
    rl = RateLimitedLog(logger, period=10.0, clock=clock)
    # a command run in an earlier test may have set up the "vdamp" logger not to propagate:
    # catch the records on this logger itself, and only there
    logger.addHandler(caplog.handler)
    logger.propagate = False
    with caplog.at_level(logging.WARNING, logger="vdamp.test"):
        for i in range(1000):
            clock.t = i * 0.001
            rl.warning("rejected sample", f"velocity[0]: bad {i}")
        rl.warning("config refused", "lambda_min: no")
        clock.t = 5.0
        rl.flush()
        assert [r.getMessage() for r in caplog.records] == [
            "rejected sample: velocity[0]: bad 0",
            "config refused: lambda_min: no",
        ]
        clock.t = 10.5
        rl.flush()
        assert caplog.records[-1].getMessage() == (
            "rejected sample: 999 more in the last 10 s; last: velocity[0]: bad 999"
        )
        clock.t = 30.0
        rl.flush()  # nothing new: no line
        assert len(caplog.records) == 3
    logger.removeHandler(caplog.handler)
    logger.propagate = True


def test_latency_stats_percentiles_in_ms_and_reset():
    lat = LatencyStats(capacity=1000)
    assert lat.summary() is None
    for ns in range(1, 101):
        lat.add(ns * 1000)  # 1..100 us
    s = lat.summary()
    assert s == pytest.approx({"p50": 0.0505, "p99": 0.09901, "max": 0.1}, abs=1e-4)
    assert lat.summary() is None  # reset


def test_periodic_fires_once_per_period_without_bursts():
    clock = _Clock()
    p = Periodic(1.0, clock=clock)
    assert not p.due()
    clock.t = 1.0
    assert p.due() and not p.due()
    clock.t = 100.0  # suspended for a long time: one firing, not 99
    assert p.due() and not p.due()


# --------------------------------------------------------------------------------------------
# Encoders against the wire module
# --------------------------------------------------------------------------------------------


_finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


@settings(max_examples=60, deadline=None)
@given(
    J=st.integers(1, 5),
    data=st.data(),
)
def test_sample_encoder_output_is_a_valid_sample(J, data):
    arrays = {
        name: np.array(data.draw(st.lists(_finite, min_size=J, max_size=J)))
        for name in ("position", "velocity", "torque", "true_velocity")
    }
    arrays["damping_ref"] = np.array(data.draw(st.lists(st.floats(0, 100), min_size=J, max_size=J)))
    sat = np.array(data.draw(st.lists(st.booleans(), min_size=J, max_size=J)))
    payload = SampleEncoder(J, "b1").encode(7, 123, {**arrays, "saturated": sat})
    s = wire.decode_sample(payload)
    assert (s.seq, s.stamp_ns, s.joints, dict(s.extra)) == (7, 123, J, {"boot": "b1"})
    for name, a in arrays.items():
        np.testing.assert_allclose(getattr(s, name), a, rtol=0, atol=0)  # shortest-exact floats
    np.testing.assert_array_equal(s.saturated, sat)
    wire._sample_decoder.decode(payload)  # the fast path takes it (raises if not)


@pytest.mark.parametrize(
    "change",
    [
        {"velocity": np.array([np.nan])},
        {"torque": np.array([np.inf])},
        {"position": np.array([2e6])},
        {"damping_ref": np.array([-0.1])},
        {"velocity": np.array([1.0, 2.0])},
        {"velocity": [True]},
        {"velocity": ["1.0"]},
        {"saturated": np.array([1])},
    ],
)
def test_sample_encoder_leaves_anything_unusual_to_the_wire_module(change):
    given_ = {"position": np.zeros(1), "velocity": np.ones(1), "torque": np.ones(1), **change}
    assert SampleEncoder(1).encode(0, 0, given_) is None


@pytest.mark.parametrize("where", [0, 1, 2])
def test_sample_encoder_catches_nan_wherever_min_and_max_would_skip_it(where):
    v = np.array([1.0, -2.0, 3.0])
    v[where] = np.nan
    given_ = {"position": np.zeros(3), "velocity": v, "torque": np.ones(3)}
    assert SampleEncoder(3).encode(0, 0, given_) is None
    assert SampleEncoder(3).encode(0, 0, {**given_, "velocity": np.ones(3)}) is not None


def _listed_payload(seq, stamp_ns, out, rev):
    """wire.estimate_payload, msgspec from lists: the encoder the payloads must equal."""
    lists = [
        getattr(out, name).tolist()
        for name in ("damping", "torque_est", "forgetting", "weights", "damping_std", "updated")
    ]
    return wire.estimate_payload(seq, stamp_ns, *lists, rev, out.error.tolist())


def test_estimate_encoder_matches_the_wire_estimate():
    est = DampingEstimator(EstimatorParams(order=3), joints=4)
    rng = np.random.default_rng(1)
    for _ in range(50):
        v = rng.normal(size=4)
        out = est.update(v, 3 * v)
    payload = encode_estimate(42, 99, out, config_rev=3)
    e = wire.decode_estimate(payload)
    ref = wire.Estimate(
        seq=42,
        stamp_ns=99,
        damping=out.damping,
        torque_est=out.torque_est,
        forgetting=out.forgetting,
        weights=out.weights,
        damping_std=out.damping_std,
        updated=out.updated,
        config_rev=3,
        error=out.error,
    )
    assert e.seq == ref.seq and e.config_rev == 3 and e.order == 3
    for name in ("damping", "torque_est", "forgetting", "weights", "damping_std", "error"):
        np.testing.assert_array_equal(getattr(e, name), getattr(ref, name))  # shortest-exact
    np.testing.assert_array_equal(e.updated, ref.updated)
    # the bytes of the wire's list encoder (which the re-estimator writes), whether or not the
    # estimator's peak is given
    assert payload == _listed_payload(42, 99, out, 3)
    assert encode_estimate(42, 99, out, 3, est.last_peak) == payload
    assert 0 < est.last_peak < wire.LIMIT_ESTIMATE


@settings(max_examples=200, deadline=None)
@given(
    values=st.lists(
        st.floats(allow_nan=False, allow_infinity=False, width=64), min_size=9, max_size=9
    ),
    exponent=st.integers(-30, 30),
)
def test_estimate_encoder_writes_any_number_as_the_wire_module(values, exponent):
    """Shortest-exact floats in every notation (1e-07, 1e+22, ...), and the bound."""
    from estimator.rls import Estimate

    with np.errstate(over="ignore"):  # a product beyond float64 is not a case (assumed away)
        x = np.array(values) * 10.0**exponent
    assume(np.isfinite(x).all())
    out = Estimate(
        damping=x[0:1],
        torque_est=x[1:2],
        weights=x[2:5].reshape(1, 3),
        forgetting=np.array([0.97]),
        error=x[5:6],
        damping_std=np.abs(x[6:7]),
        updated=np.array([True]),
    )
    payload = encode_estimate(7, 8, out, 1)
    E = wire.LIMIT_ESTIMATE
    ref = wire.Estimate(
        seq=7,
        stamp_ns=8,
        damping=np.clip(out.damping, -E, E),
        torque_est=np.clip(out.torque_est, -E, E),
        forgetting=out.forgetting,
        weights=np.clip(out.weights, -E, E),
        damping_std=np.clip(out.damping_std, 0, E),
        updated=out.updated,
        config_rev=1,
        error=np.clip(out.error, -E, E),
    )
    assert payload == _listed_payload(7, 8, ref, 1)
    assert wire.decode_estimate(payload).to_json() == ref.to_json()


def test_estimate_encoder_refuses_non_finite_numbers():
    est = DampingEstimator(EstimatorParams(variant="paper"), joints=2)
    out = est.update([0.5, float("nan")], [1.0, 1.0])
    assert est.last_peak == math.inf and not est.state_is_finite()
    assert encode_estimate(1, 2, out, 0, est.last_peak) is None
    assert encode_estimate(1, 2, out, 0) is None


@st.composite
def _sample_payloads(draw):
    """Valid samples, some with one or two fields broken, removed or added."""
    J = draw(st.integers(1, 3))
    good = st.lists(st.floats(-10, 10), min_size=J, max_size=J)
    obj = {"v": 1, "seq": draw(st.integers(0, 2**63 - 1)), "stamp_ns": draw(st.integers(0, 9))}
    for name in ("position", "velocity", "torque", "normal_force", "damping_ref"):
        if name in ("position", "velocity", "torque") or draw(st.booleans()):
            obj[name] = draw(good) if name != "damping_ref" else [abs(x) for x in draw(good)]
    if draw(st.booleans()):
        obj["saturated"] = draw(st.lists(st.booleans(), min_size=J, max_size=J))
    if draw(st.booleans()):
        obj["boot"] = draw(st.one_of(st.text(max_size=4), st.integers()))
    junk = st.one_of(
        st.floats(allow_nan=True, allow_infinity=True),
        st.integers(-(10**400), 10**400),
        st.booleans(),
        st.none(),
        st.text(max_size=3),
        st.lists(st.one_of(st.floats(), st.integers(), st.booleans(), st.none()), max_size=4),
        st.dictionaries(st.text(max_size=2), st.integers(), max_size=2),
    )
    names = st.sampled_from([*obj, "v", "true_torque", "saturated", "note", "joint"])
    for _ in range(draw(st.integers(0, 2))):
        name = draw(names)
        if draw(st.integers(0, 3)) == 0:
            obj.pop(name, None)
        else:
            obj[name] = draw(junk)
    return obj


@settings(max_examples=400, deadline=None)
@given(obj=_sample_payloads())
def test_fast_sample_decoder_accepts_exactly_what_the_wire_module_accepts(obj):
    payload = json.dumps(obj, allow_nan=True).encode()
    try:
        ref = wire.decode_sample(payload)
    except wire.WireError as exc:
        with pytest.raises(wire.WireError) as got:
            wire.read_sample(payload)
        assert str(got.value) == str(exc)
        return
    d = wire.read_sample(payload)
    assert (d.seq, d.stamp_ns, d.joints) == (ref.seq, ref.stamp_ns, ref.joints)
    np.testing.assert_array_equal(d.velocity, ref.velocity)
    np.testing.assert_array_equal(d.torque, ref.torque)


# --------------------------------------------------------------------------------------------
# DeviceEstimator: the estimator service without the network
# --------------------------------------------------------------------------------------------


def _payload(seq, v, tau, joints=1, boot="b1", **extra):
    s = wire.Sample(
        seq=seq,
        stamp_ns=1_000_000 + seq,
        position=np.zeros(joints),
        velocity=np.full(joints, v),
        torque=np.full(joints, tau),
        extra={"boot": boot, **extra} if boot else extra,
    )
    return s.to_json()


def _signal(n, seed=0):
    rng = np.random.default_rng(seed)
    v = 1.5 * np.sin(np.arange(n) / 50.0) + 0.2
    return v, 3.0 * v + rng.normal(0, 0.01, n)


def test_device_estimator_matches_a_plain_estimator_through_bad_input():
    v, tau = _signal(400)
    dev = DeviceEstimator("rig1", EstimatorParams())
    plain = DampingEstimator(EstimatorParams(), joints=1)
    bad = [
        b"not json",
        b'{"seq": 1}',
        b'{"v":1,"seq":5,"stamp_ns":1,"position":[0],"velocity":[NaN],"torque":[1]}',
        b'{"v":1,"seq":5,"stamp_ns":1,"position":[0],"velocity":[1e300],"torque":[1]}',
        b'{"v":1,"seq":5,"stamp_ns":1,"position":[0,0],"velocity":[1],"torque":[1]}',
        b'{"v":1,"seq":5,"stamp_ns":1,"position":[0],"velocity":["1"],"torque":[1]}',
        b"[" * 5000 + b"]" * 5000,
        b'{"x":' + b"1" * (wire.MAX_PAYLOAD_BYTES + 10) + b"}",
        b"\xff\xfe",
    ]
    for k in range(400):
        if k % 50 == 10:
            for b in bad:
                assert dev.on_sample(b) is None
        out = dev.on_sample(_payload(k, v[k], tau[k]))
        ref = plain.update(v[k], tau[k])
        e = wire.decode_estimate(out)
        assert e.seq == k
        np.testing.assert_allclose(e.damping, ref.damping, rtol=1e-11)
    assert dev.counts["rejected"] == 8 * len(bad)
    assert dev.counts["received"] == 400 + 8 * len(bad)
    assert dev.counts["missing"] == dev.counts["duplicate"] == dev.counts["out_of_order"] == 0
    assert np.isfinite(dev.estimator.covariance).all()
    assert dev.last_error.startswith("rejected sample: ")


def test_device_estimator_duplicates_gaps_out_of_order_and_restart():
    dev = DeviceEstimator("rig1", EstimatorParams())
    for k in range(10):
        assert dev.on_sample(_payload(k, 1.0, 3.0)) is not None
    assert dev.on_sample(_payload(9, 1.0, 3.0)) is None
    assert dev.on_sample(_payload(5, 1.0, 3.0)) is None
    assert dev.on_sample(_payload(13, 1.0, 3.0)) is not None
    assert (dev.counts["duplicate"], dev.counts["out_of_order"], dev.counts["missing"]) == (1, 1, 3)
    w_before = dev.estimator.weights
    # the device restarts: new boot id, seq from 0 -> estimator reset, estimates carry on
    out = dev.on_sample(_payload(0, 1.0, 3.0, boot="b2"))
    assert out is not None and wire.decode_estimate(out).seq == 0
    assert dev.counts["restarts"] == 1
    assert not np.allclose(dev.estimator.weights, w_before)
    for k in range(1, 5):
        assert dev.on_sample(_payload(k, 1.0, 3.0, boot="b2")) is not None
    assert dev.counts["out_of_order"] == 1  # not counted again after the restart
    # a restart without boot ids: seq back by more than RESTART_GAP
    dev2 = DeviceEstimator("rig2", EstimatorParams(), restart_gap=100)
    for k in range(1000, 1010):
        dev2.on_sample(_payload(k, 1.0, 3.0, boot=None))
    assert dev2.on_sample(_payload(0, 1.0, 3.0, boot=None)) is not None
    assert dev2.counts["restarts"] == 1


def test_two_publishers_on_one_device_name_are_named_as_the_likely_cause(caplog):
    dev = DeviceEstimator("rig1", EstimatorParams())
    dev.on_sample(_payload(0, 1.0, 3.0, boot="a"))
    dev.on_sample(_payload(0, 1.0, 3.0, boot="b"))  # once: a restart like any other
    assert dev.counts["restarts"] == 1 and dev.last_error is None
    for k in range(1, 4):  # then the two alternate
        dev.on_sample(_payload(k, 1.0, 3.0, boot="a"))
        dev.on_sample(_payload(k, 1.0, 3.0, boot="b"))
    assert dev.counts["restarts"] == 7
    assert dev.last_error == (
        "two publishers on one device name?: boot id 'b' came back after 'a': each of their "
        "samples resets the estimator; give each publisher its own --device"
    )
    assert "rig1: two publishers on one device name?" in caplog.text
    # a loop of a replay: one boot id, seq back to 0 at each pass (a restart by seq)
    looped = DeviceEstimator("rig3", EstimatorParams(), restart_gap=100)
    for _ in range(3):
        for k in range(300):
            looped.on_sample(_payload(k, 1.0, 3.0, boot="B"))
    assert looped.counts["restarts"] == 2 and looped.last_error is None
    # a device that restarts again and again, each time with a new boot id, is not taken for two
    one = DeviceEstimator("rig2", EstimatorParams())
    for k in range(10):
        one.on_sample(_payload(0, 1.0, 3.0, boot=f"run{k}"))
    assert one.counts["restarts"] == 9 and one.last_error is None


def test_device_estimator_joint_count_change_gives_a_fresh_estimator():
    dev = DeviceEstimator("rig1", EstimatorParams())
    dev.on_sample(_payload(0, 1.0, 3.0, joints=2))
    assert dev.joints == 2
    out = dev.on_sample(_payload(1, 1.0, 3.0, joints=3))
    assert wire.decode_estimate(out).joints == 3 and dev.joints == 3


def test_device_estimator_configs_refused_or_applied_with_revision():
    dev = DeviceEstimator("rig1", EstimatorParams())
    dev.on_sample(_payload(0, 1.0, 3.0))
    assert wire.decode_estimate(dev.on_sample(_payload(1, 1.0, 3.0))).config_rev == 0
    for bad, reason in [
        (b'{"lambda_min": 2}', "lambda_min"),
        (b'{"nope": 1}', "nope"),
        (b'{"order": 1.5}', "order"),
        (b'{"reset": "yes"}', "reset"),
        (b"{", "payload"),
    ]:
        assert not dev.on_config(bad)
        assert dev.last_error.startswith(f"config refused: {reason}")
    assert dev.params == EstimatorParams() and dev.config_rev == 0
    assert dev.counts["configs_refused"] == 5
    assert dev.on_config(b'{"lambda_min": 0.9}')
    assert dev.params.lambda_min == 0.9 and dev.estimator.params.lambda_min == 0.9
    assert wire.decode_estimate(dev.on_sample(_payload(2, 1.0, 3.0))).config_rev == 1
    assert dev.on_config(b'{"reset": true}')
    np.testing.assert_array_equal(dev.estimator.weights, np.ones((1, EstimatorParams().order)))
    assert dev.on_config(b'{"order": 3}')
    assert wire.decode_estimate(dev.on_sample(_payload(3, 1.0, 3.0))).order == 3
    assert dev.config_rev == 3


@pytest.mark.parametrize("variant", ["paper", "robust"])
def test_device_estimator_never_keeps_a_non_finite_state(variant):
    # a covariance of 1e300 I (no config sets one: p0 <= 1e12; set here as a state restored from
    # elsewhere could be): with phidot = 1000 rad/s and order 2, r = v^T P v overflows (with
    # order 1 the kernel's scaled regressor keeps it finite since issue 21)
    dev = DeviceEstimator("rig1", EstimatorParams(variant=variant, order=2))
    assert dev.on_sample(_payload(0, 0.5, 1.5)) is not None
    state = dev.estimator.get_state()
    dev.estimator.set_state(
        weights=state.weights,
        covariance=np.full_like(state.covariance, 0.0) + 1e300 * np.eye(state.covariance.shape[-1]),
        sigma=state.sigma,
        last_v=state.last_v,
    )
    assert dev.on_sample(_payload(1, 1000.0, 3000.0)) is None
    assert dev.counts["diverged"] == 1 and "estimator diverged" in dev.last_error
    assert np.isfinite(dev.estimator.covariance).all()
    assert np.isfinite(dev.estimator.weights).all()
    assert dev.on_config(b'{"p0": 1000, "reset": true}')
    e = wire.decode_estimate(dev.on_sample(_payload(2, 1000.0, 3000.0)))
    assert np.isfinite(e.damping).all() and e.config_rev == 1


def test_device_estimator_state_and_status():
    dev = DeviceEstimator("rig1", EstimatorParams())
    assert dev.state()["weights"] is None
    v, tau = _signal(50)
    for k in range(50):
        dev.on_sample(_payload(k, v[k], tau[k]))
    st_ = dev.state()
    assert st_["seq"] == 49 and st_["stamp_ns"] == 1_000_049 and st_["config_rev"] == 0
    assert st_["params"] == EstimatorParams().to_dict() and st_["boot"] == "b1"
    np.testing.assert_array_equal(st_["weights"], dev.estimator.weights)
    np.testing.assert_array_equal(st_["covariance"], dev.estimator.covariance)
    assert len(st_["sigma"]) == len(st_["last_v"]) == 1
    json.dumps(st_, allow_nan=False)
    dev.published(250_000)
    status = wire.decode_status(dev.status(started=0.0).to_json())
    assert status.service == "estimator" and status.counts["received"] == 50
    assert status.latency_ms["max"] == 0.25
    assert status.extra["joints"] == 1 and math.isfinite(status.uptime_s)
