"""Inputs that are not regular files (a pipe, a FIFO, a device) are refused before they are
opened, by every command that reads a file; ``vdamp estimate`` never writes over its input."""

from __future__ import annotations

import os
import threading

import pytest

from tests.test_record_fixtures import session_messages, write_session
from vdamp_dash import cli

COMMANDS = [
    ["estimate", "{}", "-o", "{}.csv"],
    ["report", "{}", "-o", "{}-out"],
    ["replay", "{}", "--no-multicast", "--listen", "tcp/127.0.0.1:0"],
    ["identify", "{}"],
    ["record", "--repair", "{}"],
    ["play-csv", "{}", "--device", "c1", "--no-multicast"],
]


@pytest.fixture
def fifo(tmp_path):
    path = str(tmp_path / "in.mcap")
    os.mkfifo(path)
    done = threading.Event()

    def unblock() -> None:  # a reader that opened it anyway would wait for ever: fail instead
        if not done.wait(20):
            with open(path, "wb"):
                pass

    threading.Thread(target=unblock, daemon=True).start()
    yield path
    done.set()


@pytest.mark.parametrize(
    "argv", COMMANDS, ids=[a[0] + ("-repair" if "--repair" in a else "") for a in COMMANDS]
)
def test_a_fifo_is_refused_before_it_is_opened(fifo, capsys, argv):
    assert cli.main([a.format(fifo) for a in argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"vdamp: error: {fifo}: is a pipe or a device, not a file"), err
    assert "save it to a file first" in err


def test_a_device_is_refused_too(capsys):
    assert cli.main(["estimate", "/dev/zero", "-o", os.devnull]) == 2  # it never ends
    assert "/dev/zero: is a pipe or a device" in capsys.readouterr().err


@pytest.fixture
def rec(tmp_path):
    path = tmp_path / "s.mcap"
    write_session(path, session_messages(duration=1.0, joints=1, seed=1, record_from=0.5))
    return str(path)


def test_estimate_never_writes_over_its_input(rec, tmp_path, capsys):
    before = open(rec, "rb").read()
    link = tmp_path / "link.mcap"
    os.symlink(rec, link)
    for out in (rec, str(link)):
        assert cli.main(["estimate", rec, "-o", out, "--no-progress"]) == 2
        err = capsys.readouterr().err
        assert f"-o {out}: is the input file; name another output" in err, err
    assert open(rec, "rb").read() == before
    assert cli.main(["estimate", rec, "-o", ""]) == 2
    assert "-o: empty; name the CSV file to write" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv",
    [
        ["estimate", "{rec}", "-o", "{file}/x.csv", "--no-progress"],
        ["estimate", "{csv}", "-o", "{file}/sub/x.csv", "--no-progress"],
        ["report", "{rec}", "-o", "{file}/figures"],
        ["record", "-o", "{file}/x.mcap", "--duration", "1", "--no-multicast"],
    ],
    ids=["estimate-mcap", "estimate-csv", "report", "record"],
)
def test_an_output_under_a_file_names_that_file(rec, tmp_path, capsys, argv):
    """An output path through a file instead of a folder says which file is in the way
    (it said 'Not a directory', and vdamp record 'File exists')."""
    file = tmp_path / "notes"
    file.write_text("not a folder")
    csv = tmp_path / "log.csv"
    csv.write_text("t,velocity,torque\n0,0.1,0.2\n0.001,0.2,0.3\n")
    args = [a.format(rec=rec, file=file, csv=csv) for a in argv]
    assert cli.main(args) != 0
    err = capsys.readouterr().err
    assert f"{file} is a file, not a folder" in err, err
    assert file.read_text() == "not a folder"
