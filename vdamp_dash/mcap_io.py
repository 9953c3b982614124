"""MCAP recordings of ``vdamp/**``: writing crash-safe files, reading them (cut short or not), repair.

Writing
-------
:class:`RecordingWriter` wraps the ``mcap`` package's :class:`mcap.writer.Writer`: one channel per
key expression (the topic), message encoding ``json``, schema encoding ``jsonschema`` with the
wire's shipped schemas, zstd chunks, message and chunk indexes, a summary. The writer closes a
chunk at least every ``chunk_interval_s`` (0.5 s; ``Writer.flush()`` is mcap's supported way to
end a chunk early), then flushes and ``fsync``\\ s the file, so a recorder killed with SIGKILL, or a
machine losing power, leaves a file whose every closed chunk is on disk: at most the last
``chunk_interval_s`` of messages, plus the chunk being written, are lost.

Reading
-------
:func:`open_recording` reads any MCAP file with its own small parser (which also tells what is
damaged) and returns a :class:`Recording`. It walks the data section record by record, so it
reads a file that has no summary (the recorder was killed), a file cut at any byte, and a file
with damaged chunks (checked against their CRC); it says what was lost in
:attr:`Recording.problem`, e.g. ``file was not closed properly (no summary): read 12,345
messages up to t=41.2 s; the last 0.4 s were lost``. When the file has a valid summary, its
chunk indexes are checked against the records found: a chunk whose record is damaged (opcode,
length) is read where the index says its compressed bytes are, and kept when its CRC checks
(else named as damaged, with the time span and message count of the index); the summary's
statistics are checked against the messages that can be read. Of a chunk the file was cut in,
the completed zstd blocks are read. :func:`repair` writes a fixed copy that every MCAP reader
opens, and says how many messages it wrote. A file that is not MCAP at all raises
:class:`RecordingError` with what it looks like instead.

Times are integer nanoseconds: ``log_time`` is when the recorder received a message,
``publish_time`` the message's own ``stamp_ns`` when it has one.
"""

from __future__ import annotations

import bisect
import errno
import io
import json
import mmap
import os
import shlex
import struct
import sys
import time
import zlib
from collections.abc import Iterable, Iterator, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import IO, Any, NamedTuple

import zstandard
from mcap.writer import CompressionType, IndexType, Writer

from vdamp_dash import wire
from vdamp_dash.errors import NOT_A_FILE, special_file
from vdamp_dash.limits import (
    INFLATE_FLOOR_BYTES,
    MAX_CHUNK_BYTES,
    MAX_FILE_BYTES,
    MAX_INFLATE_RATIO,
)
from vdamp_dash.mcap_inflate import InflateLimitError, inflate, inflate_cut

MAGIC = b"\x89MCAP0\r\n"
#: name of the metadata record written when a recording starts
SESSION_METADATA = "vdamp.session"
#: name of the metadata record written when a recording stops properly
SESSION_END_METADATA = "vdamp.session.end"
#: name of the metadata record :func:`repair` adds to a fixed copy
REPAIR_METADATA = "vdamp.repair"
#: value of the ``format`` key of :data:`SESSION_METADATA`
SESSION_FORMAT = "vdamp.session/1"
#: a chunk is closed, flushed and fsynced at least this often (s)
CHUNK_INTERVAL_S = 0.5
#: ... or when its uncompressed size passes this many bytes
CHUNK_SIZE = 4 << 20
#: MCAP profile string of vdamp recordings (none of the well-known ones applies)
PROFILE = ""
#: key expressions outside the five wire kinds that carry a known payload kind
EXTRA_TOPIC_KINDS = {wire.REESTIMATE_SUFFIX: "estimate"}

_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
_OP_CHUNK, _OP_MESSAGE_INDEX, _OP_CHUNK_INDEX, _OP_ATTACHMENT = 0x06, 0x07, 0x08, 0x09
_OP_ATTACHMENT_INDEX, _OP_STATISTICS, _OP_METADATA, _OP_METADATA_INDEX = 0x0A, 0x0B, 0x0C, 0x0D
_OP_SUMMARY_OFFSET, _OP_DATA_END = 0x0E, 0x0F
_KNOWN_OPS = frozenset(range(0x01, 0x10))
_FOOTER_LEN = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, crc
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_RECORD = struct.Struct("<BQ")
_MSG_HEAD = struct.Struct("<HIQQ")  # channel_id, sequence, log_time, publish_time
_MSG_RECORD = struct.Struct("<BQHIQQ")  # opcode, length, then _MSG_HEAD
_CHUNK_HEAD = struct.Struct("<QQQI")  # start, end, uncompressed size, uncompressed crc


class RecordingError(ValueError):
    """A file that cannot be read as a recording: the message says what is wrong and what is left.

    ``looks_like_csv``: the file is CSV text, for which each command has its own advice
    (:func:`looks_like_csv`).
    """

    def __init__(self, message: str, *, looks_like_csv: bool = False) -> None:
        super().__init__(message)
        self.looks_like_csv = looks_like_csv


class LimitError(RecordingError):
    """A file refused as a whole: it would decompress to more than a cap of ``limits``."""


class RecordedMessage(NamedTuple):
    """One recorded message."""

    topic: str
    log_time: int
    publish_time: int
    data: bytes
    sequence: int = 0


@dataclass(frozen=True)
class ChannelInfo:
    """A channel of the file: one topic (key expression) with its schema."""

    id: int
    topic: str
    message_encoding: str
    schema_name: str = ""
    schema_encoding: str = ""
    schema: bytes = b""
    metadata: Mapping[str, str] = field(default_factory=dict)
    schema_id: int = 0


@dataclass
class ChunkInfo:
    """Where a chunk is and what it holds (from its header and, once checked, its content)."""

    offset: int  # of the chunk record
    data_offset: int  # of its compressed bytes
    data_length: int
    compression: str
    uncompressed_size: int
    uncompressed_crc: int
    start_ns: int
    end_ns: int
    counts: dict[int, int] = field(default_factory=dict)  # channel id -> messages
    ok: bool | None = None  # None: not checked yet
    error: str = ""
    #: how it was found when not by its own record: "index" (read where the summary's chunk
    #: index says it is), "cut" (the file ends inside it: its completed zstd blocks are read)
    found: str = ""


class _IndexedChunk(NamedTuple):
    """A chunk index record of the summary."""

    start_ns: int
    end_ns: int
    offset: int  # of the chunk record
    length: int  # of the chunk record, opcode and length included
    message_indexes: dict[int, int]  # channel id -> offset of its message index record
    compression: str
    compressed_size: int
    uncompressed_size: int


def _topic_kind(topic: str) -> tuple[str | None, str | None]:
    """``(device, kind)`` of a vdamp key expression, with ``reestimate`` read as an estimate."""
    try:
        return wire.parse_key(topic)
    except wire.WireError:
        parts = topic.split("/")
        if len(parts) == 3 and parts[0] == wire.PREFIX and parts[2] in EXTRA_TOPIC_KINDS:
            try:
                return wire.check_device(parts[1]), EXTRA_TOPIC_KINDS[parts[2]]
            except wire.WireError:
                pass
        return None, None


