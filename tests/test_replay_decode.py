"""The re-estimation's fast decoders and encoder agree with the wire module, case by case.

The fast sample and estimate decoders of :mod:`vdamp_dash.mcap_estimate` must accept exactly what
:func:`vdamp_dash.wire.decode_sample` / :func:`~vdamp_dash.wire.decode_estimate` accept, with the
same numbers; the estimate encoder must write what the wire decodes to the same numbers.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from estimator import DampingEstimator, EstimatorParams
from vdamp_dash import mcap_estimate, wire

FIELDS = (
    "position",
    "velocity",
    "torque",
    "normal_force",
    "damping_ref",
    "true_velocity",
    "true_torque",
    "true_damping",
)

numbers = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False, width=64),
    st.floats(min_value=-2e6, max_value=2e6),
    st.integers(min_value=-(10**7), max_value=10**7),
    st.sampled_from([0, -0.0, 1e6, -1e6, 1e5, 100.0, 100.0000001, 1e-300, 5e-324]),
)
odd = st.one_of(st.none(), st.booleans(), st.text(max_size=3), st.just([]), st.just({}))


@st.composite
def sample_objects(draw):
    joints = draw(st.integers(1, 3))
    obj: dict = {}
    if draw(st.booleans()):
        obj["v"] = draw(st.sampled_from([1, 1, 2, True, 1.0, "1"]))
    obj["seq"] = draw(st.one_of(st.integers(0, 2**63 - 1), st.integers(-5, 5), odd))
    obj["stamp_ns"] = draw(st.one_of(st.integers(0, 2**63), odd))
    for name in FIELDS:
        if name in ("position", "velocity", "torque") or draw(st.booleans()):
            n = joints if draw(st.integers(0, 9)) else draw(st.integers(0, 4))
            obj[name] = draw(
                st.lists(
                    st.one_of(numbers, odd) if draw(st.integers(0, 5)) == 0 else numbers,
                    min_size=n,
                    max_size=n,
                )
            )
        if draw(st.integers(0, 12)) == 0:
            obj.pop(name, None)
    if draw(st.booleans()):
        obj["saturated"] = draw(
            st.lists(st.one_of(st.booleans(), st.integers(0, 1)), min_size=joints, max_size=joints)
        )
    if draw(st.integers(0, 4)) == 0:
        obj["boot"] = draw(st.one_of(st.text(max_size=70), st.integers(), st.none()))
    if draw(st.integers(0, 6)) == 0:
        obj[draw(st.text(min_size=1, max_size=5))] = draw(st.one_of(numbers, odd))
    if draw(st.integers(0, 8)) == 0:
        obj[draw(st.sampled_from(FIELDS))] = None
    return obj


def verdict(decode, data: bytes):
    try:
        return decode(data), None
    except wire.WireError as exc:
        return None, exc


def same_numbers(a, b) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return np.array_equal(np.asarray(a, dtype=float), np.asarray(b, dtype=float))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sample_objects())
def test_the_fast_sample_decoder_agrees_with_the_wire(obj):
    data = json.dumps(obj, allow_nan=False).encode()
    ours, our_err = verdict(mcap_estimate.decode_sample, data)
    theirs, their_err = verdict(wire.decode_sample, data)
    assert (our_err is None) == (their_err is None), (our_err, their_err)
    if ours is not None:
        assert (ours.seq, ours.stamp_ns) == (theirs.seq, theirs.stamp_ns)
        for name in FIELDS:
            assert same_numbers(getattr(ours, name), getattr(theirs, name)), name
        assert same_numbers(ours.saturated, theirs.saturated)


@pytest.mark.parametrize(
    "data",
    [
        b'{"seq":1,"stamp_ns":2,"position":[NaN],"velocity":[1],"torque":[1]}',
        b'{"seq":1,"stamp_ns":2,"position":[1e999],"velocity":[1],"torque":[1]}',
        b'{"seq":1,"stamp_ns":2,"position":[1],"velocity":[1],"torque":[1],"boot":"\\ud800"}',
        b'{"seq":1,"stamp_ns":2,"position":[1],"velocity":[1],"torque":[1],"x":[[[[[[[[[1]]]]]]]]]}',
        b'{"seq":1.0,"stamp_ns":2,"position":[1],"velocity":[1],"torque":[1]}',
        b'{"seq":1,"stamp_ns":2,"position":[1],"velocity":[true],"torque":[1]}',
        b'{"seq":1,"stamp_ns":2,"position":[1],"velocity":[1],"torque":[1],"saturated":[1]}',
        b'{"seq":1,"stamp_ns":2,"position":[1],"velocity":[1],"torque":[1],"normal_force":null}',
        b'\xff{"seq":1}',
        b"[]",
    ],
)
def test_awkward_samples_get_the_wire_verdict(data):
    _, our_err = verdict(mcap_estimate.decode_sample, data)
    _, their_err = verdict(wire.decode_sample, data)
    assert (our_err is None) == (their_err is None)
    if their_err is not None:
        assert str(our_err) == str(their_err)


def test_a_sample_with_extra_fields_decodes_through_the_wire():
    s = wire.Sample(
        seq=3,
        stamp_ns=4,
        position=[1.0],
        velocity=[2.0],
        torque=[3.0],
        extra={"boot": "b1", "note": {"a": [1, 2]}},
    )
    d = mcap_estimate.decode_sample(s.to_json())
    assert d.boot == "b1" and list(d.velocity) == [2.0]


@st.composite
def estimate_objects(draw):
    joints, order = draw(st.integers(1, 3)), draw(st.integers(1, 3))
    vec = st.lists(numbers, min_size=joints, max_size=joints)
    obj = {
        "seq": draw(st.integers(0, 10**9)),
        "stamp_ns": draw(st.integers(0, 10**18)),
        "damping": draw(vec),
        "torque_est": draw(vec),
        "forgetting": draw(st.lists(st.floats(-0.1, 1.1), min_size=joints, max_size=joints)),
        "weights": draw(
            st.lists(
                st.lists(numbers, min_size=order, max_size=order), min_size=joints, max_size=joints
            )
        ),
        "damping_std": draw(vec),
        "updated": draw(st.lists(st.booleans(), min_size=joints, max_size=joints)),
        "config_rev": draw(st.one_of(st.integers(0, 100), st.integers(-2, -1))),
    }
    if draw(st.booleans()):
        obj["error"] = draw(vec)
    if draw(st.integers(0, 5)) == 0:
        obj["weights"][0] = obj["weights"][0] + [1.0]
    return obj


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(estimate_objects())
def test_the_fast_estimate_decoder_agrees_with_the_wire(obj):
    data = json.dumps(obj).encode()
    ours, our_err = verdict(mcap_estimate.decode_estimate, data)
    theirs, their_err = verdict(wire.decode_estimate, data)
    assert (our_err is None) == (their_err is None), (our_err, their_err)
    if ours is not None:
        for name in ("damping", "torque_est", "forgetting", "weights", "damping_std", "updated"):
            assert same_numbers(getattr(ours, name), getattr(theirs, name)), name
        assert ours.config_rev == theirs.config_rev and same_numbers(ours.error, theirs.error)


@pytest.mark.parametrize("variant", ["paper", "robust"])
def test_encoded_estimates_decode_to_the_estimator_output(variant):
    rng = np.random.default_rng(1)
    v = rng.normal(0, 1, (300, 2)) * np.array([1.0, 1e-4])
    tau = 3 * v + rng.normal(0, 0.01, v.shape)
    out = DampingEstimator(EstimatorParams(variant=variant), 2).run(v, tau)
    payloads = mcap_estimate.encode_estimates(list(range(300)), list(range(300)), out, 7)
    for k, p in enumerate(payloads):
        e = wire.decode_estimate(p)
        w = wire.Estimate(
            seq=k,
            stamp_ns=k,
            damping=out.damping[k],
            torque_est=out.torque_est[k],
            forgetting=out.forgetting[k],
            weights=out.weights[k],
            damping_std=out.damping_std[k],
            updated=out.updated[k],
            config_rev=7,
            error=out.error[k],
        )
        assert e == w
        assert json.loads(p) == json.loads(w.to_json())


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    joints=st.integers(1, 4),
    order=st.integers(1, 4),
    scale=st.sampled_from([1e-9, 1e-3, 1.0, 1e6, 1e15]),
    seed=st.integers(0, 2**16),
)
def test_block_payloads_are_the_bytes_the_service_publishes(joints, order, scale, seed):
    """A re-estimate equals the recorded estimate byte for byte only if the block encoder
    (orjson, one call per field) writes what the service's per-sample encoder writes,
    clipping and all."""
    from estimator.rls import Estimate
    from vdamp_dash.estimator_service import encode_estimate

    rng = np.random.default_rng(seed)
    T = 40
    out = Estimate(
        damping=rng.normal(0, scale, (T, joints)),
        torque_est=rng.normal(0, scale, (T, joints)),
        weights=rng.normal(0, scale, (T, joints, order)),
        forgetting=rng.choice([0.5, 0.97, 1.0], (T, joints)),
        error=rng.normal(0, scale, (T, joints)),
        damping_std=np.abs(rng.normal(0, scale, (T, joints))),
        updated=rng.random((T, joints)) < 0.5,
    )
    out.damping[3, 0] = np.nan  # rows with a non-finite number are not published
    out.error[5, -1] = -np.inf
    seq = rng.integers(0, 2**62, T).tolist()
    stamps = rng.integers(0, 2**62, T).tolist()
    block = mcap_estimate.encode_estimates(seq, stamps, out, 11)
    for k in range(T):
        row = Estimate(**{f.name: getattr(out, f.name)[k] for f in dataclasses.fields(out)})
        assert block[k] == encode_estimate(seq[k], stamps[k], row, 11), k
    assert block[3] is None and block[5] is None
