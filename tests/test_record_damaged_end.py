"""A complete recording whose summary or footer is damaged is not described as cut short (the
message mixed two diagnoses); one that was cut in its summary still is."""

from __future__ import annotations

import os

import pytest

from tests.test_record_fixtures import session_messages, write_session
from vdamp_dash import mcap_io


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    path = tmp_path_factory.mktemp("ends") / "whole.mcap"
    write_session(path, session_messages(duration=1.5, record_from=0.5))
    return path


def _problem(path) -> str:
    with mcap_io.open_recording(path) as rec:
        assert rec.message_count > 0
        return rec.problem


def test_a_flipped_byte_in_the_summary(whole, tmp_path):
    data = bytearray(whole.read_bytes())
    data[len(data) - 200] ^= 0xFF
    path = tmp_path / "flipped.mcap"
    path.write_bytes(bytes(data))
    problem = _problem(path)
    assert problem.startswith("file is complete; all "), problem
    assert "its summary section is damaged (CRC mismatch); rebuilt it" in problem
    assert "cut short" not in problem


def test_a_damaged_footer_record(whole, tmp_path):
    data = bytearray(whole.read_bytes())
    data[len(data) - 8 - 29] = 0x00  # the footer's opcode (its record is 29 bytes)
    path = tmp_path / "footer.mcap"
    path.write_bytes(bytes(data))
    problem = _problem(path)
    assert problem.startswith("file is complete but its footer is damaged; all "), problem


def test_a_file_cut_in_its_summary_is_still_cut_short(whole, tmp_path):
    path = tmp_path / "cut.mcap"
    path.write_bytes(whole.read_bytes())
    os.truncate(path, os.path.getsize(path) - 30)
    assert _problem(path).startswith("file was cut short in its summary section; all ")
