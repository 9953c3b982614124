"""What docs/recording.md says of times and of a killed recorder's file is what the code does."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from tests.test_record_fixtures import session_messages, write_session
from vdamp_dash import cli, mcap_io, wire

DOC = (Path(__file__).parents[1] / "docs" / "recording.md").read_text()


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    path = tmp_path_factory.mktemp("docs_rec") / "s.mcap"
    write_session(path, session_messages(duration=3.0, record_from=0.5, seed=4))
    return path


def test_estimate_t_is_the_receive_time_from_the_first_message(rec, tmp_path):
    assert "`t` (the receive time, s from the first message in\nthe file)" in DOC
    out = tmp_path / "e.csv"
    assert cli.main(["estimate", str(rec), "-o", str(out), "--no-progress"]) == 0
    with open(out, newline="") as fh:
        rows = list(csv.DictReader(fh))
    with mcap_io.open_recording(rec) as r:
        first = min(m.log_time for m in r.messages(None))
        by_seq = {
            wire.decode_message(m.topic, m.data)[2].seq: m.log_time
            for m in r.messages([wire.sample_key("rig1")])
        }
    assert first == r.start_ns
    for row in rows[:: max(1, len(rows) // 50)]:
        assert float(row["t"]) == pytest.approx((by_seq[int(row["seq"])] - first) / 1e9, abs=1e-9)


def test_the_killed_recorder_message_quoted_is_the_real_one(rec, tmp_path):
    data = rec.read_bytes()
    with mcap_io.open_recording(rec) as r:
        third = r.chunks[2].offset
    cut = tmp_path / "killed.mcap"
    cut.write_bytes(data[:third])  # what a kill leaves: the chunks written, nothing after
    with mcap_io.open_recording(cut) as r:
        problem = r.problem
    quoted = (
        "; anything received in the last ~0.5 s before it stopped was lost (vdamp record\n--repair"
    )
    assert quoted in DOC
    assert problem.endswith(quoted.split(" (vdamp")[0].replace("\n", " ")), problem
    assert "the last 0.4 s were lost`" in DOC  # the other wording, for a file cut in a chunk
