"""``vdamp replay``'s checks of its flags against the recording, before anything is published:
estimator flags, ``--device`` and ``--remap`` naming devices the file does not have."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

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


def _replay_process(rec: str, *flags: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "vdamp_dash.cli", "replay", rec, "--no-multicast"]
    cmd += ["--listen", "tcp/127.0.0.1:0", *flags]
    return subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)


def test_a_loop_counts_its_passes_and_estimates_no_end(rec):
    proc = _replay_process(rec, "--loop", "--speed", "4")
    seen = ""
    try:
        deadline = time.monotonic() + 120
        while "pass 3" not in seen and time.monotonic() < deadline:
            seen += proc.stderr.read(1)
    finally:
        proc.send_signal(signal.SIGINT)
        rest = proc.communicate(timeout=30)[1]
    bars = [b for b in (seen + rest).replace("\r", "\n").splitlines() if " s, pass " in b]
    assert "pass 3" in seen, seen + rest
    assert proc.returncode == 0, rest
    # 1.0 s of recording (from 0.5 s to 1.5 s), its bar starting again at each pass
    assert [int(b.split("pass ")[1].split()[0]) for b in bars] == sorted(
        int(b.split("pass ")[1].split()[0]) for b in bars
    )
    assert all("<" not in b.split("pass ")[1] for b in bars), bars  # no time remaining


def test_ctrl_c_while_the_command_loads_stops_without_a_traceback(rec, monkeypatch, capsys):
    # Ctrl-C arriving while `vdamp replay` imports its modules (viser, Zenoh: seconds on a busy
    # machine), the first thing main() does
    def interrupted(name):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli.importlib, "import_module", interrupted)
    assert cli.main(["replay", rec, *NO_NET]) == 130
    assert capsys.readouterr().err == ""
