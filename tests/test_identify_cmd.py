"""``vdamp identify``'s flags and messages: levels without samples, out-of-range values, a CSV
given instead of a recording."""

from __future__ import annotations

import pytest

from tests.test_report import constant_force_recording
from vdamp_dash import cli


@pytest.fixture(scope="module")
def ident(tmp_path_factory):
    path = tmp_path_factory.mktemp("identify") / "ident.mcap"
    constant_force_recording(path)  # 0, 55 and 135 N, 0.8 s each
    return str(path)


def test_a_given_level_without_samples_is_named_with_the_levels_found(ident, capsys):
    assert cli.main(["identify", ident, "--no-progress", "--level", "500", "--level", "55"]) == 0
    out = capsys.readouterr().out
    assert "|     55.0 |       800 |" in out
    note = out.strip().splitlines()[-1]
    assert note.startswith("(--level 500 holds too few samples for Table II: 0 within"), note
    assert "the force levels of the recording: 0, 55, 135 N" in note
    assert "give levels with --level" not in out


def test_no_level_found_names_min_share(ident, capsys):
    assert cli.main(["identify", ident, "--no-progress", "--min-share", "0.9"]) == 0
    note = capsys.readouterr().out.strip().splitlines()[-1]
    assert "--min-share 0.9" in note and "give levels with --level" in note, note


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--min-share", "2"], "--min-share 2.0: must be in [0, 1]"),
        (["--min-share", "-0.1"], "--min-share -0.1: must be in [0, 1]"),
        (["--start", "5", "--end", "2"], "--end 2.0: must be after --start 5.0"),
        (["--start", "-1"], "--start -1.0: must be >= 0 seconds"),
        (["--level", "nan"], "--level nan: must be a finite force"),
        (["--start", "5"], "--start/--end: no samples of rig1 from 5 s"),
    ],
)
def test_bad_values_are_refused_naming_the_flag(ident, capsys, flags, message):
    assert cli.main(["identify", ident, "--no-progress", *flags]) == 2
    err = capsys.readouterr().err
    assert err.startswith("vdamp: error: ") and message in err, err


def test_a_csv_log_gets_advice_that_identifies_friction(tmp_path, capsys):
    path = tmp_path / "log.csv"
    path.write_text("t,velocity,torque,normal_force\n0,1,1,0\n0.001,1,1,0\n")
    assert cli.main(["identify", str(path)]) == 2
    err = capsys.readouterr().err
    assert "looks like CSV text" in err and "vdamp estimate" not in err, err
    assert "vdamp play-csv" in err and "estimator.identify_friction" in err, err


def test_levels_found_within_the_tolerance_of_each_other_are_one():
    """A force that settles around 2.5 N rounds to the levels 0 and 5, whose samples within
    --tolerance 5 N count for both: the level with more samples stands for them (Table II had
    both, the samples of one counted twice)."""
    import numpy as np

    from vdamp_dash.identify_cmd import constant_levels

    force = np.concatenate([np.full(600, 2.0), np.full(400, 3.0), np.full(1000, 100.0)])
    assert constant_levels(force, 5.0, 0.05) == [0.0, 100.0]
    assert constant_levels(np.array([0.0, 0.1, 7.0, 7.1, 20.0, 20.0]), 5.0, 0.0) == [
        0.0,
        20.0,
    ]


def _restarted_recording(path, second=(0.2, 0.004, 0.3, 0.02)):
    """rig1 with one joint for 2.4 s, then restarted with two: joint 1 with friction ``second``
    (eq. 23 exactly, at 0, 55 and 135 N, 0.8 s each, as constant_force_recording)."""
    import numpy as np

    from tests.test_record_fixtures import T0
    from vdamp_dash import mcap_io, wire

    def tau(params, force, v):
        C_p, C_a, mu_p, mu_a = params
        return (C_p + C_a * force) * v + (mu_p + mu_a * force) * np.sign(v)

    first = (0.0969, 0.003253, 0.4218, 0.01416)
    t = [0.0]
    with open(path, "wb") as fh:
        w = mcap_io.RecordingWriter(fh, fsync=False, clock=lambda: t[0])
        w.start({})
        k = 0
        for joints in (1, 2):
            for force in (0.0, 55.0, 135.0):
                for i in range(800):
                    v = 1.5 * np.sin(2 * np.pi * i / 400) + 0.01
                    torques = [tau(first, force, v), tau(second, force, v)][:joints]
                    s = wire.Sample(
                        seq=k if joints == 1 else k - 2400,
                        stamp_ns=T0 + k * 10**6,
                        position=[0.0] * joints,
                        velocity=[v] * joints,
                        torque=torques,
                        normal_force=[force] * joints,
                    )
                    t[0] = k / 1000
                    w.write(wire.sample_key("rig1"), s.to_json(), T0 + k * 10**6)
                    k += 1
        w.finish()


def test_a_device_restarted_with_another_joint_count_is_identified_in_the_part_asked(
    tmp_path, capsys
):
    path = tmp_path / "restarted.mcap"
    _restarted_recording(path)
    base = ["identify", str(path), "--no-progress"]
    assert cli.main([*base, "--joint", "1"]) == 2
    err = capsys.readouterr().err
    assert "vdamp: error: --joint 1: rig1 has joints 0 to 0 in restarted.mcap, and 2,400" in err
    assert "--start/--end select the part to identify" in err, err

    assert cli.main([*base, "--start", "2.4", "--joint", "1"]) == 0
    captured = capsys.readouterr()
    assert "another joint count" not in captured.err, captured.err  # that part has one shape
    out = captured.out
    assert "Friction model (eq. 23) of rig1 joint 1: 2,400 samples" in out, out
    table = {
        line.split("|")[1].strip(): float(line.split("|")[2])
        for line in out.splitlines()
        if line.startswith("| ") and line.split("|")[1].strip() in ("C_p", "C_a", "mu_p", "mu_a")
    }
    assert table == pytest.approx({"C_p": 0.2, "C_a": 0.004, "mu_p": 0.3, "mu_a": 0.02}, rel=1e-5)

    assert cli.main([*base, "--start", "100"]) == 2
    err = capsys.readouterr().err
    assert "(its samples: 0.0 to 4.8 s after the recording's start)" in err, err