def int_field(data: bytes, name: bytes) -> int | None:
    """The first ``"name": <integer>`` of a JSON payload, or None (cheap: no full parse).

    vdamp's encoders write ``seq``, ``stamp_ns`` and ``config_rev`` at the top level, and
    ``seq`` and ``stamp_ns`` first; a payload whose first such key is not followed by a plain
    non-negative integer gives None (parse it in full then).
    """
    i = data.find(b'"' + name + b'"')
    if i < 0:
        return None
    j = i + len(name) + 2
    n = len(data)
    while j < n and data[j] in b" \t\r\n":
        j += 1
    if j >= n or data[j] != 0x3A:  # ':'
        return None
    j += 1
    while j < n and data[j] in b" \t\r\n":
        j += 1
    k = j
    while k < n and 0x30 <= data[k] <= 0x39:
        k += 1
    if k == j or k - j > 19 or (k < n and data[k] in b".eE"):
        return None
    value = int(data[j:k])
    return value if value < 1 << 64 else None


def stamp_of(data: bytes) -> int | None:
    """The top-level ``stamp_ns`` of a payload (see :func:`int_field`), or None."""
    return int_field(data, b"stamp_ns")


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------


class RecordingWriter:
    """Write recorded messages to an MCAP file, a chunk at least every ``chunk_interval_s``.

    Parameters
    ----------
    output : binary file object
        Open for writing (the caller closes it); ``fileno()`` is used for ``fsync`` when it has
        one.
    chunk_interval_s : float
        Close the chunk in progress, flush and fsync at least this often (checked on every
        :meth:`write` and :meth:`tick`).
    chunk_size : int
        Also close a chunk when it holds this many uncompressed bytes.
    fsync : bool
        Whether to ``fsync`` after each chunk (off only for benchmarks of the writer itself).
    clock : callable
        Monotonic clock in seconds (tests inject one).

    Notes
    -----
    Errors of the file (``OSError``, e.g. ``ENOSPC``) propagate to the caller, which should stop
    writing; what was written before stays readable by :func:`open_recording`.
    """

    def __init__(
        self,
        output: IO[bytes],
        *,
        chunk_interval_s: float = CHUNK_INTERVAL_S,
        chunk_size: int = CHUNK_SIZE,
        fsync: bool = True,
        clock=time.monotonic,
    ) -> None:
        if isinstance(output, io.RawIOBase):
            output = io.BufferedWriter(output)
        self._out = output
        self._writer = Writer(
            output,
            chunk_size=chunk_size,
            compression=CompressionType.ZSTD,
            index_types=IndexType.ALL,
        )
        self._interval = float(chunk_interval_s)
        self._fsync = fsync
        self._clock = clock
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self._pending = 0  # messages not yet in a closed chunk
        self._last_flush = clock()
        self._started = False
        self._finished = False
        self.messages = 0
        self.payload_bytes = 0

    @property
    def finished(self) -> bool:
        return self._finished

    @property
    def pending(self) -> int:
        """Messages written since the last closed chunk (not yet on disk)."""
        return self._pending

    def start(self, metadata: Mapping[str, str] | None = None) -> None:
        """Write the header and, if given, the :data:`SESSION_METADATA` record; then sync."""
        from vdamp_dash import __version__

        self._writer.start(profile=PROFILE, library=f"vdamp {__version__}")
        self._started = True
        if metadata is not None:
            self.add_metadata(SESSION_METADATA, metadata)
        self.flush()

    def channel(self, topic: str) -> int:
        """The channel id of ``topic``, registering it (and its schema) on first use."""
        cid = self._channels.get(topic)
        if cid is not None:
            return cid
        device, kind = _topic_kind(topic)
        schema_id = 0
        if kind is not None:
            schema_id = self._schemas.get(kind, 0)
            if not schema_id:
                schema_id = self._writer.register_schema(
                    name=wire.SCHEMA_NAMES[kind],
                    encoding=wire.MCAP_SCHEMA_ENCODING,
                    data=wire.schema_bytes(kind),
                )
                self._schemas[kind] = schema_id
        meta = {"device": device, "kind": kind} if kind is not None else {}
        cid = self._writer.register_channel(
            topic=topic,
            message_encoding=wire.MCAP_MESSAGE_ENCODING,
            schema_id=schema_id,
            metadata=meta,
        )
        self._channels[topic] = cid
        return cid

    def write(
        self, topic: str, data: bytes, log_time: int, publish_time: int | None = None
    ) -> None:
        """Add one message; closes the chunk when ``chunk_interval_s`` has passed."""
        cid = self.channel(topic)
        seq = self._sequence.get(cid, 0)
        self._sequence[cid] = seq + 1
        self._writer.add_message(
            channel_id=cid,
            log_time=log_time,
            data=data,
            publish_time=log_time if publish_time is None else publish_time,
            sequence=seq & 0xFFFFFFFF,
        )
        self.messages += 1
        self.payload_bytes += len(data)
        self._pending += 1
        if self._pending and self._clock() - self._last_flush >= self._interval:
            self.flush()

    def due_in(self) -> float:
        """Seconds until the chunk in progress must be closed (0 when due; inf when empty)."""
        if not self._pending:
            return float("inf")
        return max(0.0, self._interval - (self._clock() - self._last_flush))

    def tick(self) -> None:
        """Close the chunk in progress if it is due (call this when no messages arrive)."""
        if self._pending and self._clock() - self._last_flush >= self._interval:
            self.flush()

    def flush(self) -> None:
        """Close the chunk in progress (with its message indexes), flush the file and fsync."""
        flush = getattr(self._writer, "flush", None)
        if flush is not None:
            flush()  # mcap >= 1.6: the supported way to end a chunk early
        else:  # older mcap: the same steps, by their private names
            self._writer._Writer__finalize_chunk()  # type: ignore[attr-defined]
            self._writer._Writer__flush()  # type: ignore[attr-defined]
            self._out.flush()
        if self._fsync:
            _fsync(self._out)
        self._pending = 0
        self._last_flush = self._clock()

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A metadata record (written between chunks, so it survives a crash once synced)."""
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def finish(self, metadata: Mapping[str, str] | None = None) -> None:
        """Write the last chunk, ``metadata`` as :data:`SESSION_END_METADATA`, the summary and
        footer; flush and fsync. Only the first call does anything."""
        if self._finished:
            return
        self._finished = True
        if not self._started:
            return
        if metadata is not None:
            self.add_metadata(SESSION_END_METADATA, metadata)
        self._writer.finish()
        self._out.flush()
        if self._fsync:
            _fsync(self._out)


def _fsync(fh: IO[bytes]) -> None:
    try:
        fd = fh.fileno()
    except (AttributeError, OSError, ValueError):
        return
    os.fsync(fd)


def is_disk_full(exc: BaseException) -> bool:
    """Whether ``exc`` says the disk (or quota) is full."""
    return isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT)


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------


class _Buf:
    """Bounds-checked little-endian reads from a bytes-like object (mmap or bytes)."""

    __slots__ = ("b", "p", "end")

    def __init__(self, b, p: int = 0, end: int | None = None) -> None:
        self.b, self.p, self.end = b, p, len(b) if end is None else end

    def need(self, n: int) -> None:
        if n < 0 or self.p + n > self.end:
            raise ValueError("record ends early")

    def u16(self) -> int:
        self.need(2)
        v = _U16.unpack_from(self.b, self.p)[0]
        self.p += 2
        return v

    def u32(self) -> int:
        self.need(4)
        v = _U32.unpack_from(self.b, self.p)[0]
        self.p += 4
        return v

    def u64(self) -> int:
        self.need(8)
        v = _U64.unpack_from(self.b, self.p)[0]
        self.p += 8
        return v

    def raw(self, n: int) -> bytes:
        self.need(n)
        v = bytes(self.b[self.p : self.p + n])
        self.p += n
        return v

    def text(self) -> str:
        return self.raw(self.u32()).decode("utf-8")

    def string_map(self) -> dict[str, str]:
        n = self.u32()
        stop = self.p + n
        self.need(n)
        out: dict[str, str] = {}
        while self.p < stop:
            k = self.text()
            out[k] = self.text()
        return out


def _fmt_s(ns: int) -> str:
    return f"{ns / 1e9:.1f}"


def looks_like_csv(head: bytes) -> bool:
    """Whether a file's first bytes are CSV text (what :func:`_looks_like` calls so)."""
    return _looks_like(head).startswith("it looks like CSV text")


