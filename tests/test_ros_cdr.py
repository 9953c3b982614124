"""The JointState / Float64MultiArray CDR codec against rosbags' serializer and deserializer."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rosbags")

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from tests.ros_bags import JS, Msg, serialize, typestore  # noqa: E402
from vdamp_dash.ros import cdr  # noqa: E402

TS = typestore()

names = st.lists(st.text(min_size=0, max_size=12).filter(lambda s: "\x00" not in s), max_size=5)
floats = st.floats(allow_nan=False, allow_infinity=False, width=64)


@st.composite
def joint_states(draw):
    name = draw(names)
    n = len(name)
    sizes = st.sampled_from([0, n, max(n - 1, 0), n + 1])
    return Msg(
        draw(st.integers(0, 2**31 - 1)) * 1_000_000_000 + draw(st.integers(0, 999_999_999)),
        name,
        draw(st.lists(floats, min_size=draw(sizes), max_size=n + 1)),
        draw(st.lists(floats, min_size=draw(sizes), max_size=n + 1)),
        draw(st.lists(floats, min_size=draw(sizes), max_size=n + 1)),
        frame_id=draw(st.text(max_size=9).filter(lambda s: "\x00" not in s)),
    )


@settings(max_examples=300, deadline=None)
@given(joint_states())
def test_decode_and_encode_match_rosbags_byte_for_byte(m):
    data = serialize(TS, m)
    ref = TS.deserialize_cdr(data, JS)
    got = cdr.decode_joint_state(data)
    assert (got.sec, got.nanosec) == (ref.header.stamp.sec, ref.header.stamp.nanosec)
    assert got.frame_id == ref.header.frame_id
    assert list(got.name) == list(ref.name)
    for f in ("position", "velocity", "effort"):
        assert getattr(got, f).tobytes() == np.asarray(getattr(ref, f), dtype="<f8").tobytes()
    again = cdr.encode_joint_state(
        got.stamp_ns, got.name, got.position, got.velocity, got.effort, got.frame_id
    )
    assert again == data


def test_vectorised_batch_equals_one_by_one_and_rosbags():
    rng = np.random.default_rng(3)
    msgs = []
    for k in range(200):
        name = ["a", "bb", "c"] if k % 50 else ["c", "a", "bb"]  # the order changes sometimes
        frame = "" if k != 77 else "base"  # another length: decoded alone
        v = rng.standard_normal(3)
        msgs.append(Msg(k * 1_000_000 + 5, name, rng.standard_normal(3), v, 2 * v, frame))
    msgs[10].effort = [1.0, 2.0]  # wrong length
    msgs[11].velocity = []  # missing
    msgs[12].velocity = [0.0, float("nan"), 1.0]
    msgs[13].name = ["a", "bb"]  # no joint c
    msgs[14].position = []  # no position: not needed
    payloads = [serialize(TS, m) for m in msgs]
    payloads[20] = payloads[20][:-5]  # truncated
    joints = ["bb", "c"]
    d = cdr.decode_joint_states(payloads, joints)
    assert d.ok.sum() == 200 - 5
    assert d.reason[10] == "effort: 2 values for 3 names"
    assert d.reason[11] == "velocity: missing (empty)"
    assert d.reason[12].startswith("velocity: nan for joint ")
    assert d.reason[13].startswith("name: no joint 'c'")
    assert d.reason[20].startswith("malformed CDR: truncated in effort")
    assert d.ok[14] and np.isnan(d.position[14]).all()
    for i in np.flatnonzero(d.ok):
        ref = TS.deserialize_cdr(payloads[i], JS)
        cols = [list(ref.name).index(j) for j in joints]
        assert d.stamp_ns[i] == ref.header.stamp.sec * 10**9 + ref.header.stamp.nanosec
        assert d.velocity[i].tobytes() == ref.velocity[cols].tobytes()
        assert d.effort[i].tobytes() == ref.effort[cols].tobytes()
        if len(ref.position):
            assert d.position[i].tobytes() == ref.position[cols].tobytes()
    one = [cdr.decode_joint_states([p], joints) for p in payloads]
    assert [o.ok[0] for o in one] == d.ok.tolist()
    for i, o in enumerate(one):
        if o.ok[0]:
            assert o.velocity[0].tobytes() == d.velocity[i].tobytes()


def test_big_endian_and_xcdr2_are_refused_by_name():
    m = Msg(1, ["a"], [1.0], [2.0], [3.0])
    obj = TS.deserialize_cdr(serialize(TS, m), JS)
    big = bytes(TS.serialize_cdr(obj, JS, little_endian=False))
    with pytest.raises(cdr.EncodingRefused, match="0x0000 \\(plain CDR, big-endian\\)"):
        cdr.decode_joint_states([big], ["a"])
    xcdr2 = b"\x00\x07\x00\x00" + serialize(TS, m)[4:]
    with pytest.raises(cdr.EncodingRefused, match="XCDR2, little-endian"):
        cdr.decode_joint_state(xcdr2)


def test_float64_multi_array_matches_rosbags():
    T = TS.types
    for label, data in (("", []), ("", [1.0]), ("damping", [0.5, -2.25, 3e300])):
        dims = [
            T["std_msgs/msg/MultiArrayDimension"](label=label, size=len(data), stride=len(data))
        ]
        msg = T["std_msgs/msg/Float64MultiArray"](
            layout=T["std_msgs/msg/MultiArrayLayout"](dim=dims if label else [], data_offset=0),
            data=np.asarray(data, dtype=np.float64),
        )
        ref = bytes(TS.serialize_cdr(msg, "std_msgs/msg/Float64MultiArray"))
        assert cdr.encode_float64_multi_array(data, label) == ref
        assert cdr.decode_float64_multi_array(ref).tolist() == data


@settings(max_examples=100, deadline=None)
@given(st.floats(width=64))
def test_float64_matches_rosbags(value):
    data = bytes(
        TS.serialize_cdr(TS.types["std_msgs/msg/Float64"](data=value), "std_msgs/msg/Float64")
    )
    got = cdr.decode_float64(data)
    ref = TS.deserialize_cdr(data, "std_msgs/msg/Float64").data
    assert np.float64(got).tobytes() == np.float64(ref).tobytes()
    with pytest.raises(cdr.CdrError, match="truncated in data"):
        cdr.decode_float64(data[:-1])


def test_only_the_arrays_needed_decide_a_message():
    """A pseudo-joint with an effort but no velocity (NaN, or an empty velocity array): usable
    when only effort is needed (the normal force of vdamp identify), skipped otherwise."""
    nan_velocity = serialize(TS, Msg(5, ["damper", "j1"], [], [float("nan"), 1.0], [40.0, 2.0]))
    no_velocity = serialize(TS, Msg(6, ["damper", "j1"], [], [], [41.0, 2.0]))
    d = cdr.decode_joint_states([nan_velocity, no_velocity], ["damper"], need=("effort",))
    assert d.ok.tolist() == [True, True] and d.effort[:, 0].tolist() == [40.0, 41.0]
    d = cdr.decode_joint_states([nan_velocity, no_velocity], ["damper"])
    assert d.ok.tolist() == [False, False]
    assert d.reason == ["velocity: nan for joint 'damper'", "velocity: missing (empty)"]
