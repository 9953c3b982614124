"""Every command that reads a damaged recording says what was lost and, as docs/recording.md
quotes it, the command that writes a fixed copy of that file."""

from __future__ import annotations

import pytest

from tests.test_record_fixtures import session_messages, write_session
from vdamp_dash import cli
from vdamp_dash.zenoh_conf import free_tcp_endpoint


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    folder = tmp_path_factory.mktemp("damaged") / "a folder"
    folder.mkdir()
    path = folder / "killed.mcap"
    write_session(path, session_messages(duration=2.0, record_from=0.5), finish=False)
    return path


def _argv(command: str, path, tmp_path) -> list[str]:
    if command == "estimate":
        return ["estimate", str(path), "-o", str(tmp_path / "e.csv"), "--no-progress"]
    if command == "report":
        return ["report", str(path), "-o", str(tmp_path / "r"), "--no-figures", "--no-progress"]
    if command == "identify":
        return ["identify", str(path), "--no-progress"]
    return ["replay", str(path), "--speed", "0", "--no-progress", "--no-multicast"] + [
        "--listen",
        free_tcp_endpoint(),
    ]


@pytest.mark.parametrize("command", ["estimate", "report", "identify", "replay"])
def test_a_damaged_recording_is_named_with_the_command_that_repairs_it(
    killed, tmp_path, capsys, command
):
    assert cli.main(_argv(command, killed, tmp_path)) == 0
    err = capsys.readouterr().err
    assert "killed.mcap: file was not closed properly (no summary)" in err, err
    assert f"(vdamp record --repair '{killed}' writes a fixed copy)" in err, err
