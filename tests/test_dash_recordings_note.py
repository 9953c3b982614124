"""Where the dashboard's recordings go, said at the start (``recordings_note``), and a
recordings "folder" that is a file refused before anything starts."""

from __future__ import annotations

import argparse

import pytest

from vdamp_dash import cli
from vdamp_dash.dashboard.app import recordings_note


def test_a_folder_not_made_yet_is_said_so(tmp_path):
    missing = tmp_path / "later"
    note = recordings_note(argparse.Namespace(recordings=str(missing)))
    assert note == f"recordings: {missing} (not made yet: the first recording or upload makes it)"
    missing.mkdir()
    assert recordings_note(argparse.Namespace(recordings=str(missing))) == f"recordings: {missing}"


def test_the_environment_variable_is_the_default(tmp_path, monkeypatch):
    monkeypatch.setenv("VDAMP_RECORDINGS", str(tmp_path))
    assert recordings_note(argparse.Namespace(recordings=None)) == f"recordings: {tmp_path}"


@pytest.mark.parametrize("how", ["flag", "env", "default"])
def test_a_file_is_refused_naming_where_it_came_from(tmp_path, monkeypatch, capsys, how):
    path = tmp_path / "notes.txt"
    path.write_text("not a folder")
    argv = ["dash", "--port", "0"]
    if how == "flag":
        argv += ["--recordings", str(path)]
        name = "--recordings"
    elif how == "env":
        monkeypatch.setenv("VDAMP_RECORDINGS", str(path))
        name = "$VDAMP_RECORDINGS"
    else:  # ./recordings, a file
        monkeypatch.delenv("VDAMP_RECORDINGS", raising=False)
        monkeypatch.chdir(tmp_path)
        path.rename(tmp_path / "recordings")
        path, name = "recordings", "the default folder"
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert f"vdamp: error: {name} {path}: is a file, not a folder of recordings" in err, err
