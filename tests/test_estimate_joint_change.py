"""``vdamp estimate REC.mcap`` of a device that restarted with another joint count: one CSV has
one set of columns, so the samples of the other count are left out, and it says so (they
were written without their extra joints, or dropped, silently)."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from vdamp_dash import cli, mcap_io, wire


@pytest.fixture(scope="module")
def restarted(tmp_path_factory):
    """300 samples of 2 joints, then the device restarts with 3 joints for 200 samples."""
    path = tmp_path_factory.mktemp("joints") / "restart.mcap"
    rng = np.random.default_rng(0)
    t0 = 1_765_000_000_000_000_000
    clock = [0.0]
    with open(path, "wb") as fh:
        w = mcap_io.RecordingWriter(fh, fsync=False, clock=lambda: clock[0])
        w.start({"format": mcap_io.SESSION_FORMAT})
        k = 0
        for joints, n, boot in ((2, 300, "first"), (3, 200, "second")):
            for seq in range(n):
                stamp = t0 + k * 1_000_000
                clock[0] = k / 1000
                v = rng.normal(size=joints)
                s = wire.Sample(
                    seq=seq, stamp_ns=stamp, position=np.zeros(joints), velocity=v,
                    torque=3 * v + 0.5 * np.sign(v), extra={"boot": boot},
                )  # fmt: skip
                w.write(wire.sample_key("arm"), s.to_json(), stamp + 100_000, stamp)
                k += 1
        w.finish()
    return str(path)


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.reader(fh))


def test_all_joints_keep_the_first_joint_count_and_say_what_is_left_out(
    restarted, tmp_path, capsys
):
    out = tmp_path / "all.csv"
    assert cli.main(["estimate", restarted, "-o", str(out), "--no-progress"]) == 0
    err = capsys.readouterr().err
    rows = _rows(out)
    assert "damping_1" in rows[0] and "damping_2" not in rows[0]
    assert len(rows) == 1 + 300
    assert (
        "warning: 200 samples of arm with 3 joints (it restarted with another joint count) "
        "are left out: not the columns' joint count; --joint J writes"
    ) in err, err


def test_one_joint_is_written_from_every_sample_that_has_it(restarted, tmp_path, capsys):
    out = tmp_path / "j1.csv"
    assert cli.main(["estimate", restarted, "-o", str(out), "--joint", "1", "--no-progress"]) == 0
    assert "left out" not in capsys.readouterr().err
    rows = _rows(out)
    assert len(rows) == 1 + 500 and "damping" in rows[0]
    seqs = [int(r[1]) for r in rows[1:]]
    assert seqs == list(range(300)) + list(range(200))  # the restart: seq from 0 again


def test_a_joint_only_later_samples_have_is_written_from_them(restarted, tmp_path, capsys):
    out = tmp_path / "j2.csv"
    assert cli.main(["estimate", restarted, "-o", str(out), "--joint", "2", "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "warning: 300 samples of arm with 2 joints" in err and "not joint 2" in err, err
    rows = _rows(out)
    assert len(rows) == 1 + 200 and [int(r[1]) for r in rows[1:]] == list(range(200))
    assert cli.main(["estimate", restarted, "-o", str(tmp_path / "j3.csv"), "--joint", "3"]) == 2
    assert "--joint 3: arm has joints 0 to 2" in capsys.readouterr().err