def _looks_like(head: bytes) -> str:
    """A word on what a non-MCAP file looks like, from its first bytes."""
    if not head:
        return "it is empty"
    if head.startswith(b"\x89PNG"):
        return "it is a PNG image"
    if head.startswith(b"PK\x03\x04"):
        return "it is a zip archive"
    if head.startswith(b"\x1f\x8b"):
        return "it is gzip-compressed"
    if head.startswith(b"\x28\xb5\x2f\xfd"):
        return "it is zstd-compressed (decompress it first)"
    if head.startswith(b"#ROSBAG"):
        return "it is a ROS 1 bag"
    if head.startswith(b"SQLite format 3"):
        return "it is an SQLite database (a ROS 2 db3 bag?)"
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        text = ""
    if not text or not all(c.isprintable() or c in "\t\r\n" for c in text):
        return f"it starts with the bytes {head[:8].hex(' ')}"
    first = text.splitlines()[0][:40] if text.strip() else ""
    if text.lstrip().startswith(("{", "[")):
        return f"it looks like JSON text ({first!r})"
    if "," in first:
        return f"it looks like CSV text ({first!r})"
    return f"it looks like text ({first!r})"


class Recording:
    """An MCAP recording opened by :func:`open_recording`.

    Attributes
    ----------
    path : str
    size : int
        File size in bytes.
    intact : bool
        True when the file was closed properly and nothing in it is damaged.
    problem : str or None
        What is wrong and what was lost (None when intact).
    channels : dict of int to ChannelInfo
    chunks : list of ChunkInfo
        The readable chunks, in file order (damaged ones have ``ok = False``).
    counts : dict of str to int
        Messages per topic that can be read.
    message_count : int
    start_ns, end_ns : int
        First and last ``log_time`` that can be read (0 when there are no messages).
    metadata : list of (name, dict)
        The metadata records, in file order.
    session : dict
        :data:`SESSION_METADATA` and :data:`SESSION_END_METADATA` merged, JSON values parsed.
    profile, library : str
        From the file's header.
    written : int or None
        The messages :func:`repair` wrote to a fixed copy of it (None otherwise).
    """

    def __init__(self, path: str) -> None:
        self.path = path
        self.size = 0
        self.intact = True
        self.problem: str | None = None
        self.channels: dict[int, ChannelInfo] = {}
        self.chunks: list[ChunkInfo] = []
        self.counts: dict[str, int] = {}
        self.message_count = 0
        self.start_ns = 0
        self.end_ns = 0
        self.metadata: list[tuple[str, dict[str, str]]] = []
        self.session: dict[str, Any] = {}
        self.profile = ""
        self.library = ""
        self.lost_bytes = 0
        self.has_summary = False
        self.written: int | None = None  # messages written by :func:`repair`
        self._loose: list[tuple[int, int]] = []  # (offset, length) of messages outside chunks
        self._fh: IO[bytes] | None = None
        self._mm: mmap.mmap | bytes = b""
        self._schemas: dict[int, tuple[str, str, bytes]] = {}

    # -- convenience ---------------------------------------------------------------------------
    @property
    def name(self) -> str:
        return os.path.basename(self.path)

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9 if self.message_count else 0.0

    @property
    def topics(self) -> list[str]:
        return sorted(self.counts)

    @property
    def devices(self) -> list[str]:
        """Devices with messages in the file (from the topics), sorted."""
        out = set()
        for topic in self.counts:
            device, _ = _topic_kind(topic)
            if device is not None:
                out.add(device)
        return sorted(out)

    def topic(self, kind: str, device: str) -> str:
        return wire.key(kind, device)

    def describe(self) -> str:
        """One line: name, messages, duration, devices, and the problem if any."""
        text = (
            f"{self.name}: {self.message_count:,} messages, {self.duration_s:.1f} s, "
            f"devices {', '.join(self.devices) or 'none'}"
        )
        return text + (f" -- {self.problem}" if self.problem else "")

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if isinstance(self._mm, mmap.mmap):
            self._mm.close()
        self._mm = b""
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    # -- messages ------------------------------------------------------------------------------
    def chunk_messages(self, chunk: ChunkInfo, data: bytes | None = None) -> list[RecordedMessage]:
        """The messages of one chunk, in file order (raises RecordingError if it is damaged).

        ``data``: the chunk's uncompressed bytes, if already at hand (:meth:`chunks_ahead`).
        """
        if data is None:
            data = self._chunk_bytes(chunk)
        out: list[RecordedMessage] = []
        append = out.append
        topics = {cid: ch.topic for cid, ch in self.channels.items()}
        new = tuple.__new__
        unpack = _MSG_RECORD.unpack_from
        unpack_rec = _RECORD.unpack_from
        p, end = 0, len(data)
        while p + 31 <= end:  # a message record is at least 31 bytes: read it in one go
            op, length, cid, seq, log_time, pub_time = unpack(data, p)
            q = p + 9 + length
            if op == _OP_MESSAGE and length >= 22 and q <= end:
                topic = topics.get(cid)
                if topic is not None:
                    append(new(RecordedMessage, (topic, log_time, pub_time, data[p + 31 : q], seq)))
            p = q
        while p + 9 <= end:  # a short record (a schema or channel cannot be shorter, but...)
            op, length = unpack_rec(data, p)
            p += 9 + length
        return out

    def messages(
        self,
        topics: Iterable[str] | None = None,
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> Iterator[RecordedMessage]:
        """Every readable message in file order (the order they were received in).

        Parameters
        ----------
        topics : iterable of str, optional
            Only these topics.
        start_ns, end_ns : int, optional
            Only messages with ``start_ns <= log_time < end_ns`` (absolute ns).
        """
        wanted = None if topics is None else set(topics)
        for chunk in self.readable_chunks(start_ns, end_ns):
            for m in self.chunk_messages(chunk):
                if wanted is not None and m.topic not in wanted:
                    continue
                if start_ns is not None and m.log_time < start_ns:
                    continue
                if end_ns is not None and m.log_time >= end_ns:
                    continue
                yield m
        for offset, length in self._loose:
            m = self._loose_message(offset, length)
            if m is None or (wanted is not None and m.topic not in wanted):
                continue
            if (start_ns is None or m.log_time >= start_ns) and (
                end_ns is None or m.log_time < end_ns
            ):
                yield m

    def readable_chunks(self, start_ns: int | None = None, end_ns: int | None = None):
        """The chunks that are not damaged and may hold messages in ``[start_ns, end_ns)``."""
        for chunk in self.chunks:
            if chunk.ok is False:
                continue
            if start_ns is not None and chunk.end_ns < start_ns:
                continue
            if end_ns is not None and chunk.start_ns >= end_ns:
                continue
            yield chunk

    def chunks_ahead(self, chunks: Iterable[ChunkInfo]) -> Iterator[tuple[ChunkInfo, bytes]]:
        """Each of ``chunks`` with its uncompressed bytes, the next one decompressed in a thread
        while the caller works on this one: zstd and crc32 release the GIL, so on two cores
        their time (a tenth of a re-estimation) is hidden. Measured in one process, alternately
        with and without, offline re-estimation went from 90x to 103x real time (best of 12);
        a replay, which publishes from the same thread, gained nothing. A damaged chunk raises
        RecordingError when it is reached, as :meth:`chunk_messages` does. Close the iterator
        (or exhaust it) before closing the recording."""
        it = iter(chunks)
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="vdamp-mcap-read") as pool:
            nxt = next(it, None)
            ahead = None if nxt is None else pool.submit(self._chunk_bytes, nxt)
            while nxt is not None and ahead is not None:
                chunk, this = nxt, ahead
                nxt = next(it, None)
                ahead = None if nxt is None else pool.submit(self._chunk_bytes, nxt)
                yield chunk, this.result()

    def _loose_message(self, offset: int, length: int) -> RecordedMessage | None:
        cid, seq, log_time, pub_time = _MSG_HEAD.unpack_from(self._mm, offset)
        ch = self.channels.get(cid)
        if ch is None:
            return None
        return RecordedMessage(
            ch.topic, log_time, pub_time, bytes(self._mm[offset + 22 : offset + length]), seq
        )

    def _chunk_bytes(self, chunk: ChunkInfo) -> bytes:
        """A chunk's uncompressed bytes, checked against its header (RecordingError if it is
        damaged; :class:`LimitError` if it would inflate past ``limits.MAX_CHUNK_BYTES``)."""
        raw = self._mm[chunk.data_offset : chunk.data_offset + chunk.data_length]
        where = f"{self.name}: chunk at byte {chunk.offset:,}"
        if chunk.found == "cut":
            return self._cut_chunk_bytes(chunk, raw)
        try:
            if chunk.compression == "zstd":
                _check_frame(raw, chunk.uncompressed_size)
            # a decompressor per call: a Recording may be read from several threads
            data = inflate(raw, chunk.compression, chunk.uncompressed_size)
        except InflateLimitError as exc:
            raise LimitError(f"{where}: {exc}") from None
        except (zstandard.ZstdError, ValueError, RuntimeError) as exc:
            raise RecordingError(f"{where}: {exc}") from None
        if len(data) != chunk.uncompressed_size:
            raise RecordingError(
                f"{where}: {len(data):,} bytes uncompressed, its header says "
                f"{chunk.uncompressed_size:,}"
            )
        if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
            raise RecordingError(f"{where}: CRC mismatch")
        return data

    def _cut_chunk_bytes(self, chunk: ChunkInfo, raw) -> bytes:
        """What can be decompressed of a chunk the file ends in: its completed zstd blocks (the
        message records cut at the end are left out by the readers)."""
        limit = min(chunk.uncompressed_size, MAX_CHUNK_BYTES)
        where = f"{self.name}: chunk at byte {chunk.offset:,}"
        if chunk.compression == "zstd":
            try:
                _check_frame(raw, limit)
            except (ValueError, zstandard.ZstdError) as exc:
                raise RecordingError(f"{where}: {exc}") from None
        data = inflate_cut(raw, chunk.compression, limit)
        if not data:
            raise RecordingError(f"{where}: cut before its first block")
        return data

    # -- metadata ------------------------------------------------------------------------------
    def _merge_session(self) -> None:
        session: dict[str, Any] = {}
        for name, data in self.metadata:
            if name not in (SESSION_METADATA, SESSION_END_METADATA):
                continue
            for k, v in data.items():
                try:
                    value: Any = json.loads(v)
                except (ValueError, RecursionError):  # not JSON, or nested too deep: the text
                    value = v
                if "." in k:  # "estimator_state.rig1" -> session["estimator_state"]["rig1"]
                    group, _, device = k.partition(".")
                    try:  # (a name made up in a file is no device of it)
                        wire.check_device(device)
                    except wire.WireError:
                        continue
                    slot = session.setdefault(group, {})
                    if isinstance(slot, dict):
                        slot[device] = value
                    continue
                session[k] = value
        self.session = session


