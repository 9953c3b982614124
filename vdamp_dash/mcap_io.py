"""Moved: the MCAP recordings' code is the package :mod:`vdamp_dash.recording`.

This module re-exports its names for the code and docs that import them from here:
the format (:mod:`vdamp_dash.recording.format`), the writer (:mod:`~vdamp_dash.recording.writer`),
the reader (:mod:`~vdamp_dash.recording.reader`), the damaged-file scanner
(:mod:`~vdamp_dash.recording.scanner`) and repair (:mod:`~vdamp_dash.recording.repair`).
"""

from __future__ import annotations

from vdamp_dash.recording.format import (
    CHUNK_INTERVAL_S,
    CHUNK_SIZE,
    EXTRA_TOPIC_KINDS,
    MAGIC,
    PROFILE,
    REPAIR_METADATA,
    SESSION_END_METADATA,
    SESSION_FORMAT,
    SESSION_METADATA,
    ChannelInfo,
    ChunkInfo,
    LimitError,
    RecordedMessage,
    RecordingError,
    _looks_like,
    int_field,
    looks_like_csv,
    stamp_of,
)
from vdamp_dash.recording.format import topic_kind as _topic_kind
from vdamp_dash.recording.reader import Recording, open_recording
from vdamp_dash.recording.repair import problem_note, repair, repair_output, repair_part
from vdamp_dash.recording.writer import RecordingWriter, is_disk_full

__all__ = [
    "CHUNK_INTERVAL_S",
    "CHUNK_SIZE",
    "EXTRA_TOPIC_KINDS",
    "MAGIC",
    "PROFILE",
    "REPAIR_METADATA",
    "SESSION_END_METADATA",
    "SESSION_FORMAT",
    "SESSION_METADATA",
    "ChannelInfo",
    "ChunkInfo",
    "LimitError",
    "RecordedMessage",
    "Recording",
    "RecordingError",
    "RecordingWriter",
    "_looks_like",
    "_topic_kind",
    "int_field",
    "is_disk_full",
    "looks_like_csv",
    "open_recording",
    "problem_note",
    "repair",
    "repair_output",
    "repair_part",
    "stamp_of",
]
