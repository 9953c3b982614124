"""``vdamp estimate BAG --topic /joint_states``: ROS 2 bags written with rosbags, estimated
exactly as the same numbers given as a CSV log."""

from __future__ import annotations

import csv

import numpy as np
import pytest

pytest.importorskip("rosbags")

from tests.ros_bags import Motion, Msg, Other, write_bag, write_bare_mcap  # noqa: E402
from vdamp_dash import cli  # noqa: E402
from vdamp_dash.csvlog import number  # noqa: E402
from vdamp_dash.ros.bag import is_bag, read_joint_states  # noqa: E402


def _csv_of(a, j: int, path) -> None:
    """The CSV log of joint ``j`` of joint arrays ``a``: the columns the bag output starts with."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "seq", "stamp_ns", "position", "velocity", "torque"])
        for i in range(a.t.size):
            w.writerow(
                [
                    number(a.t[i]),
                    int(a.seq[i]),
                    int(a.stamp_ns[i]),
                    number(a.position[i, j]),
                    number(a.velocity[i, j]),
                    number(a.torque[i, j]),
                ]
            )


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.reader(fh))


@pytest.fixture(scope="module")
def motion():
    return Motion(n=2500)


@pytest.mark.parametrize(
    "make",
    [
        lambda p, m: write_bag(p / "zstd", m),
        lambda p, m: write_bag(p / "chunks", m, compressed=False),
        lambda p, m: write_bag(p / "sqlite", m, storage="sqlite3"),
        lambda p, m: write_bare_mcap(p / "robot.lz4", m, compression="lz4"),
        lambda p, m: write_bare_mcap(p / "flat.mcap", m, chunked=False),
        lambda p, m: next(write_bag(p / "sq", m, storage="sqlite3").glob("*.db3")),
    ],
    ids=["mcap-zstd", "mcap-chunks", "sqlite3", "bare-lz4-no-suffix", "bare-unchunked", "bare-db3"],
)
def test_one_joint_output_is_that_of_the_same_data_as_csv(tmp_path, motion, make, capsys):
    bag = make(tmp_path, motion.msgs)
    assert is_bag(str(bag))
    out = tmp_path / "bag.csv"
    argv = ["estimate", str(bag), "--topic", "/joint_states", "--joint", "j2"]
    assert cli.main([*argv, "-o", str(out), "--no-progress"]) == 0
    a = read_joint_states(str(bag), "/joint_states", ["j2"])
    log = tmp_path / "log.csv"
    _csv_of(a, 0, log)
    ref = tmp_path / "ref.csv"
    assert cli.main(["estimate", str(log), "-o", str(ref), "--no-progress"]) == 0
    assert out.read_bytes() == ref.read_bytes()
    rows = _rows(out)
    assert len(rows) == motion.n + 1
    damping = np.array([float(r[rows[0].index("damping")]) for r in rows[1:]])
    assert abs(np.median(damping[500:]) - 1.5) < 0.05  # the motion's damping of j2


def test_several_joints_by_name_and_index_reordered_names_and_sign(tmp_path, motion):
    msgs = [
        Msg(m.stamp_ns, m.name[::-1], m.position[::-1], m.velocity[::-1], m.effort[::-1])
        if k % 3 == 1  # (the first message, whose order INDEX refers to, is j1, j2)
        else m
        for k, m in enumerate(motion.msgs)
    ]
    bag = write_bag(tmp_path / "b", msgs)
    out = tmp_path / "out.csv"
    argv = ["estimate", str(bag), "--topic", "/joint_states", "--joint", "j2", "--joint", "0"]
    assert cli.main([*argv, "--torque-sign", "-1", "-o", str(out), "--no-progress"]) == 0
    rows = _rows(out)
    head = rows[0]
    assert head[:3] == ["t", "seq", "stamp_ns"] and "velocity_j2" in head and "damping_j1" in head
    assert head.index("velocity_j2") < head.index("velocity_j1")  # the order asked for
    for k in (0, 1, 3, 4):  # picked by name whatever the order in the message
        r = rows[k + 1]
        assert float(r[head.index("velocity_j1")]) == motion.msgs[k].velocity[0]
        assert float(r[head.index("torque_j2")]) == -motion.msgs[k].effort[1]
    # each joint's estimate is the one-joint CSV estimate of its numbers
    a = read_joint_states(str(bag), "/joint_states", ["j1"], -1.0)
    _csv_of(a, 0, tmp_path / "j1.csv")
    assert cli.main(["estimate", str(tmp_path / "j1.csv"), "-o", str(tmp_path / "r.csv")]) == 0
    ref = _rows(tmp_path / "r.csv")
    for c in ("damping", "torque_est", "w1", "damping_std", "updated"):
        assert [r[head.index(f"{c}_j1")] for r in rows[1:]] == [r[ref[0].index(c)] for r in ref[1:]]


def test_missing_topic_lists_the_topics_and_types(tmp_path, motion, capsys):
    bag = write_bag(
        tmp_path / "b", motion.msgs[:10], others=[Other("/battery", 1.0, 1_700_000_000_000_000_000)]
    )
    assert (
        cli.main(["estimate", str(bag), "--topic", "/joint_state", "-o", str(tmp_path / "o")]) == 2
    )
    err = capsys.readouterr().err
    assert "no topic /joint_state; its topics: /battery (std_msgs/msg/Float64, 1 messages), " in err
    assert "/joint_states (sensor_msgs/msg/JointState, 10 messages)" in err
    assert cli.main(["estimate", str(bag), "--topic", "/battery", "-o", str(tmp_path / "o")]) == 2
    assert "is std_msgs/msg/Float64, not sensor_msgs/msg/JointState" in capsys.readouterr().err
    assert cli.main(["estimate", str(bag), "-o", str(tmp_path / "o")]) == 2
    assert "name its JointState topic with --topic" in capsys.readouterr().err
    assert (
        cli.main(["estimate", str(bag), "--topic", "/joint_states", "--joint", "x", "-o", "o"]) == 2
    )
    assert "--joint x: no such joint" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_bad_messages_are_skipped_counted_and_named(tmp_path, motion, capsys):
    msgs = [Msg(m.stamp_ns, m.name, m.position, m.velocity, m.effort) for m in motion.msgs[:400]]
    msgs[5].effort = [1.0]
    msgs[6].velocity = []
    msgs[7].effort = [float("nan"), 0.0]
    msgs[8].stamp_ns = 0  # the log time instead
    msgs[8].log_time = 1_700_000_000_008_000_500
    bag = write_bag(
        tmp_path / "b", msgs, raw=[(1_800_000_000_000_000_000, b"\x00\x01\x00\x00\x01")]
    )
    out = tmp_path / "o.csv"
    assert cli.main(["estimate", str(bag), "--topic", "/joint_states", "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "skipped 4 of 401 messages" in err
    for why in (
        "effort: 1 values for 2 names",
        "velocity: missing (empty)",
        "effort: nan for joint 'j1'",
        "malformed CDR: truncated",
    ):
        assert why in err
    assert "1 messages have a zero header.stamp: their log time is used" in err
    rows = _rows(out)
    assert len(rows) == 401 - 4 + 1
    seqs = [int(r[1]) for r in rows[1:]]
    assert 5 not in seqs and 4 in seqs and 9 in seqs  # seq: the message's index
    assert rows[1 + seqs.index(8)][2] == "1700000000008000500"


def test_effort_nan_in_every_message_says_ros2_control(tmp_path, motion, capsys):
    msgs = [
        Msg(m.stamp_ns, m.name, m.position, m.velocity, [m.effort[0], float("nan")])
        for m in motion.msgs[:50]
    ]
    bag = write_bag(tmp_path / "b", msgs)
    assert (
        cli.main(["estimate", str(bag), "--topic", "/joint_states", "-o", str(tmp_path / "o")]) == 2
    )
    err = capsys.readouterr().err
    assert "effort is NaN in every message for joint 'j2': ros2_control publishes NaN" in err
    assert "--joint" in err
    assert (
        cli.main(
            [
                "estimate",
                str(bag),
                "--topic",
                "/joint_states",
                "--joint",
                "j1",
                "-o",
                str(tmp_path / "o"),
            ]
        )
        == 0
    )


def test_refuses_big_endian_payloads_clearly(tmp_path, capsys):
    from tests.ros_bags import JS, serialize, typestore

    ts = typestore()
    obj = ts.deserialize_cdr(serialize(ts, Msg(1, ["a"], [0.0], [1.0], [2.0])), JS)
    big = bytes(ts.serialize_cdr(obj, JS, little_endian=False))
    bag = write_bag(tmp_path / "b", [], raw=[(1, big), (2, big)])
    assert (
        cli.main(["estimate", str(bag), "--topic", "/joint_states", "-o", str(tmp_path / "o")]) == 2
    )
    assert "CDR encapsulation 0x0000 (plain CDR, big-endian); vdamp reads plain little-endian" in (
        capsys.readouterr().err
    )


def test_flags_for_bags_only_are_refused_elsewhere(tmp_path, capsys):
    log = tmp_path / "log.csv"
    log.write_text("t,velocity,torque\n0,1,1\n0.001,1,1\n")
    assert cli.main(["estimate", str(log), "--topic", "/x", "-o", str(tmp_path / "o")]) == 2
    assert "--topic: for ROS 2 bag input only" in capsys.readouterr().err
    assert not is_bag(str(log)) and not is_bag(str(tmp_path))


def test_mcap_with_cdr_channels_of_another_profile_is_named(tmp_path, motion, capsys):
    bag = write_bare_mcap(tmp_path / "other.mcap", motion.msgs[:20], profile="")
    assert is_bag(str(bag))  # by its cdr channels
    assert (
        cli.main(["estimate", str(bag), "--topic", "/joint_states", "-o", str(tmp_path / "o")]) == 2
    )
    assert "an MCAP file with CDR channels but profile ''" in capsys.readouterr().err