def _check_frame(raw, size: int) -> None:
    """Raise ValueError if the zstd frame header in ``raw`` claims another uncompressed size
    than the chunk's ``size`` (a damaged frame header would have zstd allocate what it claims)."""
    claims = zstandard.get_frame_parameters(bytes(raw[:18])).content_size
    if claims != zstandard.CONTENTSIZE_UNKNOWN and claims != size:
        raise ValueError(f"its zstd frame claims {claims:,} bytes uncompressed, the chunk {size:,}")


def open_recording(path: str | os.PathLike[str], *, verify: bool = True) -> Recording:
    """Open an MCAP recording for reading; repair what can be repaired in memory.

    Parameters
    ----------
    path : path
        The file.
    verify : bool
        Decompress and CRC-check every chunk now, so that :attr:`Recording.problem` names any
        damaged one and the counts are exact. False trusts a valid summary (fast, for listings);
        a file without a valid summary is always checked.

    Returns
    -------
    Recording
        Close it (or use it as a context manager).

    Raises
    ------
    RecordingError
        If the file does not exist, is empty, is not MCAP, or holds no readable message
        structure; the message says what it is and how much could be recovered.
    """
    path = os.fspath(path)
    rec = Recording(path)
    if not os.path.exists(path):
        raise RecordingError(f"{path}: no such file")
    if os.path.isdir(path):
        raise RecordingError(f"{path}: is a folder, not an MCAP file")
    if special_file(path):
        raise RecordingError(f"{path}: {NOT_A_FILE}")
    try:
        fh = open(path, "rb")
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open: {exc.strerror}") from None
    try:
        size = os.fstat(fh.fileno()).st_size
        rec.size = size
        if size == 0:
            raise RecordingError(f"{rec.name}: the file is empty (0 bytes), not an MCAP recording")
        head = fh.read(64)
        if not head.startswith(MAGIC):
            if len(head) < 8 and MAGIC.startswith(head):
                raise RecordingError(
                    f"{rec.name}: only {size} bytes, cut before the end of the MCAP magic; "
                    "nothing can be recovered"
                )
            raise RecordingError(
                f"{rec.name}: not an MCAP file (no MCAP magic at the start: {_looks_like(head)})",
                looks_like_csv=looks_like_csv(head),
            )
        rec._fh = fh
        rec._mm = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
        _Scanner(rec, verify).run()
    except RecordingError:
        rec.close()
        fh.close()
        raise
    except Exception as exc:  # any parse failure we did not foresee: never a traceback
        rec.close()
        fh.close()
        raise RecordingError(
            f"{rec.name}: unreadable MCAP file ({type(exc).__name__}: {exc})"
        ) from None
    return rec


