"""A CSV log given where a recording is expected: each command says what to do with it in its
own words (``mcap_io`` only says that the file looks like CSV text)."""

from __future__ import annotations

import pytest

from vdamp_dash import cli, mcap_io
from vdamp_dash.replay import validate_upload

CSV = "t,velocity,torque,normal_force\n0,1,1,0\n0.001,1,1,0\n"


@pytest.fixture
def log(tmp_path):
    path = tmp_path / "log.mcap"  # a CSV under a recording's name
    path.write_text(CSV)
    return str(path)


@pytest.mark.parametrize(
    ("argv", "advice"),
    [
        (
            ["estimate", "{}", "-o", "{}.csv"],
            "vdamp estimate reads a file as a CSV log when its name does not end in .mcap",
        ),
        (["replay", "{}"], "vdamp replay plays MCAP recordings; vdamp play-csv FILE --device D"),
        (
            ["report", "{}", "-o", "{}-out"],
            "vdamp report reads MCAP recordings; vdamp estimate FILE.csv",
        ),
        (["identify", "{}"], "vdamp identify reads MCAP recordings only"),
    ],
)
def test_each_command_gives_its_own_advice(log, capsys, argv, advice):
    assert cli.main([a.format(log) for a in argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("vdamp: error: log.mcap: not an MCAP file"), err
    assert "it looks like CSV text ('t,velocity,torque,normal_force')" in err, err
    assert advice in err, err
    assert "on a CSV directly" not in err, err  # the reader's old advice, wrong for most


def test_the_reader_itself_gives_no_command_advice(log):
    with pytest.raises(mcap_io.RecordingError) as info:
        mcap_io.open_recording(log)
    assert info.value.looks_like_csv
    assert str(info.value).endswith("it looks like CSV text ('t,velocity,torque,normal_force'))")


def test_other_files_are_not_taken_for_csv(tmp_path):
    path = tmp_path / "notes.mcap"
    path.write_text("hello there\n")
    with pytest.raises(mcap_io.RecordingError) as info:
        mcap_io.open_recording(str(path))
    assert not info.value.looks_like_csv
    assert "it looks like text ('hello there')" in str(info.value)


def test_an_uploaded_csv_gets_the_dashboard_advice(tmp_path):
    with pytest.raises(ValueError) as info:
        validate_upload("log.mcap", CSV.encode(), folder=tmp_path)
    msg = str(info.value)
    assert "it looks like CSV text" in msg and "vdamp play-csv FILE --device D" in msg, msg
    assert "Record records it" in msg and "vdamp estimate" not in msg, msg
    assert list(tmp_path.iterdir()) == []  # nothing saved
