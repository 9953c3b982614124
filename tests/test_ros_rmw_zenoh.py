"""rmw_zenoh's formats (vdamp_dash.ros.rmw_zenoh) against independent implementations: zenoh-ext's
own serializer for the attachments, rosbags' type hashes, and tokens written out by hand from
the layout of rmw_zenoh_cpp/src/detail/liveliness_utils.cpp."""

from __future__ import annotations

import pytest

pytest.importorskip("rosbags")

from zenoh.ext import Int64, z_serialize  # noqa: E402

from tests.ros_bags import typestore  # noqa: E402
from vdamp_dash.ros import rmw_zenoh as rz  # noqa: E402

GID = bytes(range(100, 116))


@pytest.mark.parametrize("seq,ts", [(1, 0), (42, 1_766_620_800_123_456_789), (2**63 - 1, -5)])
def test_attachments_are_zenoh_ext_serializations(seq, ts):
    compact = z_serialize((Int64(seq), Int64(ts), GID)).to_bytes()
    keyed = z_serialize(
        ("sequence_number", Int64(seq), "source_timestamp", Int64(ts), "source_gid", GID)
    ).to_bytes()
    assert rz.encode_attachment(seq, ts, GID) == compact and len(compact) == 33
    assert rz.encode_keyed_attachment(seq, ts, GID) == keyed and len(keyed) == 77
    for data, layout in ((compact, "compact"), (keyed, "keyed")):
        a = rz.decode_attachment(data)
        assert (a.sequence_number, a.source_timestamp, a.gid, a.layout) == (seq, ts, GID, layout)


@pytest.mark.parametrize("data", [None, b"", b"\x05hello", bytes(32), bytes(34)])
def test_other_attachments_are_refused(data):
    with pytest.raises(rz.AttachmentError):
        rz.decode_attachment(data)


def test_type_hashes_are_those_rosbags_computes():
    ts = typestore()
    for ros_type, h in rz.TYPE_HASHES.items():
        assert ts.hash_rihs01(ros_type) == h


def test_keys_and_tokens_in_rmw_zenohs_layout():
    js = "sensor_msgs/msg/JointState"
    h = rz.TYPE_HASHES[js]
    assert rz.data_key(3, "/robot/joint_states", js, h) == (
        f"3/robot/joint_states/sensor_msgs::msg::dds_::JointState_/{h}"
    )
    assert rz.data_key_any_hash(0, "/joint_states", js).endswith("JointState_/*")
    node = rz.Node(3, "a1b2", 7, "vdamp_bridge")
    assert node.node_token() == "@ros2_lv/3/a1b2/7/7/NN/%/%/vdamp_bridge"
    tok = node.topic_token("MP", 9, "/vdamp/damping", js, rz.HUMBLE_HASH, rz.qos_chunk())
    assert tok == (
        "@ros2_lv/3/a1b2/7/9/MP/%/%/vdamp_bridge/%vdamp%damping/"
        "sensor_msgs::msg::dds_::JointState_/TypeHashNotSupported/1:2:1,10:,:,:,,"
    )
    t = rz.parse_token(tok)
    assert (t.kind, t.topic, t.type_hash, t.node, t.namespace) == (
        "MP",
        "/vdamp/damping",
        "TypeHashNotSupported",
        "vdamp_bridge",
        "/",
    )
    # rmw_zenoh's keyexpr_to_qos: 6 ':'-parts; history 2, deadline 2, lifespan 2, liveliness 3
    parts = t.qos.split(":")
    assert len(parts) == 6
    assert [len(p.split(",")) for p in parts[2:]] == [2, 2, 2, 3]
    assert rz.parse_token("@ros2_lv/0/z/1/1/XX/%/%/n") is None
    assert rz.parse_token("@ros2_lv/0/z/1/2/MP/%/%/n") is None  # a publisher without its topic


def test_gid_is_xxh3_128_low_then_high():
    import xxhash

    token = "@ros2_lv/0/a1b2/0/0/NN/%/%/vdamp_bridge"
    digest = xxhash.xxh3_128_digest(token.encode())  # canonical: big-endian, high half first
    assert rz.gid_of(token) == digest[8:][::-1] + digest[:8][::-1]


@pytest.mark.parametrize("bad", ["joint_states", "/", "/a//b", "/a/", "/a b", "/1a"])
def test_topic_names_are_checked(bad):
    with pytest.raises(ValueError, match="--joint-states"):
        rz.check_topic(bad, "--joint-states")