class _Scanner:
    """Walks a file's records and fills a :class:`Recording` (see :func:`open_recording`)."""

    def __init__(self, rec: Recording, verify: bool) -> None:
        self.rec = rec
        self.mm = rec._mm
        self.size = rec.size
        self.verify = verify
        self.notes: list[str] = []
        self.summary_stats: dict[int, int] | None = None
        self.summary_start: int | None = None
        self.data_end_seen = False
        self.footer_ok = False
        self.summary_damaged = False  # a summary there, but damaged (a note says how)
        self.tail: str | None = None  # what happened at the end of the data section
        self.lost_interval: tuple[int, int] | None = None
        self.corrupt_regions: list[tuple[int, int]] = []
        self.damaged_chunks: list[ChunkInfo] = []
        self.last_chunk_idx: dict[int, int] = {}  # chunk offset -> index (for message indexes)
        self.indexed: list[_IndexedChunk] = []  # the summary's chunk indexes, by offset
        self.indexed_starts: list[int] = []
        self.misplaced: list[tuple[ChunkInfo, str]] = []  # chunks read by the index: why

    # -- summary -------------------------------------------------------------------------------
    def read_footer(self) -> None:
        mm, size = self.mm, self.size
        if size < 8 + _FOOTER_LEN + 8 or mm[size - 8 : size] != MAGIC:
            return
        f = size - 8 - _FOOTER_LEN
        op, length = _RECORD.unpack_from(mm, f)
        if op != _OP_FOOTER or length != 20:
            return
        summary_start, summary_offset_start, crc = struct.unpack_from("<QQI", mm, f + 9)
        if summary_start == 0:
            self.footer_ok = True
            self.summary_start = f
            return
        if not 8 <= summary_start <= f:
            return
        if crc:
            calc = zlib.crc32(mm[summary_start:f])
            calc = zlib.crc32(mm[f : f + 1 + 8 + 8 + 8], calc)
            if calc != crc:
                self.notes.append("its summary section is damaged (CRC mismatch); rebuilt it")
                self.summary_damaged = True
                return
        try:
            self.parse_summary(summary_start, f)
        except (ValueError, UnicodeDecodeError, struct.error):
            self.notes.append("its summary section is damaged; rebuilt it")
            self.summary_damaged = True
            return
        self.footer_ok = True
        self.summary_start = summary_start
        self.rec.has_summary = True

    def parse_summary(self, start: int, stop: int) -> None:
        mm = self.mm
        p = start
        stats = None
        chunks: list[_IndexedChunk] = []
        while p < stop:
            if p + 9 > stop:
                raise ValueError("summary record cut")
            op, length = _RECORD.unpack_from(mm, p)
            q, p = p + 9, p + 9 + length
            if p > stop:
                raise ValueError("summary record cut")
            if op == _OP_SCHEMA:
                self.schema(_Buf(mm, q, p))
            elif op == _OP_CHANNEL:
                self.channel(_Buf(mm, q, p))
            elif op == _OP_CHUNK_INDEX:
                b = _Buf(mm, q, p)
                start_ns, end_ns, offset, length = b.u64(), b.u64(), b.u64(), b.u64()
                n = b.u32()
                b.need(n)
                idx = {}
                for _ in range(n // 10):
                    cid = b.u16()
                    idx[cid] = b.u64()
                b.u64()  # message_index_length
                compression = b.text()
                csize, usize = b.u64(), b.u64()
                if 8 <= offset and offset + length <= start and 0 <= csize <= length:
                    chunks.append(
                        _IndexedChunk(
                            start_ns, end_ns, offset, length, idx, compression, csize, usize
                        )
                    )
            elif op == _OP_STATISTICS:
                b = _Buf(mm, q, p)
                b.need(42)  # message, schema, channel, attachment, metadata, chunk counts; times
                b.p += 42
                n = b.u32()
                stats = {}
                for _ in range(n // 10):
                    cid = b.u16()
                    stats[cid] = b.u64()
        self.summary_stats = stats
        chunks.sort(key=lambda c: c.offset)
        self.indexed = [
            c
            for i, c in enumerate(chunks)
            if not i or c.offset >= chunks[i - 1].offset + chunks[i - 1].length
        ]  # overlapping entries (a damaged index): the first of them
        self.indexed_starts = [c.offset for c in self.indexed]

    # -- records -------------------------------------------------------------------------------
    def schema(self, b: _Buf) -> None:
        sid = b.u16()
        name = b.text()
        encoding = b.text()
        data = b.raw(b.u32())
        self.rec._schemas.setdefault(sid, (name, encoding, data))

    def channel(self, b: _Buf) -> None:
        cid = b.u16()
        sid = b.u16()
        topic = b.text()
        encoding = b.text()
        meta = b.string_map()
        if cid not in self.rec.channels:
            self.rec.channels[cid] = ChannelInfo(cid, topic, encoding, metadata=meta, schema_id=sid)

    def metadata(self, b: _Buf) -> None:
        name = b.text()
        self.rec.metadata.append((name, b.string_map()))

    def header(self, b: _Buf) -> None:
        self.rec.profile = b.text()
        self.rec.library = b.text()

    # -- the data section ------------------------------------------------------------------------
    def run(self) -> None:
        rec = self.rec
        self.read_footer()
        stop = self.summary_start if self.footer_ok and self.summary_start else self.size
        self.scan(8, stop)
        self.check_declared()
        if self.indexed:
            read = sorted((c.offset, c.data_offset + c.data_length) for c in rec.chunks)
            for ic in self.indexed:
                i = bisect.bisect_right(read, (ic.offset, 1 << 64))
                if not i or read[i - 1][1] <= ic.offset:  # not read, nor inside a chunk read
                    self.chunk_by_index(ic, "reading the file did not reach it")
            rec.chunks.sort(key=lambda c: c.offset)
        self.check_chunks()
        self.finish(stop)
        rec._merge_session()

    def scan(self, p: int, stop: int) -> None:
        mm = self.mm
        prev_chunk: ChunkInfo | None = None
        while p < stop:
            if p + 9 > stop:
                self.cut(p, stop, None)
                return
            op, length = _RECORD.unpack_from(mm, p)
            q = p + 9
            end = q + length
            if self.indexed and not (op == _OP_CHUNK and self.plausible_chunk(p, stop)):
                # (a well-formed chunk record is read as it is, whatever the index says)
                ic, nxt_start = self.indexed_near(p)
                if ic is not None and (p != ic.offset or op != _OP_CHUNK or end != p + ic.length):
                    # the summary's chunk index says a chunk is here, the record does not agree
                    if p != ic.offset:
                        why = f"the record before it runs into it (byte {p:,})"
                    elif op != _OP_CHUNK:
                        why = f"it does not start with a chunk record (opcode 0x{op:02x})"
                    else:
                        why = (
                            f"its record length ({9 + length:,} bytes) disagrees with the "
                            f"chunk index ({ic.length:,})"
                        )
                    prev_chunk = self.chunk_by_index(ic, why)
                    p = ic.offset + ic.length
                    continue
                if ic is None and nxt_start is not None and end > nxt_start:
                    # a damaged length: what follows up to the indexed chunk is skipped
                    prev_chunk = None
                    self.corrupt(p, nxt_start, "a record that runs into an indexed chunk")
                    p = nxt_start
                    continue
            if op not in _KNOWN_OPS and op < 0x80:
                prev_chunk = None
                nxt = self.resync(p + 1, stop)
                self.corrupt(p, nxt, f"an unknown record (opcode 0x{op:02x})")
                if nxt is None:
                    return
                p = nxt
                continue
            if end > stop:
                prev_chunk = None
                nxt = self.resync(p + 1, stop)
                if nxt is None:
                    self.cut(p, stop, op)
                    return
                self.corrupt(p, nxt, "a record whose length runs past the end")
                p = nxt
                continue
            if op != _OP_MESSAGE_INDEX:
                prev_chunk = None  # message indexes follow their chunk directly
            try:
                if op == _OP_CHUNK:
                    prev_chunk = self.chunk(p, q, end)
                elif op == _OP_MESSAGE_INDEX and prev_chunk is not None:
                    b = _Buf(mm, q, end)
                    cid = b.u16()
                    prev_chunk.counts.setdefault(cid, b.u32() // 16)
                elif op == _OP_HEADER:
                    self.header(_Buf(mm, q, end))
                elif op == _OP_SCHEMA:
                    self.schema(_Buf(mm, q, end))
                elif op == _OP_CHANNEL:
                    self.channel(_Buf(mm, q, end))
                elif op == _OP_MESSAGE:
                    if length >= 22:
                        self.rec._loose.append((q, length))
                elif op == _OP_METADATA:
                    self.metadata(_Buf(mm, q, end))
                elif op == _OP_DATA_END:
                    self.data_end_seen = True
                    if not self.footer_ok:
                        return  # the summary follows; without a valid footer it is not trusted
                elif op == _OP_FOOTER:
                    return
            except (ValueError, UnicodeDecodeError, struct.error):
                prev_chunk = None
                nxt = self.resync(p + 1, stop)
                self.corrupt(p, nxt, "a damaged record")
                if nxt is None:
                    return
                p = nxt
                continue
            p = end

    def chunk(self, p: int, q: int, end: int) -> ChunkInfo:
        b = _Buf(self.mm, q, end)
        start_ns, end_ns, usize, ucrc = _CHUNK_HEAD.unpack_from(self.mm, q)
        b.p += _CHUNK_HEAD.size
        compression = b.text()
        dlen = b.u64()
        b.need(dlen)
        info = ChunkInfo(p, b.p, dlen, compression, usize, ucrc, start_ns, end_ns)
        self.rec.chunks.append(info)
        return info

    def indexed_near(self, p: int) -> tuple[_IndexedChunk | None, int | None]:
        """The indexed chunk whose extent holds ``p`` (or None), and the offset of the next
        indexed chunk after ``p`` (or None)."""
        i = bisect.bisect_right(self.indexed_starts, p)
        ic = self.indexed[i - 1] if i else None
        if ic is not None and p >= ic.offset + ic.length:
            ic = None
        nxt = self.indexed_starts[i] if i < len(self.indexed_starts) else None
        return ic, nxt

    def chunk_by_index(self, ic: _IndexedChunk, why: str) -> ChunkInfo:
        """A chunk whose record is damaged, located by the summary's chunk index: its compressed
        bytes end the record, the CRC is the header's (if the header is damaged, the CRC check
        fails and the chunk is reported damaged)."""
        mm = self.mm
        crc_at = ic.offset + 9 + 24
        crc = _U32.unpack_from(mm, crc_at)[0] if crc_at + 4 <= self.size else 0
        info = ChunkInfo(
            ic.offset,
            ic.offset + ic.length - ic.compressed_size,
            ic.compressed_size,
            ic.compression,
            ic.uncompressed_size,
            crc,
            ic.start_ns,
            ic.end_ns,
            found="index",
        )
        for cid, off in ic.message_indexes.items():  # what it holds, if they are intact
            if 0 < off and off + 15 <= self.size and mm[off] == _OP_MESSAGE_INDEX:
                if _U16.unpack_from(mm, off + 9)[0] == cid:
                    info.counts[cid] = _U32.unpack_from(mm, off + 11)[0] // 16
        self.rec.chunks.append(info)
        self.misplaced.append((info, why))
        self.rec.intact = False
        return info

    def resync(self, p: int, stop: int) -> int | None:
        """The offset of the next plausible chunk record after a damaged stretch, or None.

        Not past the next chunk the summary indexes (it is read by the index if its record is
        damaged)."""
        mm = self.mm
        best = None
        if self.indexed:
            _, nxt = self.indexed_near(p)
            if nxt is not None and nxt < stop:
                stop = nxt
                best = nxt
        for marker in (b"\x04\x00\x00\x00zstd", b"\x00\x00\x00\x00", b"\x03\x00\x00\x00lz4"):
            i = p
            while best is None or i < best:
                i = mm.find(marker, i, stop if best is None else best)
                if i < 0:
                    break
                # the compression string's length follows opcode, length, 3 x u64 and a u32 crc
                start = i - 37
                i += 1
                if start < p or not self.plausible_chunk(start, stop):
                    continue
                best = start
                break
        return best

    def plausible_chunk(self, start: int, stop: int) -> bool:
        """Whether a well-formed chunk record starts at ``start``: its compressed bytes end
        where its length says the record ends."""
        mm = self.mm
        if start + 9 > stop or mm[start] != _OP_CHUNK:
            return False
        length = _U64.unpack_from(mm, start + 1)[0]
        if start + 9 + length > stop:
            return False
        try:
            b = _Buf(mm, start + 9, start + 9 + length)
            b.p += _CHUNK_HEAD.size
            b.text()
            dlen = b.u64()
        except (ValueError, UnicodeDecodeError):
            return False
        return b.p + dlen == start + 9 + length

    def corrupt(self, p: int, nxt: int | None, what: str) -> None:
        self.corrupt_regions.append((p, nxt if nxt is not None else self.size))
        self.rec.intact = False

    def cut(self, p: int, stop: int, op: int | None) -> None:
        """The data section ends inside a record at ``p``: the file was cut there."""
        self.rec.lost_bytes += stop - p
        self.rec.intact = False
        if op == _OP_CHUNK and p + 9 + 16 <= stop:
            start_ns, end_ns = struct.unpack_from("<QQ", self.mm, p + 9)
            if 0 < start_ns <= end_ns:
                self.lost_interval = (start_ns, end_ns)
            try:  # the completed zstd blocks of what was written of it can still be read
                b = _Buf(self.mm, p + 9, stop)
                b.need(_CHUNK_HEAD.size)
                _, _, usize, ucrc = _CHUNK_HEAD.unpack_from(self.mm, b.p)
                b.p += _CHUNK_HEAD.size
                compression = b.text()
                b.u64()
            except (ValueError, UnicodeDecodeError):
                compression = None
            if compression in ("zstd", "") and b.p < stop and 0 < start_ns <= end_ns:
                info = ChunkInfo(
                    p, b.p, stop - b.p, compression, usize, ucrc, start_ns, end_ns, found="cut"
                )
                self.rec.chunks.append(info)
        self.tail = "cut"

    # -- checking chunks -------------------------------------------------------------------------
    def check_declared(self) -> None:
        """Refuse the file (:class:`LimitError`) if its chunks (those read and those the summary
        indexes) declare more than ``limits.MAX_FILE_BYTES`` uncompressed, or more than
        ``limits.MAX_INFLATE_RATIO`` times the file's size, or one of them more than
        ``limits.MAX_CHUNK_BYTES``: before any is inflated."""
        name = self.rec.name
        sizes = {c.offset: c.uncompressed_size for c in self.indexed}
        cut = {c.offset for c in self.rec.chunks if c.found == "cut"}  # (its header may be too)
        sizes.update((c.offset, c.uncompressed_size) for c in self.rec.chunks)
        for offset in cut:
            sizes[offset] = min(sizes[offset], MAX_CHUNK_BYTES)
        for offset, size in sizes.items():
            if size > MAX_CHUNK_BYTES:
                raise LimitError(
                    f"{name}: chunk at byte {offset:,} declares {size:,} bytes uncompressed, "
                    f"more than the limit of {MAX_CHUNK_BYTES:,} (limits.MAX_CHUNK_BYTES)"
                )
        total = sum(sizes.values())
        if total > MAX_FILE_BYTES:
            raise LimitError(
                f"{name}: its chunks declare {total:,} bytes uncompressed, more than the limit "
                f"of {MAX_FILE_BYTES:,} for a file (limits.MAX_FILE_BYTES)"
            )
        if total > max(MAX_INFLATE_RATIO * self.size, INFLATE_FLOOR_BYTES):
            raise LimitError(
                f"{name}: its chunks declare {total:,} bytes uncompressed, more than "
                f"{MAX_INFLATE_RATIO} times the file's {self.size:,} bytes (limits."
                f"MAX_INFLATE_RATIO; recordings inflate 4 to 6 times)"
            )

    def check_chunks(self) -> None:
        rec = self.rec
        need_parse = self.summary_stats is None or not self.footer_ok
        whole = [c for c in rec.chunks if c.found != "cut"]
        last = whole[-1] if whole and not self.footer_ok else None  # its indexes may be cut
        for chunk in list(rec.chunks):
            if (
                not self.verify
                and not chunk.found
                and chunk is not last
                and chunk.counts
                and all(c in rec.channels for c in chunk.counts)
            ):
                # a quick look (a listing): counts from its message indexes, times from its
                # header, channels known; checked when read
                continue
            try:
                data = rec._chunk_bytes(chunk)
            except LimitError:
                raise
            except RecordingError as exc:
                chunk.ok = False
                chunk.error = str(exc).split(": ", 2)[-1]
                rec.intact = False
                if chunk.found == "cut":  # nothing of it could be decompressed: as before
                    rec.chunks.remove(chunk)
                    continue
                self.damaged_chunks.append(chunk)
                continue
            chunk.ok = True
            if need_parse or not chunk.counts or chunk.found:
                self.parse_chunk(chunk, data)

    def parse_chunk(self, chunk: ChunkInfo, data: bytes) -> None:
        counts: dict[int, int] = {}
        lo, hi = None, None
        p, end = 0, len(data)
        unpack_rec, unpack_msg = _RECORD.unpack_from, _MSG_HEAD.unpack_from
        while p + 9 <= end:
            op, length = unpack_rec(data, p)
            q = p + 9
            p = q + length
            if p > end:
                break
            if op == _OP_MESSAGE and length >= 22:
                cid, _, log_time, _ = unpack_msg(data, q)
                counts[cid] = counts.get(cid, 0) + 1
                lo = log_time if lo is None or log_time < lo else lo
                hi = log_time if hi is None or log_time > hi else hi
            elif op == _OP_CHANNEL:
                self.channel(_Buf(data, q, p))
            elif op == _OP_SCHEMA:
                self.schema(_Buf(data, q, p))
        chunk.counts = counts
        if lo is not None:
            chunk.start_ns, chunk.end_ns = lo, hi

    # -- the verdict ------------------------------------------------------------------------------
    def finish(self, stop: int) -> None:
        rec = self.rec
        for cid, ch in list(rec.channels.items()):
            if ch.schema_id and ch.schema_id in rec._schemas:
                name, encoding, data = rec._schemas[ch.schema_id]
                rec.channels[cid] = ChannelInfo(
                    ch.id,
                    ch.topic,
                    ch.message_encoding,
                    name,
                    encoding,
                    data,
                    ch.metadata,
                    ch.schema_id,
                )
        counts: dict[str, int] = {}
        by_channel: dict[int, int] = {}  # readable messages per channel id
        starts, ends = [], []
        for chunk in rec.chunks:
            if chunk.ok is False:
                continue
            n = 0
            for cid, c in chunk.counts.items():
                ch = rec.channels.get(cid)
                if ch is not None:
                    counts[ch.topic] = counts.get(ch.topic, 0) + c
                    by_channel[cid] = by_channel.get(cid, 0) + c
                    n += c
            if n:
                starts.append(chunk.start_ns)
                ends.append(chunk.end_ns)
        for offset, _ in rec._loose:
            cid, _, log_time, _ = _MSG_HEAD.unpack_from(rec._mm, offset)
            ch = rec.channels.get(cid)
            if ch is not None:
                counts[ch.topic] = counts.get(ch.topic, 0) + 1
                by_channel[cid] = by_channel.get(cid, 0) + 1
                starts.append(log_time)
                ends.append(log_time)
        rec.counts = counts
        rec.message_count = sum(counts.values())
        rec.start_ns = min(starts) if starts else 0
        rec.end_ns = max(ends) if ends else 0
        words: list[str] = []
        t0 = rec.start_ns
        if not self.footer_ok:
            rec.intact = False
            if not rec.message_count:
                words.append(
                    f"file was not closed properly (no summary) and holds no message "
                    f"({self.size:,} bytes)"
                )
            elif self.data_end_seen:
                if self.summary_damaged:  # full length: the note that follows says what
                    what = "file is complete"
                elif self.size >= 8 and self.mm[self.size - 8 : self.size] == MAGIC:
                    what = "file is complete but its footer is damaged"
                else:
                    what = "file was cut short in its summary section"
                words.append(f"{what}; all {rec.message_count:,} messages were read")
            else:
                lost = ""
                if self.lost_interval is not None and rec.message_count:
                    a, b = self.lost_interval
                    lost_s = max(0.0, (b - max(a, rec.end_ns)) / 1e9)
                    lost = f"; the last {lost_s:.1f} s were lost"
                elif rec.message_count:
                    lost = (
                        f"; anything received in the last ~{CHUNK_INTERVAL_S:g} s before it "
                        "stopped was lost"
                    )
                cut = [c for c in rec.chunks if c.found == "cut" and c.ok]
                if cut:
                    n_cut = sum(cut[0].counts.values())
                    lost += (
                        f" ({n_cut:,} messages recovered from the chunk the file ends in)"
                        if n_cut
                        else ""
                    )
                words.append(
                    "file was not closed properly (no summary): read "
                    f"{rec.message_count:,} messages up to t={_fmt_s(rec.end_ns - t0)} s{lost}"
                )
        words.extend(self.notes)
        read_back = [c for c, _ in self.misplaced if c.ok]
        if read_back:
            c0, why0 = next((c, w) for c, w in self.misplaced if c.ok)
            n_back = sum(sum(c.counts.values()) for c in read_back)
            words.append(
                f"{len(read_back)} chunk record(s) damaged (at byte {c0.offset:,}: {why0}) but "
                f"read where the summary's chunk index says, CRC checked: {n_back:,} messages "
                "recovered"
            )
        for c, why in self.misplaced:
            if not c.ok:
                c.error = f"{why}; read by the chunk index: {c.error}"
        if self.corrupt_regions:
            nbytes = sum(b - a for a, b in self.corrupt_regions)
            words.append(
                f"{len(self.corrupt_regions)} damaged stretch(es) of {nbytes:,} bytes skipped"
            )
        if self.damaged_chunks:
            lost_msgs = sum(sum(c.counts.values()) for c in self.damaged_chunks)
            if t0:  # times from the recording's start, a damaged first chunk included
                t0 = min(
                    [t0]
                    + [
                        c.start_ns
                        for c in self.damaged_chunks
                        if 0 < c.start_ns <= c.end_ns and 0 <= t0 - c.start_ns < 1e15
                    ]
                )
            spans = ", ".join(
                f"t={_fmt_s(c.start_ns - t0)}-{_fmt_s(c.end_ns - t0)} s"
                if t0 and c.start_ns >= t0 and c.end_ns - t0 < 1e15
                else f"byte {c.offset:,}"
                for c in self.damaged_chunks[:3]
            )
            more = "" if len(self.damaged_chunks) <= 3 else ", ..."
            n_txt = f" ({lost_msgs:,} messages)" if lost_msgs else ""
            words.append(
                f"{len(self.damaged_chunks)} damaged chunk(s){n_txt} skipped: {spans}{more} "
                f"({self.damaged_chunks[0].error})"
            )
        if self.summary_stats is not None and self.footer_ok:
            # what the summary counts against what can be read (and what is known lost)
            lost_by_channel: dict[int, int] = {}
            for c in self.damaged_chunks:
                for cid, k in c.counts.items():
                    lost_by_channel[cid] = lost_by_channel.get(cid, 0) + k
            off = []
            for cid in sorted(set(self.summary_stats) | set(by_channel)):
                want = self.summary_stats.get(cid, 0)
                got = by_channel.get(cid, 0)
                if want != got + lost_by_channel.get(cid, 0):
                    ch = rec.channels.get(cid)
                    off.append(
                        f"{ch.topic if ch else f'channel {cid}'}: {want:,} counted, {got:,} read"
                    )
            if off:
                expected = sum(self.summary_stats.values())
                more = "" if len(off) <= 3 else ", ..."
                words.append(
                    f"its summary counts {expected:,} messages, {rec.message_count:,} can be "
                    f"read ({', '.join(off[:3])}{more})"
                )
        if words:
            rec.intact = False
            rec.problem = "; ".join(words)
        if not rec.chunks and not rec._loose and not rec.metadata and not rec.channels:
            if rec.problem:
                raise RecordingError(f"{rec.name}: {rec.problem}; nothing could be recovered")


def _repair_messages(rec: Recording, unread: list[str]) -> Iterator[RecordedMessage]:
    """Every readable message of ``rec`` in file order; a chunk that fails now (it checked when
    the file was opened) is named in ``unread`` and skipped."""
    for chunk in rec.readable_chunks():
        try:
            msgs = rec.chunk_messages(chunk)
        except RecordingError as exc:
            unread.append(str(exc).split(": ", 1)[-1])
            continue
        yield from msgs
    for offset, length in rec._loose:
        m = rec._loose_message(offset, length)
        if m is not None:
            yield m


def problem_note(rec: Recording, path: str | os.PathLike[str]) -> str:
    """What the commands print of a damaged recording ``rec`` read from ``path``: its
    :attr:`Recording.problem` and the command that writes a fixed copy of it."""
    cmd = f"vdamp record --repair {shlex.quote(os.fspath(path))}"
    return f"{rec.name}: {rec.problem} ({cmd} writes a fixed copy)"


def repair_output(
    path: str | os.PathLike[str], output: str | os.PathLike[str] | None = None
) -> str:
    """The file :func:`repair` writes: ``output``, or ``<name>.repaired.mcap`` next to ``path``."""
    if output is not None:
        return os.fspath(output)
    path = os.fspath(path)
    stem = path[:-5] if path.lower().endswith(".mcap") else path
    return stem + ".repaired.mcap"


def repair_part(output: str) -> str:
    """The temporary file :func:`repair` writes and renames to ``output`` when complete."""
    return output + ".part"


def repair(
    path: str | os.PathLike[str], output: str | os.PathLike[str] | None = None, *, progress=False
) -> tuple[str, Recording]:
    """Write a fixed copy of a recording: every readable message, its channels and metadata.

    Parameters
    ----------
    path : path
        A recording, typically one whose recorder was killed.
    output : path, optional
        Where to write; default ``<name>.repaired.mcap`` next to ``path``. It must not exist.
    progress : bool
        Show a progress bar on stderr.

    Returns
    -------
    output, recording : str, Recording
        The path written and the (closed) recording that was read, whose ``problem`` says what
        was lost (also when fewer messages could be written than were counted) and whose
        ``written`` is the number of messages in the copy.
    """
    path = os.fspath(path)
    output = repair_output(path, output)
    if os.path.exists(output):
        raise RecordingError(f"{output}: already exists; choose another output")
    rec = open_recording(path)
    tmp = repair_part(output)
    try:
        from tqdm import tqdm

        with rec, open(tmp, "wb") as fh:
            w = RecordingWriter(fh, chunk_interval_s=float("inf"), fsync=False)
            session = next((d for n, d in rec.metadata if n == SESSION_METADATA), None)
            w.start(session)
            for name, data in rec.metadata:
                if name != SESSION_METADATA:
                    w.add_metadata(name, data)
            unread: list[str] = []
            with tqdm(
                total=rec.message_count,
                unit="msg",
                disable=not progress,
                file=sys.stderr,
                mininterval=0.5,
            ) as bar:
                for m in _repair_messages(rec, unread):
                    w.write(m.topic, m.data, m.log_time, m.publish_time)
                    bar.update()
            written = w.messages
            words = [rec.problem] if rec.problem else []
            if unread:
                words.append(f"{len(unread)} chunk(s) could not be read again ({unread[0]})")
            if written != rec.message_count:
                words.append(f"{written:,} of the {rec.message_count:,} messages were written")
            rec.problem = "; ".join(words) or None
            rec.written = written
            # after the messages, so that it counts what was written
            w.add_metadata(
                REPAIR_METADATA,
                {
                    "source": os.path.basename(path),
                    "problem": rec.problem or "none",
                    "messages": str(written),
                    "repaired_ns": str(time.time_ns()),
                },
            )
            w.finish()
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, output)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return output, rec
