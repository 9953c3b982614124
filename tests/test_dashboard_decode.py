"""The dashboard's batch decoders accept exactly what the wire module accepts."""

from __future__ import annotations

import json

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from vdamp_dash import wire
from vdamp_dash.dashboard.decode import (
    ESTIMATE_COLUMNS,
    SAMPLE_COLUMNS,
    decode_estimates,
    decode_samples,
)

JUNK = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**400), 10**400),
    st.booleans(),
    st.none(),
    st.text(max_size=3),
    st.lists(st.one_of(st.floats(), st.integers(), st.booleans(), st.none()), max_size=4),
    st.dictionaries(st.text(max_size=2), st.integers(), max_size=2),
)


def _break(draw, obj: dict, extra_names: list[str]) -> dict:
    names = st.sampled_from([*obj, "v", *extra_names, "note", "joint"])
    for _ in range(draw(st.integers(0, 2))):
        name = draw(names)
        if draw(st.integers(0, 3)) == 0:
            obj.pop(name, None)
        else:
            obj[name] = draw(JUNK)
    return obj


@st.composite
def sample_objects(draw):
    """Valid samples (as the publishers write them, or not), some with fields broken."""
    J = draw(st.integers(1, 3))
    num = st.one_of(st.floats(-1e6, 1e6), st.integers(-(10**6), 10**6))
    vec = st.lists(num, min_size=J, max_size=J)
    obj = {"v": 1, "seq": draw(st.integers(0, 2**63 - 1)), "stamp_ns": draw(st.integers(0, 9))}
    for name in ("position", "velocity", "torque", "normal_force", "damping_ref", "true_torque"):
        if name in ("position", "velocity", "torque") or draw(st.booleans()):
            obj[name] = draw(vec) if name != "damping_ref" else [abs(x) % 101 for x in draw(vec)]
    if draw(st.booleans()):
        obj["saturated"] = draw(st.lists(st.booleans(), min_size=J, max_size=J))
    if draw(st.booleans()):
        obj["boot"] = draw(st.one_of(st.text(max_size=4), st.integers()))
    return _break(draw, obj, ["true_damping", "saturated", "normal_force"])


@st.composite
def estimate_objects(draw):
    J = draw(st.integers(1, 3))
    n = draw(st.integers(1, 3))
    num = st.floats(-1e3, 1e3)
    vec = st.lists(num, min_size=J, max_size=J)
    obj = {
        "v": 1,
        "seq": draw(st.integers(0, 2**63 - 1)),
        "stamp_ns": draw(st.integers(0, 9)),
        "damping": draw(vec),
        "torque_est": draw(vec),
        "forgetting": draw(st.lists(st.floats(0.0, 1.0), min_size=J, max_size=J)),
        "weights": draw(st.lists(st.lists(num, min_size=n, max_size=n), min_size=J, max_size=J)),
        "damping_std": [abs(x) for x in draw(vec)],
        "updated": draw(st.lists(st.booleans(), min_size=J, max_size=J)),
        "config_rev": draw(st.integers(0, 10)),
    }
    if draw(st.booleans()):
        obj["error"] = draw(vec)
    return _break(draw, obj, ["error", "weights", "forgetting"])


def _payload(obj: dict) -> bytes:
    return json.dumps(obj, allow_nan=True).encode()


_BASE = {"v": 1, "seq": 1, "stamp_ns": 1, "position": [0.0], "velocity": [1.0], "torque": [2.0]}


@settings(max_examples=500, deadline=None)
@given(objs=st.lists(sample_objects(), min_size=1, max_size=4))
@example(objs=[{**_BASE, "boot": 10**30}, {**_BASE, "boot": -(2**63)}])  # 64-bit boot ids only
def test_sample_batches_decode_exactly_as_the_wire_module(objs):
    payloads = [_payload(o) for o in objs]
    expected, errors = [], []
    for p in payloads:
        try:
            expected.append(wire.decode_sample(p))
        except wire.WireError as exc:
            errors.append(str(exc))
    blocks, got_errors = decode_samples(payloads)
    assert sorted(got_errors) == sorted(errors)
    got = [(b, i) for b in blocks for i in range(len(b))]
    assert len(got) == len(expected)
    for (block, i), ref in zip(got, expected, strict=True):
        assert block.seq[i] == ref.seq and block.stamp_ns[i] == ref.stamp_ns
        assert block.joints == ref.joints
        for name in SAMPLE_COLUMNS:
            want = getattr(ref, name)
            if want is None:
                assert np.isnan(block.fields[name][i]).all()
            else:
                np.testing.assert_array_equal(block.fields[name][i], want)


@settings(max_examples=500, deadline=None)
@given(objs=st.lists(estimate_objects(), min_size=1, max_size=4))
def test_estimate_batches_decode_exactly_as_the_wire_module(objs):
    payloads = [_payload(o) for o in objs]
    expected, errors = [], []
    for p in payloads:
        try:
            expected.append(wire.decode_estimate(p))
        except wire.WireError as exc:
            errors.append(str(exc))
    blocks, got_errors = decode_estimates(payloads)
    assert sorted(got_errors) == sorted(errors)
    got = [(b, i) for b in blocks for i in range(len(b))]
    assert len(got) == len(expected)
    for (block, i), ref in zip(got, expected, strict=True):
        assert (block.seq[i], block.stamp_ns[i], block.config_rev[i]) == (
            ref.seq,
            ref.stamp_ns,
            ref.config_rev,
        )
        for name in ESTIMATE_COLUMNS:
            np.testing.assert_array_equal(block.fields[name][i], getattr(ref, name))
        np.testing.assert_array_equal(block.weights[i], ref.weights)


def test_the_usual_batch_keeps_arrival_order_and_marks_absent_fields():
    samples = [
        wire.Sample(seq=k, stamp_ns=k, position=[0.0], velocity=[k], torque=[0.0]).to_json()
        for k in range(5)
    ]
    (block,), errors = decode_samples(samples)
    assert not errors and block.seq.tolist() == list(range(5))
    assert block.fields["velocity"][:, 0].tolist() == [0, 1, 2, 3, 4]
    assert np.isnan(block.fields["normal_force"]).all()
    # a change of J within a batch gives two blocks, in order
    two = wire.Sample(seq=5, stamp_ns=5, position=[0, 0], velocity=[1, 2], torque=[0, 0])
    blocks, _ = decode_samples([*samples, two.to_json(), b"not json"])
    assert [len(b) for b in blocks] == [5, 1] and blocks[1].joints == 2
