"""Recording to MCAP: the writer, the reader, the Recorder over real Zenoh, crash safety, full disks.

Files are checked with the ``mcap`` package's own readers (``make_reader``, and the sequential
``NonSeekingReader`` for files without a summary) as well as with :mod:`vdamp_dash.mcap_io`.
"""

from __future__ import annotations

import errno
import io
import json
import os
import signal
import struct
import subprocess
import sys
import threading
import time

import pytest
import zenoh
from mcap.reader import NonSeekingReader, make_reader

from tests.conftest import wait_until
from tests.test_record_fixtures import T0, session_messages, write_session
from vdamp_dash import cli, mcap_io, wire
from vdamp_dash.recorder import Recorder, RecorderError, file_name, recordings_folder
from vdamp_dash.zenoh_conf import free_tcp_endpoint, test_config

# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------


def sample(seq: int, joints: int = 1, stamp: int | None = None) -> wire.Sample:
    return wire.Sample(
        seq=seq,
        stamp_ns=T0 + seq * 1_000_000 if stamp is None else stamp,
        position=[0.001 * seq] * joints,
        velocity=[0.5 + 1e-3 * seq] * joints,
        torque=[-1.25 - 1e-3 * seq] * joints,
    )


def standard_messages(path) -> list[tuple[str, bytes, int, int]]:
    """(topic, data, log_time, publish_time) by the mcap package's reader, in file order."""
    with open(path, "rb") as f:
        return [
            (ch.topic, m.data, m.log_time, m.publish_time)
            for _, ch, m in make_reader(f).iter_messages(log_time_order=False)
        ]


def stream_messages(path) -> tuple[list[tuple[str, bytes, int]], str | None]:
    """What mcap's sequential reader gets from a file that may end early, and how it ended."""
    out, ended = [], None
    with open(path, "rb") as f:
        try:
            for _, ch, m in NonSeekingReader(f).iter_messages(log_time_order=False):
                out.append((ch.topic, m.data, m.log_time))
        except Exception as exc:  # the standard reader stops where the file was cut
            ended = type(exc).__name__
    return out, ended


@pytest.fixture(scope="module")
def session_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "session.mcap"
    s = session_messages(duration=2.0, joints=2, record_from=0.5)
    write_session(path, s)
    return path, s


@pytest.fixture
def peers():
    """Two zenoh sessions on loopback, multicast off: (publisher side, recorder side)."""
    ep = free_tcp_endpoint()
    with zenoh.open(test_config(listen=ep)) as a, zenoh.open(test_config(connect=ep)) as b:
        time.sleep(0.3)
        yield a, b


# --------------------------------------------------------------------------------------------
# Writer and reader
# --------------------------------------------------------------------------------------------


def test_a_written_file_reads_back_with_the_standard_reader(session_file):
    path, s = session_file
    want = [(t, d, lt) for t, d, lt in s.messages]
    got = standard_messages(path)
    assert [(t, d, lt) for t, d, lt, _ in got] == want
    with mcap_io.open_recording(path) as rec:
        mine = [(m.topic, m.data, m.log_time, m.publish_time) for m in rec.messages()]
        assert rec.intact and rec.problem is None
        assert rec.message_count == len(want)
        assert rec.devices == ["rig1"]
    assert mine == got


def test_channels_schemas_and_publish_times(session_file):
    path, s = session_file
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == len(s.messages)
        for ch in summary.channels.values():
            device, kind = wire.parse_key(ch.topic)
            schema = summary.schemas[ch.schema_id]
            assert ch.message_encoding == "json"
            assert schema.encoding == "jsonschema"
            assert schema.name == wire.SCHEMA_NAMES[kind]
            assert schema.data == wire.schema_bytes(kind)
            assert ch.metadata == {"device": device, "kind": kind}
        f.seek(0)
        for _, _ch, m in make_reader(f).iter_messages():
            obj = json.loads(m.data)
            if "stamp_ns" in obj:
                assert m.publish_time == obj["stamp_ns"]
            else:
                assert m.publish_time == m.log_time
        f.seek(0)
        meta = {r.name: r.metadata for r in make_reader(f).iter_metadata()}
    assert json.loads(meta[mcap_io.SESSION_METADATA]["estimator_state.rig1"]) == s.snapshot
    assert json.loads(meta[mcap_io.SESSION_END_METADATA]["end_time_ns"]) > 0


