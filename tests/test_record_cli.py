"""``vdamp record``'s command line: flags that ``--repair`` does not use, and the progress line
on a terminal and in a log file."""

from __future__ import annotations

import io
import sys

import pytest

from tests.test_record_fixtures import session_messages, write_session
from vdamp_dash import cli


@pytest.mark.parametrize(
    ("flags", "named"),
    [
        (["--device", "rig1", "--duration", "5"], "--duration, --device: not used by --repair"),
        (["--folder", "x"], "--folder: not used by --repair"),
        (["--state-timeout", "2"], "--state-timeout: not used by --repair"),
        (["--connect", "tcp/127.0.0.1:7447", "--no-multicast"], "--connect, --no-multicast:"),
    ],
)
def test_repair_refuses_flags_it_does_not_use(tmp_path, capsys, flags, named):
    path = tmp_path / "s.mcap"
    write_session(path, session_messages(duration=1.5, record_from=0.5))
    out = tmp_path / "fixed.mcap"
    assert cli.main(["record", "--repair", str(path), "-o", str(out), *flags]) == 2
    err = capsys.readouterr().err
    assert err.startswith("vdamp: error: ") and named in err, err
    assert "it takes -o OUT and --quiet" in err and not out.exists()
    assert cli.main(["record", "--repair", str(path), "-o", str(out), "--quiet"]) == 0


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def _record(tmp_path, name: str) -> list[str]:
    argv = ["record", "-o", str(tmp_path / name), "--duration", "2.2", "--state-timeout", "0.05"]
    argv += ["--no-multicast", "--listen", "tcp/127.0.0.1:0"]
    assert cli.main(argv) == 0
    lines = sys.stderr.getvalue().split("\n")
    assert lines[0].startswith("vdamp: zenoh peer: listens on tcp/127.0.0.1:0;"), lines
    return lines[1:]  # after the line of every command on where it listens


def test_progress_is_one_line_per_update_in_a_log_file(tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    lines = _record(tmp_path, "a.mcap")
    assert "\r" not in "\n".join(lines)
    progress = [x for x in lines if x.startswith("a.mcap: ")]
    assert len(progress) >= 2 and all(x.endswith(" s") for x in progress), lines
    assert lines[0].startswith("recording to ") and lines[-2].startswith("wrote "), lines


def test_progress_is_rewritten_in_place_on_a_terminal(tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "stderr", _Terminal())
    lines = _record(tmp_path, "b.mcap")
    assert lines[0].startswith("recording to ") and lines[-2].startswith("wrote "), lines
    updates = lines[1].split("\r")
    assert len(lines) == 4 and updates[0] == "" and len(updates) >= 3, lines
    assert all(x.startswith("b.mcap: ") for x in updates[1:]), lines


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--state-timeout", "-1"], "--state-timeout -1.0: must be in [0, 60] seconds"),
        (["--state-timeout", "nan"], "--state-timeout nan: must be in [0, 60] seconds"),
        (["-o", ""], "-o: empty; name the MCAP file to write"),
        (["--folder", "{file}"], "--folder {file}: is a file, not a folder of recordings"),
        (["-o", "{folder}"], "-o {folder}: is a folder; -o names the file to write (--folder"),
        (["-o", "{file}"], "{file}: already exists; choose another file"),
    ],
)
def test_bad_recording_flags_are_refused_before_anything_starts(tmp_path, capsys, flags, message):
    file = tmp_path / "notes.txt"
    file.write_text("a file")
    names = {"file": file, "folder": tmp_path}
    argv = ["record", "--no-multicast", "--duration", "1", *(f.format(**names) for f in flags)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("vdamp: error: ") and message.format(**names) in err, err
    assert "recording to" not in err
