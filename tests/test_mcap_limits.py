"""Decompression bombs (vdamp_dash.mcap_inflate, limits): a real MCAP file whose chunk inflates
to 1 GiB is refused, with little memory, whether its declared size is honest or lies; the cap
is checked where every command reads a file (open_recording), by the upload check and the
folder's listing, and named in the message."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
import zlib
from pathlib import Path

import pytest
import zenoh
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Schema

from vdamp_dash import mcap_io, replay
from vdamp_dash.dashboard.app import Dashboard
from vdamp_dash.limits import MAX_CHUNK_BYTES, MAX_INFLATE_RATIO
from vdamp_dash.mcap_inflate import InflateLimitError, inflate
from vdamp_dash.zenoh_conf import free_tcp_endpoint, test_config

GIB = 1 << 30
#: what refusing a 1 GiB bomb may cost, MiB, beyond the same work on a harmless file in a
#: fresh interpreter (whose own peak, about 100 MiB here, may grow by a numba compile when the
#: cache is cold): at most a chunk's cap (64 MiB) or two; the 1 GiB it inflates to is far above
PEAK_RSS_EXTRA_MIB = 200


def _zstd_zeros(n: int, content_size: bool) -> bytes:
    """A zstd frame of ``n`` zero bytes, made 1 MiB at a time (never ``n`` bytes in memory)."""
    c = zstandard.ZstdCompressor(level=1, write_content_size=content_size)
    obj = c.compressobj(size=n if content_size else -1)
    piece = bytes(1 << 20)
    out = [obj.compress(piece) for _ in range(n >> 20)]
    out.append(obj.flush())
    return b"".join(out)


def bomb(path: Path, inflates_to: int, declares: int, content_size: bool, chunks: int = 1) -> Path:
    """An MCAP file (no summary, as a killed recorder leaves one) with one vdamp channel and
    ``chunks`` zstd chunks of ``inflates_to`` zero bytes whose records declare ``declares``."""
    b = RecordBuilder()
    Header(profile="", library="test").write(b)
    data = _zstd_zeros(inflates_to, content_size)
    Schema(id=1, name="sample", encoding="jsonschema", data=b"{}").write(b)
    Channel(
        id=1, schema_id=1, topic="vdamp/rig1/sample", message_encoding="json", metadata={}
    ).write(b)
    for i in range(chunks):
        Chunk(
            compression="zstd",
            data=data,
            message_start_time=1 + i,
            message_end_time=2 + i,
            uncompressed_crc=0,
            uncompressed_size=declares,
        ).write(b)
    DataEnd(data_section_crc=0).write(b)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(b)
    path.write_bytes(mcap_io.MAGIC + b.end() + mcap_io.MAGIC)
    return path


def refuse_in_a_subprocess(path: Path, tmp: Path) -> dict:
    """open_recording, the upload check and the listing on ``path`` in a fresh interpreter:
    their errors and its peak RSS (getrusage, KiB on Linux)."""
    code = textwrap.dedent(
        f"""
        import json, resource
        from vdamp_dash import mcap_io, replay
        out = {{}}
        try:
            mcap_io.open_recording({str(path)!r})
        except mcap_io.RecordingError as exc:
            out["open"] = str(exc)
        try:
            replay.validate_upload("bomb.mcap", open({str(path)!r}, "rb").read(),
                                   folder={str(tmp / "uploads")!r})
        except ValueError as exc:
            out["upload"] = str(exc)
        out["listed"] = [i.problem for i in replay.list_recordings({str(path.parent)!r})]
        out["peak_kib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        print(json.dumps(out))
        """
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize(
    "declares, content_size, said",
    [
        (GIB, True, "declares 1,073,741,824 bytes uncompressed, more than the limit"),
        (1 << 20, False, "inflates to more than the 1,048,576 bytes it declares"),
    ],
    ids=["declared-honestly", "declared-size-lies"],
)
def test_a_chunk_inflating_to_1_gib_is_refused_with_little_memory(
    tmp_path, declares, content_size, said
):
    folder = tmp_path / "recordings"
    folder.mkdir()
    path = bomb(folder / "bomb.mcap", GIB, declares, content_size)
    assert path.stat().st_size < 256 << 10  # a small file
    got = refuse_in_a_subprocess(path, tmp_path)
    for where in ("open", "upload"):
        assert said in got[where], got
    assert got["open"].startswith("bomb.mcap: chunk at byte ")
    assert got["upload"].startswith("bomb.mcap: ")
    assert len(got["listed"]) == 1 and said in got["listed"][0]
    assert not list((tmp_path / "uploads").glob("*.mcap"))  # nothing saved
    # the same work on a harmless 64 KiB chunk, in a fresh interpreter too: the bomb may cost
    # only a little more (inflating it would cost 1 GiB); the interpreter's own peak (imports,
    # a numba compile when the cache is cold) is the same in both
    small_dir = tmp_path / "small"
    small_dir.mkdir()
    base = refuse_in_a_subprocess(bomb(small_dir / "small.mcap", 1 << 16, 1 << 16, True), tmp_path)
    extra_mib = (got["peak_kib"] - base["peak_kib"]) / 1024
    assert extra_mib < PEAK_RSS_EXTRA_MIB, (got["peak_kib"], base["peak_kib"])


def test_many_chunks_within_the_chunk_cap_are_refused_by_the_files_ratio(tmp_path):
    size = 8 << 20
    path = bomb(tmp_path / "many.mcap", size, size, True, chunks=8)  # 64 MiB from a few KB
    with pytest.raises(mcap_io.LimitError) as err:
        mcap_io.open_recording(path)
    assert str(err.value) == (
        f"many.mcap: its chunks declare {8 * size:,} bytes uncompressed, more than "
        f"{MAX_INFLATE_RATIO} times the file's {path.stat().st_size:,} bytes "
        "(limits.MAX_INFLATE_RATIO; recordings inflate 4 to 6 times)"
    )


def test_a_command_names_the_file_and_the_limit(tmp_path):
    path = bomb(tmp_path / "bomb.mcap", GIB, GIB, True)
    done = subprocess.run(
        [sys.executable, "-m", "vdamp_dash.cli", "report", str(path), "-o", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode != 0
    assert "bomb.mcap" in done.stderr and "limits.MAX_CHUNK_BYTES" in done.stderr, done.stderr
    assert "Traceback" not in done.stderr


def test_inflate_stops_at_the_cap_and_reads_honest_chunks_whole():
    payload = json.dumps({"x": list(range(5000))}).encode()
    frame = zstandard.ZstdCompressor().compress(payload)
    assert inflate(frame, "zstd", len(payload)) == payload
    assert inflate(frame, "zstd", len(payload), cap=len(payload)) == payload
    with pytest.raises(InflateLimitError, match="declares"):
        inflate(frame, "zstd", len(payload), cap=len(payload) - 1)
    with pytest.raises(InflateLimitError, match="inflates to more than the 10 bytes it declares"):
        inflate(frame, "zstd", 10, cap=1000)  # the declared size lies
    lz4 = pytest.importorskip("lz4.frame")
    assert inflate(lz4.compress(payload), "lz4", len(payload)) == payload
    with pytest.raises(InflateLimitError):
        inflate(lz4.compress(payload), "lz4", 10, cap=1000)
    assert inflate(payload, "", len(payload)) == payload
    # a shorter chunk than declared is returned as it is: the caller calls it damaged
    assert inflate(frame, "zstd", len(payload) + 5) == payload
    assert MAX_CHUNK_BYTES < GIB


def test_a_chunk_within_the_cap_is_read(tmp_path):
    """The crafted file's layout is a readable MCAP: a real message in a chunk under the cap."""
    rb = RecordBuilder()
    Message(channel_id=1, sequence=0, log_time=5, publish_time=5, data=b'{"seq": 0}').write(rb)
    inner = rb.end()
    b = RecordBuilder()
    Header(profile="", library="test").write(b)
    Schema(id=1, name="sample", encoding="jsonschema", data=b"{}").write(b)
    Channel(
        id=1, schema_id=1, topic="vdamp/rig1/sample", message_encoding="json", metadata={}
    ).write(b)
    Chunk(
        compression="zstd",
        data=zstandard.ZstdCompressor().compress(inner),
        message_start_time=5,
        message_end_time=5,
        uncompressed_crc=zlib.crc32(inner),
        uncompressed_size=len(inner),
    ).write(b)
    DataEnd(data_section_crc=0).write(b)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(b)
    path = tmp_path / "ok.mcap"
    path.write_bytes(mcap_io.MAGIC + b.end() + mcap_io.MAGIC)
    with mcap_io.open_recording(path) as rec:
        assert [m.data for m in rec.messages()] == [b'{"seq": 0}']


def test_the_listing_opens_a_file_again_only_when_its_size_or_mtime_changed(tmp_path):
    folder = tmp_path / "recordings"
    folder.mkdir()
    path = bomb(folder / "a.mcap", 1 << 20, 1 << 20, True)  # 1 MiB: within the caps
    cache: dict = {}
    first = replay.list_recordings(folder, cache)
    assert [i.name for i in first] == ["a.mcap"] and str(path) in cache
    st = path.stat()
    # the same size and mtime, other bytes (not MCAP at all): the listing keeps what it found
    path.write_bytes(b"x" * st.st_size)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert replay.list_recordings(folder, cache) == first
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))  # touched: read again
    again = replay.list_recordings(folder, cache)
    assert again[0].problem is not None and "not an MCAP file" in again[0].problem
    path.unlink()
    assert replay.list_recordings(folder, cache) == [] and cache == {}


def test_the_folders_listing_is_made_off_the_refresh_thread(tmp_path):
    folder = tmp_path / "recordings"
    folder.mkdir()
    with zenoh.open(test_config(listen=free_tcp_endpoint())) as session:
        dash = Dashboard(session, port=0, recordings=str(folder))  # not started: refreshed here
        try:
            rec = dash.recording
            bomb(folder / "later.mcap", 1 << 20, 1 << 20, True)
            rec._listed_at = -math.inf  # due
            rec.refresh()
            lister = rec._lister
            assert lister is not None and lister.name == "vdamp-dash-list"
            lister.join(30)
            assert "later.mcap" in rec.sessions.options
            assert str(folder / "later.mcap") in rec._list_cache
        finally:
            dash.close()
