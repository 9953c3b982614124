"""``vdamp report BAG``, ``vdamp identify BAG`` and ``vdamp replay BAG`` (over real Zenoh on
loopback) with ROS 2 bags written by rosbags."""

from __future__ import annotations

import csv
import threading
import time

import numpy as np
import pytest

pytest.importorskip("rosbags")

import zenoh  # noqa: E402

from tests.ros_bags import Motion, write_bag  # noqa: E402
from vdamp_dash import cli, wire  # noqa: E402
from vdamp_dash.ros.bag import read_joint_states  # noqa: E402
from vdamp_dash.ros.replay_bag import play  # noqa: E402
from vdamp_dash.zenoh_conf import free_tcp_endpoint, test_config  # noqa: E402


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    return write_bag(tmp_path_factory.mktemp("bags") / "b", Motion(n=2000).msgs)


def test_report_of_a_bag_has_the_trend_damping_of_each_joint(bag, tmp_path, capsys):
    out = tmp_path / "rep"
    argv = ["report", str(bag), "--topic", "/joint_states", "-o", str(out), "--no-progress"]
    assert cli.main(argv) == 0
    with open(out / "summary.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["joint"] for r in rows] == ["0", "1"]
    assert abs(float(rows[0]["overall_damping"]) - 3.0) < 0.01
    assert abs(float(rows[1]["overall_damping"]) - 1.5) < 0.01
    assert float(rows[0]["torque_nrmse_pct"]) < 1.0  # the estimate follows the torque
    assert (out / "joint_states_j1_fig9_damping.png").stat().st_size > 0
    assert "joints: 0 = j1, 1 = j2" in capsys.readouterr().err


def test_identify_of_a_bag_says_what_is_missing(bag, capsys):
    assert cli.main(["identify", str(bag), "--topic", "/joint_states"]) == 2
    assert "a JointState carries no normal force" in capsys.readouterr().err


def test_replay_needs_a_device_and_a_topic(bag, capsys):
    assert cli.main(["replay", str(bag), "--topic", "/joint_states"]) == 2
    assert "name the one device to publish its joints as with --device D" in capsys.readouterr().err
    assert cli.main(["replay", str(bag), "--device", "r"]) == 2
    assert "name its JointState topic with --topic" in capsys.readouterr().err


def test_replay_publishes_every_message_as_a_sample(bag):
    a = read_joint_states(str(bag), "/joint_states", ["j2", "j1"], torque_sign=-1.0)
    ep = free_tcp_endpoint()
    got: list[wire.SampleFields] = []
    done = threading.Event()

    def on_sample(s: zenoh.Sample) -> None:
        got.append(wire.read_sample(s.payload.to_bytes()))
        if len(got) == a.t.size:
            done.set()

    with zenoh.open(test_config(listen=ep)) as sub_session:
        with sub_session.declare_subscriber(wire.sample_key("bagdev"), on_sample):
            with zenoh.open(test_config(connect=ep)) as pub_session:
                counts = play(pub_session, a, "bagdev", speed=0)
                done.wait(30)
            time.sleep(0.1)
    assert counts["published"] == a.t.size and counts["rejected"] == 0
    assert len(got) == a.t.size
    seq0 = got[0].seq
    for k, s in enumerate(got):
        assert s.seq == seq0 + k
        assert s.stamp_ns == a.stamp_ns[k]
        assert list(s.velocity) == a.velocity[k].tolist()
        assert list(s.torque) == a.torque[k].tolist()
    effort_j1 = np.array([m.effort[0] for m in Motion(n=2000).msgs])  # the bag's j1 effort
    assert [s.torque[1] for s in got] == (-effort_j1).tolist()  # --torque-sign -1, by name
