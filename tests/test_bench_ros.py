"""``vdamp bench ros`` runs and prints its table (no assertion on the rates: they are figures)."""

from __future__ import annotations

import pytest

pytest.importorskip("rosbags")

from vdamp_dash import cli  # noqa: E402


def test_bench_ros_prints_a_row_per_decoder(capsys):
    assert cli.main(["bench", "ros", "--messages", "300", "--joints", "3", "--repeats", "1"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("vdamp bench ros: sensor_msgs/JointState with 3 joints, best of 1")
    rows = out[2:]
    assert [r.split("  ")[0] for r in rows] == [
        "rosbags deserialize_cdr, one by one",
        "vdamp decode_joint_state, one by one",
        "vdamp decode_joint_states, vectorised",
        "read_joint_states of a bag (MCAP zstd)",
    ]
    assert all(r.split()[-2] == "300" for r in rows)
