"""``vdamp play-csv``'s messages count rows and samples in words (``1 row``, ``2 rows``); the
rate of a single row is not made up. (Late rows depend on the machine: not asserted.)"""

from __future__ import annotations

import logging

import pytest

from vdamp_dash.cli import main


@pytest.fixture
def info_lines():
    lines: list[str] = []
    handler = logging.Handler(logging.INFO)
    handler.emit = lambda record: lines.append(record.getMessage())
    logger = logging.getLogger("vdamp.play-csv")
    logger.addHandler(handler)
    yield lines
    logger.removeHandler(handler)


def _play(path) -> int:
    argv = ["play-csv", str(path), "--device", "c9", "--no-multicast"]
    return main([*argv, "--listen", "tcp/127.0.0.1:0", "--speed", "10"])


def test_one_row(tmp_path, info_lines):
    path = tmp_path / "one.csv"
    path.write_text("t,velocity,torque\n0,0.5,0.1\n")
    assert _play(path) == 0
    assert f"{path}: 1 row (x10) as device c9" in info_lines, info_lines
    assert any(x.startswith("published 1 sample (0 rejected, ") for x in info_lines), info_lines


def test_two_rows(tmp_path, info_lines):
    path = tmp_path / "two.csv"
    path.write_text("t,velocity,torque\n0,0.5,0.1\n0.01,0.5,0.1\n")
    assert _play(path) == 0
    assert f"{path}: 2 rows, 0.0 s at about 100 Hz (x10) as device c9" in info_lines, info_lines
    assert any(x.startswith("published 2 samples (0 rejected, ") for x in info_lines), info_lines
