"""``vdamp report``'s output flag: ``-o`` names a folder."""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

from tests.test_record_fixtures import session_messages, write_session
from vdamp_dash import cli


def test_output_that_is_a_file_is_refused_saying_o_names_a_folder(tmp_path, capsys):
    path = tmp_path / "s.mcap"
    write_session(path, session_messages(duration=1.5, record_from=0.5))
    out = tmp_path / "log.csv"
    out.write_text("t,velocity,torque\n")
    assert cli.main(["report", str(path), "-o", str(out), "--no-progress", "--no-figures"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"vdamp: error: -o {out}: is a file; -o names the folder"), err
    assert out.read_text() == "t,velocity,torque\n"


def test_csv_export_counts_rows_in_words(tmp_path, capsys):
    path = tmp_path / "s.mcap"
    write_session(path, session_messages(duration=1.5, record_from=0.5))
    argv = ["report", str(path), "-o", str(tmp_path / "r"), "--no-figures", "--no-progress"]
    assert cli.main([*argv, "--csv", "reference"]) == 0
    err = capsys.readouterr().err
    assert "vdamp_rig1_reference.csv: 1 row\n" in err, err


def test_a_bad_estimator_flag_is_named_as_a_flag_like_everywhere(tmp_path, capsys):
    path = tmp_path / "s.mcap"
    write_session(path, session_messages(duration=1.5, record_from=0.5))
    for cmd, out in (("report", tmp_path / "r"), ("estimate", tmp_path / "e.csv")):
        argv = [cmd, str(path), "-o", str(out), "--no-progress", "--lambda-min", "1.5"]
        assert cli.main(argv + (["--no-figures"] if cmd == "report" else [])) == 2
        err = capsys.readouterr().err
        assert err == "vdamp: error: --lambda-min: must be in (0.0, 1.0], got 1.5\n", (cmd, err)


def test_joint_applies_to_every_device_that_has_it(tmp_path, capsys):
    import types

    a = session_messages(duration=1.0, joints=1, seed=1, device="rig1", record_from=0.5)
    b = session_messages(duration=1.0, joints=2, seed=2, device="rig2", record_from=0.5)
    both = types.SimpleNamespace(
        messages=sorted(a.messages + b.messages, key=lambda m: m[2]), snapshot=None
    )
    path = tmp_path / "two.mcap"
    write_session(path, both)
    argv = ["report", str(path), "-o", str(tmp_path / "r"), "--no-figures", "--no-progress"]
    assert cli.main([*argv, "--joint", "1"]) == 0
    out = capsys.readouterr().out
    assert "| rig2 | 1 |" in out and "| rig1 |" not in out, out  # rig1 has no joint 1
    assert cli.main([*argv, "--joint", "0", "--joint", "5"]) == 0
    err = capsys.readouterr().err
    assert "warning: --joint 5: no device has it (rig1 joints 0 to 0, rig2 joints 0 to 1)" in err
    assert cli.main([*argv, "--joint", "5"]) == 2
    assert "vdamp: error: --joint 5: no device has it" in capsys.readouterr().err


def _limited_report(argv: list[str], limit: int, cwd) -> subprocess.CompletedProcess:
    """``vdamp report`` in a process whose files may grow to ``limit`` bytes only: a real write
    error (EFBIG) part-way through a file, as on a full disk."""

    def apply() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])}
    return subprocess.run(
        [sys.executable, "-m", "vdamp_dash.cli", "report", *argv],
        preexec_fn=apply,
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        timeout=300,
    )


def test_a_report_that_fails_part_way_keeps_the_files_of_the_last_one(tmp_path):
    path = tmp_path / "s.mcap"
    write_session(path, session_messages(duration=1.5, record_from=0.5))
    out = tmp_path / "r"
    argv = [str(path), "-o", str(out), "--device", "rig1", "--no-progress"]
    assert cli.main(["report", *argv, "--csv", "sample"]) == 0
    before = {f.name: f.read_bytes() for f in out.iterdir()}
    export, figure = out / "vdamp_rig1_sample.csv", out / "rig1_j0_fig5_torque_velocity.png"
    assert len(before[export.name]) > 20_000 and len(before[figure.name]) > 20_000

    p = _limited_report([*argv, "--csv", "sample", "--no-figures"], 10_000, tmp_path)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert p.stderr.strip().endswith(f"cannot write {export}: File too large"), p.stderr
    p = _limited_report(argv, 10_000, tmp_path)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert f"cannot write {out}/rig1_j0_fig" in p.stderr, p.stderr

    assert {f.name: f.read_bytes() for f in out.iterdir()} == before  # nothing lost, no parts