def test_chunks_are_closed_every_half_second_of_clock():
    t = [0.0]
    buf = io.BytesIO()
    w = mcap_io.RecordingWriter(buf, clock=lambda: t[0], fsync=False)
    w.start({})
    for k in range(3000):  # 3 s at 1 kHz of a tiny message: far below the size limit
        t[0] = k / 1000
        w.write("vdamp/d/sample", sample(k).to_json(), T0 + k * 1_000_000)
    w.finish()
    buf.seek(0)
    summary = make_reader(buf).get_summary()
    spans = [(c.message_end_time - c.message_start_time) / 1e9 for c in summary.chunk_indexes]
    assert len(spans) == 6
    assert max(spans) <= 0.5


def test_tick_closes_a_chunk_when_no_message_comes():
    t = [0.0]
    buf = io.BytesIO()
    w = mcap_io.RecordingWriter(buf, clock=lambda: t[0], fsync=False)
    w.start({})
    w.write("vdamp/d/sample", sample(0).to_json(), T0)
    size = len(buf.getvalue())
    assert w.pending == 1 and w.due_in() == pytest.approx(0.5)
    t[0] = 0.6
    w.tick()
    assert w.pending == 0 and len(buf.getvalue()) > size
    with _bytes_file(buf.getvalue()) as rec:
        assert rec.message_count == 1
        assert "not closed properly" in rec.problem


class _bytes_file:  # open_recording on bytes, through a temporary file
    def __init__(self, data: bytes) -> None:
        import tempfile

        fd, self.path = tempfile.mkstemp(suffix=".mcap")
        os.write(fd, data)
        os.close(fd)

    def __enter__(self):
        self.rec = mcap_io.open_recording(self.path)
        return self.rec

    def __exit__(self, *exc):
        self.rec.close()
        os.unlink(self.path)


def test_finish_writes_the_summary_exactly_once():
    buf = io.BytesIO()
    w = mcap_io.RecordingWriter(buf, fsync=False)
    w.start({})
    w.write("vdamp/d/sample", sample(0).to_json(), T0)
    w.finish()
    size = len(buf.getvalue())
    w.finish()
    assert len(buf.getvalue()) == size and w.finished
    assert buf.getvalue().endswith(mcap_io.MAGIC)


def test_stamp_of_reads_only_plain_integers():
    assert mcap_io.stamp_of(b'{"v":1,"seq":3,"stamp_ns":12345,"x":1}') == 12345
    assert mcap_io.stamp_of(b'{"stamp_ns" : 7}') == 7
    assert mcap_io.stamp_of(b'{"stamp_ns":1.5e9}') is None
    assert mcap_io.stamp_of(b'{"stamp_ns":"12"}') is None
    assert mcap_io.stamp_of(b'{"seq":1}') is None
    assert mcap_io.stamp_of(b'{"stamp_ns":' + b"9" * 25 + b"}") is None


def test_file_names_and_folder(monkeypatch, tmp_path):
    ns = 1_797_218_100_000_000_000  # 2026-12-14T03:15:00Z
    assert file_name(ns, ["rig1"]) == "20261214T031500Z_rig1.mcap"
    assert file_name(ns, []) == "20261214T031500Z_all.mcap"
    assert file_name(ns, ["b", "a", "c", "d", "e"]) == "20261214T031500Z_a+b+c+2.mcap"
    monkeypatch.delenv("VDAMP_RECORDINGS", raising=False)
    assert recordings_folder() == "recordings"
    monkeypatch.setenv("VDAMP_RECORDINGS", str(tmp_path))
    assert recordings_folder() == str(tmp_path)
    assert recordings_folder("x") == "x"


# --------------------------------------------------------------------------------------------
# Damaged files
# --------------------------------------------------------------------------------------------


def test_truncated_files_read_up_to_the_cut_with_a_clear_word(session_file, tmp_path):
    path, s = session_file
    data = path.read_bytes()
    n = len(s.messages)
    for frac in (0.0005, 0.003, 0.2, 0.5, 0.77, 0.999, 0.99999):
        cut = max(1, int(len(data) * frac))
        p = tmp_path / f"cut{cut}.mcap"
        p.write_bytes(data[:cut])
        try:
            rec = mcap_io.open_recording(p)
        except mcap_io.RecordingError as exc:
            assert "nothing could be recovered" in str(exc) or "cut before" in str(exc)
            continue
        with rec, mcap_io.open_recording(p, verify=False) as quick:
            assert quick.counts == rec.counts and quick.end_ns == rec.end_ns  # a listing's look
            msgs = list(rec.messages())
            assert len(msgs) == rec.message_count <= n
            assert [(m.topic, m.data) for m in msgs] == [
                (t, d) for t, d, _ in s.messages[: len(msgs)]
            ]
            assert rec.problem
            if rec.message_count < n:
                assert "not closed properly" in rec.problem
                if rec.message_count:
                    assert f"read {rec.message_count:,} messages" in rec.problem
        std, _ = stream_messages(p)
        assert [(t, d) for t, d, _ in std] == [(m.topic, m.data) for m in msgs][: len(std)]


