"""``vdamp replay``'s checks of its flags against the recording, before anything is published:
estimator flags, ``--device`` and ``--remap`` naming devices the file does not have."""

from __future__ import annotations

import pytest

from tests.test_record_fixtures import session_messages, write_session
from vdamp_dash import cli

NO_NET = ["--speed", "0", "--no-multicast", "--no-progress", "--listen", "tcp/127.0.0.1:0"]


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    path = tmp_path_factory.mktemp("replay_cli") / "s.mcap"
    write_session(path, session_messages(duration=1.5, joints=1, seed=1, record_from=0.5))
    return str(path)


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--lambda-min", "2"], "--lambda-min: must be in (0.0, 1.0], got 2.0"),
        (["--reestimate", "--lambda-min", "2"], "--lambda-min: must be in (0.0, 1.0], got 2.0"),
        (["--order", "0"], "--order: must be an integer >= 1, got 0"),
        (
            ["--lambda-min", "0.9"],
            "--lambda-min: estimator parameters apply to re-estimation only; add --reestimate",
        ),
        (["--order", "3", "--lambda-min", "0.9"], "--order, --lambda-min: estimator parameters"),
        (["--device", "nope"], "--device nope: no messages of it in s.mcap (devices with "),
        (["--device", "rig1", "--device", "nope"], "(devices with messages: rig1)"),
    ],
)
def test_refused_before_anything_is_published(rec, capsys, flags, message):
    assert cli.main(["replay", rec, *NO_NET, *flags]) == 2
    err = capsys.readouterr().err
    assert err.startswith("vdamp: error: ") and message in err, err
    assert "replayed" not in err


def test_remap_of_a_device_not_in_the_file_warns(rec, capsys):
    argv = ["replay", rec, *NO_NET, "--remap", "x=y", "--remap", "rig1=r2", "--kind", "status"]
    assert cli.main(argv) == 0
    err = capsys.readouterr().err
    assert "warning: --remap x=y: x names no device of s.mcap (its devices: rig1)" in err, err
    assert "--remap rig1=r2" not in err
