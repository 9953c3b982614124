"""``vdamp replay``'s checks of its flags against the recording, before anything is published:
estimator flags, ``--device`` and ``--remap`` naming devices the file does not have."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
import types

import pytest

from tests.test_record_fixtures import session_messages, write_session
from vdamp_dash import cli, replay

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
        (
            ["--reestimate", "--kind", "sample", "--kind", "estimate"],
            "--reestimate: --kind sample --kind estimate publishes no re-estimates; add --kind "
            "reestimate",
        ),
    ],
)
def test_refused_before_anything_is_published(rec, capsys, flags, message):
    assert cli.main(["replay", rec, *NO_NET, *flags]) == 2
    err = capsys.readouterr().err
    assert err.startswith("vdamp: error: ") and message in err, err
    assert "replayed" not in err


@pytest.fixture(scope="module")
def two(tmp_path_factory):
    path = tmp_path_factory.mktemp("replay_cli2") / "two.mcap"
    a = session_messages(duration=1.0, joints=1, seed=1, device="rig1", record_from=0.5)
    b = session_messages(duration=1.0, joints=2, seed=2, device="rig2", record_from=0.5)
    both = types.SimpleNamespace(messages=sorted(a.messages + b.messages, key=lambda m: m[2]))
    both.snapshot = None
    write_session(path, both)
    return str(path)


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--remap", "rig1=x", "--remap", "rig2=x"], "rig1 is remapped to x already; two devices"),
        (["--remap", "rig1=rig2"], "--remap rig1=rig2: rig2 is a device of two.mcap too"),
        (["--start", "inf"], "--start inf: must be in [0, 1e+09] seconds"),
        (["--end", "1e300"], "--end 1e+300: must be in [0, 1e+09] seconds"),
    ],
)
def test_a_remap_that_would_mix_two_devices_is_refused(two, capsys, flags, message):
    assert cli.main(["replay", two, *NO_NET, *flags]) == 2
    err = capsys.readouterr().err
    assert err.startswith("vdamp: error: ") and message in err, err


@pytest.mark.parametrize(
    "flags",
    [
        ["--remap", "rig1=rig2", "--remap", "rig2=rig1"],  # a swap
        ["--remap", "rig1=rig2", "--device", "rig1"],  # rig2 not replayed
        ["--remap", "rig1=x", "--remap", "rig2=x", "--device", "rig1"],
        ["--remap", "gone=x", "--remap", "rig1=x"],  # gone: not in the file (a warning)
    ],
)
def test_remaps_that_keep_devices_apart_are_taken(two, capsys, flags):
    assert cli.main(["replay", two, *NO_NET, *flags, "--kind", "status"]) == 0, capsys.readouterr()


@pytest.mark.parametrize("end", ["0", "1e-10"])
def test_an_end_at_the_start_is_refused_without_a_traceback(rec, capsys, end):
    assert cli.main(["replay", rec, *NO_NET, "--end", end]) == 2
    err = capsys.readouterr().err
    assert err == f"vdamp: error: --end {float(end)}: must be after the start of the recording\n"
    assert cli.main(["replay", rec, *NO_NET, "--start", "0.5", "--end", "0.5000000001"]) == 2
    assert "--end 0.5000000001: must be after --start 0.5" in capsys.readouterr().err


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


def test_a_replay_from_a_start_reckons_its_time_remaining_from_what_it_played(capsys):
    # --start 30 --end 40: 5 s after the start the replay is at 35 s, so 5 s remain; counted from
    # 0 s, as the bar did, the first 30 s looked played in no time and it said 1 s remained
    bar = replay.progress_bar(30.0, 40.0, loop=False)
    bar.start_t = bar._time() - 5.0
    bar.n = 35.0
    assert "35.0/40.0 s [00:05<00:05]" in str(bar), str(bar)
    bar.close()
    loop = replay.progress_bar(30.0, 40.0, loop=True)
    assert "30.0/40.0 s, pass 1 [00:00]" in str(loop), str(loop)
    loop.close()
