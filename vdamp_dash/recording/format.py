"""The MCAP format of vdamp recordings: constants, record layouts, the records' types, errors.

The opcodes and little-endian layouts of the MCAP records the reader parses
(https://mcap.dev/spec), the names of vdamp's metadata records, the chunking of the writer,
:class:`RecordedMessage` and the channel and chunk descriptions a :class:`~.reader.Recording`
holds; :class:`RecordingError` for a file that cannot be read; and the cheap readers of a
payload's top-level integers (:func:`int_field`, :func:`stamp_of`).
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import NamedTuple

from vdamp_dash import wire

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


def topic_kind(topic: str) -> tuple[str | None, str | None]:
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