def test_flipped_bytes_never_raise_anything_but_a_recording_error(session_file, tmp_path):
    import random

    path, s = session_file
    data = bytearray(path.read_bytes())
    rnd = random.Random(5)
    good = {(t, d) for t, d, _ in s.messages}
    for trial in range(25):
        bad = bytearray(data)
        for _ in range(rnd.choice((1, 3, 20))):
            bad[rnd.randrange(len(bad))] ^= 1 << rnd.randrange(8)
        p = tmp_path / f"flip{trial}.mcap"
        p.write_bytes(bytes(bad))
        try:
            with mcap_io.open_recording(p) as rec:
                msgs = list(rec.messages())
        except mcap_io.RecordingError as exc:
            assert str(exc).startswith(p.name)
            continue
        # what is read is what was recorded (CRCs catch damaged chunks), or named a problem
        wrong = [m for m in msgs if (m.topic, m.data) not in good]
        assert not wrong or rec.problem


def test_a_damaged_chunk_is_skipped_and_named(session_file, tmp_path):
    path, s = session_file
    with mcap_io.open_recording(path) as rec:
        chunk = rec.chunks[2]
        lost = sum(chunk.counts.values())
    data = bytearray(path.read_bytes())
    data[chunk.data_offset + chunk.data_length // 2] ^= 0xFF
    p = tmp_path / "damaged.mcap"
    p.write_bytes(bytes(data))
    with mcap_io.open_recording(p) as rec:
        assert rec.message_count == len(s.messages) - lost
        assert "1 damaged chunk" in rec.problem and f"{lost:,} messages" in rec.problem
        assert len(list(rec.messages())) == rec.message_count


def test_chunks_read_ahead_are_the_chunks_read_one_by_one(session_file, tmp_path):
    path, _ = session_file
    with mcap_io.open_recording(path) as rec:
        chunks = list(rec.readable_chunks())
        ahead = [(c, rec.chunk_messages(c, data)) for c, data in rec.chunks_ahead(chunks)]
        assert [c for c, _ in ahead] == chunks and len(chunks) > 3
        assert [m for _, m in ahead] == [rec.chunk_messages(c) for c in chunks]
        assert list(rec.chunks_ahead([])) == []
        chunk = rec.chunks[2]
    # a damaged chunk raises when it is reached, after the ones before it
    data = bytearray(path.read_bytes())
    data[chunk.data_offset + chunk.data_length // 2] ^= 0xFF
    p = tmp_path / "damaged.mcap"
    p.write_bytes(bytes(data))
    with mcap_io.open_recording(p) as rec:
        got = []
        with pytest.raises(mcap_io.RecordingError, match="chunk at byte"):
            for c, _ in rec.chunks_ahead(rec.chunks):
                got.append(c)
        assert got == rec.chunks[:2]


@pytest.fixture(scope="module")
def long_session_file(tmp_path_factory):
    """The tester's recording: 6,004 messages in six zstd chunks of about 1,000 messages."""
    path = tmp_path_factory.mktemp("rec") / "long.mcap"
    s = session_messages(duration=3.0, record_from=0.0)
    write_session(path, s)
    return path, s


def first_full_chunk(path) -> mcap_io.ChunkInfo:
    with mcap_io.open_recording(path) as rec:
        assert rec.intact and len(rec.chunks) > 3
        return next(c for c in rec.chunks if sum(c.counts.values()) > 100)


def repaired(path, out, capsys) -> tuple[str, dict[str, str], list]:
    """``vdamp record --repair``: what it printed, its vdamp.repair metadata, and the messages
    of the copy as the mcap package reads them."""
    assert cli.main(["record", "--repair", str(path), "-o", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    with open(out, "rb") as f:
        meta = [m for m in make_reader(f).iter_metadata() if m.name == mcap_io.REPAIR_METADATA]
    assert len(meta) == 1
    return err, dict(meta[0].metadata), standard_messages(out)


@pytest.mark.parametrize("damage", ["opcode", "length"])
def test_a_chunk_whose_record_is_damaged_is_read_by_the_summary_index(
    long_session_file, tmp_path, capsys, damage
):
    path, s = long_session_file
    chunk = first_full_chunk(path)
    data = bytearray(path.read_bytes())
    if damage == "opcode":
        assert data[chunk.offset] == 0x06
        data[chunk.offset] = 0xF9  # a private record's opcode: a reader skips it by its length
    else:
        data[chunk.offset + 1] ^= 0x10  # the record's length no longer matches the index
    p = tmp_path / f"{damage}.mcap"
    p.write_bytes(bytes(data))
    want = [(t, d) for t, d, _ in s.messages]
    assert len(want) == 6004
    for verify in (True, False):
        with mcap_io.open_recording(p, verify=verify) as rec:
            assert rec.message_count == 6004
            assert rec.counts["vdamp/rig1/sample"] == 3000
            assert [(m.topic, m.data) for m in rec.messages()] == want
            assert not rec.intact
            assert "chunk index" in rec.problem and f"byte {chunk.offset:,}" in rec.problem
            assert f"{sum(chunk.counts.values()):,} messages recovered" in rec.problem
    err, meta, got = repaired(p, tmp_path / "fixed.mcap", capsys)
    assert "nothing was wrong" not in err and "6,004 messages" in err
    assert meta["messages"] == "6004" and "chunk index" in meta["problem"]
    assert [(t, d) for t, d, _, _ in got] == want
    with mcap_io.open_recording(tmp_path / "fixed.mcap") as fixed:
        assert fixed.intact and fixed.message_count == 6004


def test_a_damaged_chunk_whose_record_is_damaged_too_is_named_with_what_was_lost(
    long_session_file, tmp_path, capsys
):
    path, s = long_session_file
    chunk = first_full_chunk(path)
    lost = sum(chunk.counts.values())
    data = bytearray(path.read_bytes())
    data[chunk.offset] = 0xF9
    data[chunk.data_offset + chunk.data_length // 2] ^= 0xFF
    p = tmp_path / "both.mcap"
    p.write_bytes(bytes(data))
    with mcap_io.open_recording(path) as rec:
        t0 = rec.start_ns  # of the undamaged file
    with mcap_io.open_recording(p) as rec:
        assert rec.message_count == 6004 - lost
        assert f"1 damaged chunk(s) ({lost:,} messages) skipped" in rec.problem
        span = f"t={(chunk.start_ns - t0) / 1e9:.1f}-{(chunk.end_ns - t0) / 1e9:.1f} s"
        assert span in rec.problem and "opcode 0xf9" in rec.problem
        read = [(m.topic, m.data) for m in rec.messages()]
    err, meta, got = repaired(p, tmp_path / "fixed.mcap", capsys)
    assert "nothing was wrong" not in err and f"{6004 - lost:,} messages" in err
    assert meta["messages"] == str(6004 - lost) and "damaged chunk" in meta["problem"]
    assert [(t, d) for t, d, _, _ in got] == read


def test_messages_the_summary_counts_but_cannot_be_read_are_named(
    long_session_file, tmp_path, capsys
):
    """A chunk skipped without a trace (its opcode flipped to a private one, and the summary's
    index of it damaged too): the summary's statistics still say what is missing."""
    path, s = long_session_file
    chunk = first_full_chunk(path)
    lost = sum(chunk.counts.values())
    data = bytearray(path.read_bytes())
    data[chunk.offset] = 0xF9
    with open(path, "rb") as f:
        (ci,) = [
            c
            for c in make_reader(f).get_summary().chunk_indexes
            if c.chunk_start_offset == chunk.offset
        ]
    key = struct.pack("<QQQ", ci.message_start_time, ci.message_end_time, ci.chunk_start_offset)
    at = bytes(data).rindex(key)
    data[at + 16 : at + 24] = struct.pack("<Q", 1 << 62)  # the index points nowhere
    data[-12:-8] = b"\0\0\0\0"  # and the summary's CRC is not checked
    p = tmp_path / "unindexed.mcap"
    p.write_bytes(bytes(data))
    with mcap_io.open_recording(p) as rec:
        assert rec.message_count == 6004 - lost
        assert f"its summary counts 6,004 messages, {6004 - lost:,} can be read" in rec.problem
        assert "vdamp/rig1/sample: 3,000 counted" in rec.problem
    err, meta, got = repaired(p, tmp_path / "fixed.mcap", capsys)
    assert "nothing was wrong" not in err and f"{6004 - lost:,} messages" in err
    assert meta["messages"] == str(6004 - lost) == str(len(got))
    assert "summary counts 6,004" in meta["problem"]


def test_a_file_cut_inside_a_chunk_keeps_its_completed_blocks(long_session_file, tmp_path):
    path, s = long_session_file
    with mcap_io.open_recording(path) as rec:
        chunk = rec.chunks[3]
        before = sum(sum(c.counts.values()) for c in rec.chunks[:3])
    assert chunk.uncompressed_size > 2 * (128 << 10)  # more than two zstd blocks
    data = path.read_bytes()
    p = tmp_path / "cut.mcap"
    p.write_bytes(data[: chunk.data_offset + int(chunk.data_length * 0.9)])
    with mcap_io.open_recording(p) as rec, mcap_io.open_recording(p, verify=False) as quick:
        got = [(m.topic, m.data) for m in rec.messages()]
        assert before < len(got) == rec.message_count < before + sum(chunk.counts.values())
        assert got == [(t, d) for t, d, _ in s.messages[: len(got)]]
        assert f"({len(got) - before:,} messages recovered from the chunk" in rec.problem
        assert quick.counts == rec.counts
    out, fixed = mcap_io.repair(p)
    assert fixed.written == len(got) == len(standard_messages(out))


@pytest.mark.parametrize(
    "content, word",
    [
        (b"", "empty"),
        (b"t,velocity,torque\n0,1,2\n", "CSV"),
        (b"hello world\n", "text"),
        (b'{"v":1}', "JSON"),
        (b"\x89MCA", "cut before"),
        (b"\x00\x01\x02\x03\x04\x05\x06\x07\x08", "bytes"),
    ],
)
def test_not_mcap_files_get_a_clear_error(tmp_path, content, word):
    p = tmp_path / "x.mcap"
    p.write_bytes(content)
    with pytest.raises(mcap_io.RecordingError, match=word):
        mcap_io.open_recording(p)


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(mcap_io.RecordingError, match="no such file"):
        mcap_io.open_recording(tmp_path / "nope.mcap")
    with pytest.raises(mcap_io.RecordingError, match="folder"):
        mcap_io.open_recording(tmp_path)


def test_repair_writes_a_copy_every_reader_opens(session_file, tmp_path):
    path, s = session_file
    data = path.read_bytes()
    p = tmp_path / "crashed.mcap"
    p.write_bytes(data[: int(len(data) * 0.6)])
    out, rec = mcap_io.repair(p)
    assert out == str(tmp_path / "crashed.repaired.mcap")
    got = standard_messages(out)
    assert len(got) == rec.message_count > 0
    assert [(t, d) for t, d, _, _ in got] == [(t, d) for t, d, _ in s.messages[: len(got)]]
    with mcap_io.open_recording(out) as fixed:
        assert fixed.intact
        assert fixed.session["estimator_state"]["rig1"] == s.snapshot
        assert any(name == mcap_io.REPAIR_METADATA for name, _ in fixed.metadata)
    with pytest.raises(mcap_io.RecordingError, match="already exists"):
        mcap_io.repair(p)


def test_record_repair_command(session_file, tmp_path, capsys):
    path, _ = session_file
    data = path.read_bytes()
    p = tmp_path / "crashed.mcap"
    p.write_bytes(data[: len(data) // 2])
    out = tmp_path / "fixed.mcap"
    assert cli.main(["record", "--repair", str(p), "-o", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "not closed properly" in err and "wrote" in err
    assert standard_messages(out)


# --------------------------------------------------------------------------------------------
# The Recorder over real Zenoh
# --------------------------------------------------------------------------------------------


def publish_kinds(session: zenoh.Session, device: str, n: int) -> list[tuple[str, bytes]]:
    sent = []
    ref = wire.Reference("constant", {"value": 3.0})
    cfg = wire.Config({"lambda_min": 0.9})
    pubs = {}
    for k in range(n):
        items = [(wire.sample_key(device), sample(k).to_json())]
        if k == 3:
            items.append((wire.reference_key(device), ref.to_json()))
        if k == 5:
            items.append((wire.config_key(device), cfg.to_json()))
        for key, data in items:
            pub = pubs.get(key) or pubs.setdefault(
                key,
                session.declare_publisher(
                    key,
                    encoding=zenoh.Encoding.APPLICATION_JSON,
                    congestion_control=zenoh.CongestionControl.BLOCK,
                ),
            )
            pub.put(data)
            sent.append((key, data))
    return sent


def test_recorder_records_what_is_published_with_the_state_snapshot(peers, tmp_path):
    pub_s, rec_s = peers
    state = {
        "seq": 41,
        "params": {"lambda_min": 0.95, "order": 2},
        "config_rev": 2,
        "weights": [[2.0, 0.1]],
        "covariance": [[[1.0, 0.0], [0.0, 1.0]]],
        "sigma": [0.5],
        "last_v": [0.2],
    }

    def answer(query: zenoh.Query) -> None:
        query.reply("vdamp/rig1/estimator/state", json.dumps(state).encode())

    queryable = pub_s.declare_queryable("vdamp/rig1/estimator/state", answer)
    time.sleep(0.3)
    with Recorder(rec_s, tmp_path, state_timeout_s=2.0) as rec:
        time.sleep(0.3)  # the subscriber reaches the publisher
        path = rec.path
        assert os.path.basename(path).endswith("_rig1.mcap")
        sent = publish_kinds(pub_s, "rig1", 300)
        assert wait_until(lambda: rec.stats.messages >= len(sent))
        stats = rec.stats
        assert stats.recording and stats.dropped == 0 and stats.duration_s > 0
    queryable.undeclare()
    final = rec.stats
    assert not final.recording and final.messages == len(sent) and final.error is None
    assert final.bytes == os.path.getsize(path)
    got = standard_messages(path)
    assert [(t, d) for t, d, _, _ in got] == sent
    assert all(lt <= time.time_ns() and lt > T0 for _, _, lt, _ in got)
    with mcap_io.open_recording(path) as r:
        assert r.intact
        assert r.session["estimator_state"] == {"rig1": state}
        assert r.session["estimator_params"]["rig1"] == state["params"]
        assert r.session["devices"] == ["rig1"]
        assert r.session["reference"]["rig1"] == {"v": 1, "profile": "constant", "value": 3.0}
        assert r.session["version"] and r.session["host"] and r.session["start_time_ns"] > 0
        assert r.counts[wire.config_key("rig1")] == 1


def test_recorder_without_a_state_service_records_without_it(peers, tmp_path):
    pub_s, rec_s = peers
    rec = Recorder(rec_s, tmp_path, devices=["rig2"], state_timeout_s=0.3)
    path = rec.start()
    time.sleep(0.3)
    with pytest.raises(RecorderError, match="already started"):
        rec.start()
    sent = publish_kinds(pub_s, "rig2", 50)
    publish_kinds(pub_s, "other", 20)  # not recorded: another device
    assert wait_until(lambda: rec.stats.messages >= len(sent))
    time.sleep(0.2)
    stats = rec.stop()
    assert rec.stop() is stats  # once only
    assert stats.counts.keys() == {t for t, _ in sent}
    with mcap_io.open_recording(path) as r:
        assert "estimator_state" not in r.session
        assert r.devices == ["rig2"]


class FullDisk:
    """A binary file that takes ``room`` bytes, then raises ENOSPC (a fault injection)."""

    def __init__(self, path: str, room: int) -> None:
        self.f = open(path, "wb")
        self.room = room

    def write(self, b) -> int:
        n = len(b)
        if n > self.room:
            self.f.write(bytes(b[: self.room]))
            self.f.flush()
            self.room = 0
            raise OSError(errno.ENOSPC, "No space left on device")
        self.room -= n
        return self.f.write(b)

    def tell(self) -> int:
        return self.f.tell()

    def flush(self) -> None:
        self.f.flush()

    def fileno(self) -> int:
        return self.f.fileno()

    def close(self) -> None:
        self.f.close()


def test_a_status_nested_too_deep_is_recorded_and_the_recording_goes_on(peers, tmp_path):
    """The recorder reads estimators' statuses for their parameters: one nested deeper than a
    JSON parser goes (anyone can publish it) is recorded like any other message, and the
    recording goes on (it stopped with 'RecursionError: maximum recursion depth exceeded')."""
    pub_s, rec_s = peers
    deep = b'{"service":"estimator","params":' + b"[" * 100_000 + b"]" * 100_000 + b"}"
    with Recorder(rec_s, tmp_path, state_timeout_s=0) as rec:

        def put_sample() -> bool:  # True once the recorder has it (the route is up)
            n = rec.stats.messages
            pub_s.put(wire.sample_key("rig1"), sample(n).to_json())
            try:
                return wait_until(lambda: rec.stats.messages > n, 0.5)
            except AssertionError:
                return False

        assert wait_until(put_sample)
        pub_s.put(wire.status_key("rig1"), deep)
        assert wait_until(put_sample)  # (after the status: the writer has taken it)
        assert rec.error is None
    assert rec.stats.error is None
    with mcap_io.open_recording(rec.path) as r:
        assert r.intact and r.counts[wire.status_key("rig1")] == 1
        assert [m.data for m in r.messages([wire.status_key("rig1")])] == [deep]


def test_the_profile_a_simulator_follows_is_the_sessions_reference(peers, tmp_path):
    """A profile set by `vdamp sim --profile eq31` is never published as a reference, but the
    simulator's status says it: vdamp.session.end has it as reference.<D> (it had no damping
    profile at all)."""
    from sim import profile_from_dict
    from vdamp_dash.sim_service import SimService

    pub_s, rec_s = peers
    eq31 = {"profile": "eq31", "a0": 1.0, "a1": 1.4, "f1": 0.05, "a2": 1.7, "f2": 0.1}
    with Recorder(rec_s, tmp_path, state_timeout_s=0) as rec:
        sim = SimService(pub_s, "rig1", reference=profile_from_dict(eq31), status_period=0.1)
        with sim:
            assert wait_until(lambda: rec.stats.counts.get(wire.status_key("rig1"), 0) >= 2)
    with mcap_io.open_recording(rec.path) as r:
        assert r.counts.get(wire.reference_key("rig1")) is None
        assert r.session["reference"]["rig1"] == {"v": 1, **eq31}


def test_a_full_disk_stops_the_recording_and_keeps_what_was_written(peers, tmp_path):
    pub_s, rec_s = peers
    errors = []
    holder = {}

    def opener(path: str):
        holder["f"] = FullDisk(path, room=20_000)
        return holder["f"]

    rec = Recorder(
        rec_s,
        tmp_path,
        opener=opener,
        state_timeout_s=0,
        chunk_interval_s=0.05,
        on_error=errors.append,
    )
    path = rec.start()
    time.sleep(0.3)
    for k in range(3000):
        pub_s.put(wire.sample_key("rig1"), sample(k).to_json())
        if k % 100 == 0:
            time.sleep(0.02)
        if rec.error:
            break
    assert wait_until(lambda: rec.error is not None)
    assert "disk is full" in rec.error and path in rec.error
    # on_error runs in the writer thread just after the error is set
    assert wait_until(lambda: errors) and errors == [rec.error]
    stats = rec.stop()
    assert stats.error == rec.error and not stats.recording
    pub_s.put(wire.sample_key("rig1"), sample(0).to_json())  # the host process is fine
    with mcap_io.open_recording(path) as r:
        assert 0 < r.message_count < 3000
        assert "not closed properly" in r.problem
        msgs = list(r.messages())
        assert [json.loads(m.data)["seq"] for m in msgs] == list(range(len(msgs)))


def test_an_unwritable_folder_is_a_clear_error(peers, tmp_path):
    _, rec_s = peers
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(RecorderError, match="file"):
        Recorder(rec_s, blocker / "sub", state_timeout_s=0).start()


# --------------------------------------------------------------------------------------------
# vdamp record, killed with SIGKILL
# --------------------------------------------------------------------------------------------


def test_a_killed_recorder_leaves_a_file_readable_to_within_a_second(tmp_path):
    ep = free_tcp_endpoint()
    out = tmp_path / "killed.mcap"
    with zenoh.open(test_config(listen=ep)) as session:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "vdamp_dash.cli",
                "record",
                "-o",
                str(out),
                "--connect",
                ep,
                "--no-multicast",
                "--listen",
                "tcp/127.0.0.1:0",
                "--state-timeout",
                "0",
                "--quiet",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        try:
            assert wait_until(lambda: out.exists() and out.stat().st_size > 0, timeout=30)
            time.sleep(0.5)  # let its subscriber reach us
            pub = session.declare_publisher(wire.sample_key("rig1"))
            start = time.monotonic()
            k = 0
            while time.monotonic() - start < 2.5:  # about 1 kHz
                pub.put(sample(k).to_json())
                k += 1
                if k % 10 == 0:
                    time.sleep(0.01)
            kill_ns = time.time_ns()
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(10)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == -signal.SIGKILL
    msgs, ended = stream_messages(out)
    assert msgs, "the standard reader reads the killed file"
    assert kill_ns - msgs[-1][2] <= 1_000_000_000
    seqs = [json.loads(d)["seq"] for t, d, _ in msgs if t == wire.sample_key("rig1")]
    assert any(t.endswith("/status") for t, _, _ in msgs)  # vdamp record's own status
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    with mcap_io.open_recording(out) as rec:
        assert rec.message_count >= len(msgs)
        assert "not closed properly" in rec.problem
        assert rec.session["format"] == mcap_io.SESSION_FORMAT


def test_stop_from_the_error_callback(peers, tmp_path):
    pub_s, rec_s = peers
    box = {}

    def on_error(msg: str) -> None:
        box["stats"] = box["rec"].stop()  # from the writer thread

    rec = box["rec"] = Recorder(
        rec_s,
        tmp_path,
        opener=lambda p: FullDisk(p, room=3_000),
        state_timeout_s=0,
        chunk_interval_s=0.02,
        on_error=on_error,
    )
    rec.start()
    time.sleep(0.3)
    for k in range(500):
        pub_s.put(wire.sample_key("rig1"), sample(k).to_json())
    assert wait_until(lambda: "stats" in box)
    assert box["stats"].error and not box["stats"].recording
    assert rec.stop() is box["stats"]


@pytest.mark.parametrize(
    "options",
    [
        {"use_chunking": False},
        {"compression": "LZ4"},
        {"compression": "NONE"},
        {"index_types": "NONE", "use_summary_offsets": False},
        {"repeat_channels": False, "repeat_schemas": False, "use_statistics": False},
    ],
)
def test_files_of_other_writers_read_the_same(tmp_path, options):
    """Files written by the mcap package with other settings (unchunked, lz4, no indexes)."""
    from mcap.writer import CompressionType, IndexType, Writer

    opts = dict(options)
    if "compression" in opts:
        opts["compression"] = getattr(CompressionType, opts["compression"])
    if "index_types" in opts:
        opts["index_types"] = getattr(IndexType, opts["index_types"])
    path = tmp_path / "other.mcap"
    want = []
    with open(path, "wb") as fh:
        w = Writer(fh, chunk_size=2000, **opts)
        w.start()
        sid = w.register_schema("vdamp.v1.sample", "jsonschema", wire.schema_bytes("sample"))
        cid = w.register_channel(wire.sample_key("d"), "json", sid)
        for k in range(300):
            data = sample(k).to_json()
            w.add_message(cid, T0 + k * 1000, data, T0 + k * 1000)
            want.append(data)
        w.finish()
    with mcap_io.open_recording(path) as rec:
        assert [m.data for m in rec.messages()] == want
        assert rec.counts == {wire.sample_key("d"): 300}
        assert rec.problem is None, rec.problem


def test_the_byte_count_follows_the_file_while_messages_keep_coming(peers, tmp_path):
    """The progress line's size: the chunks written so far (it waited for a moment with no
    message pending, rare at 1 kHz, and stayed at the header's few hundred bytes)."""
    pub_s, rec_s = peers
    stop = threading.Event()

    def publish() -> None:
        k = 0
        while not stop.is_set():
            pub_s.put(wire.sample_key("rig1"), sample(k).to_json())
            k += 1
            time.sleep(0.0005)

    with Recorder(rec_s, tmp_path, state_timeout_s=0) as rec:
        t = threading.Thread(target=publish, daemon=True)
        t.start()
        try:
            # two chunks of 0.5 s at least: tens of kB, with messages pending all along
            assert wait_until(lambda: rec.stats.bytes > 20_000, timeout=30)
            size = os.path.getsize(rec.path)
            assert rec.stats.bytes <= size  # never ahead of the file
        finally:
            stop.set()
            t.join()


def test_a_metadata_value_nested_too_deep_is_kept_as_text(tmp_path, monkeypatch):
    """A session metadata value nested deeper than the JSON parser goes (a crafted file, an
    upload) is kept as its text, as one that is not JSON: the file opens and its messages are
    read (it was refused as 'unreadable MCAP file (RecursionError ...)')."""
    path = tmp_path / "deep.mcap"
    s = session_messages(duration=0.5, record_from=0.1)
    deep = "[" * 100_000 + "]" * 100_000
    real = mcap_io.RecordingWriter.start

    def start(self, meta=None):
        return real(self, {**(meta or {}), "note": deep})

    monkeypatch.setattr(mcap_io.RecordingWriter, "start", start)
    write_session(path, s)
    with mcap_io.open_recording(path) as rec:
        assert rec.intact and rec.message_count == len(s.messages)
        assert rec.session["note"] == deep and rec.session["format"] == mcap_io.SESSION_FORMAT
