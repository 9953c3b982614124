"""Writing crash-safe MCAP recordings: :class:`RecordingWriter`.

It wraps the ``mcap`` package's :class:`mcap.writer.Writer`: one channel per key expression (the
topic), message encoding ``json``, schema encoding ``jsonschema`` with the wire's shipped
schemas, zstd chunks, message and chunk indexes, a summary. The writer closes a chunk at least
every ``chunk_interval_s`` (0.5 s; ``Writer.flush()`` ends a chunk early), then flushes and
``fsync``\\ s the file, so a recorder killed with SIGKILL, or a machine losing power, leaves a
file whose every closed chunk is on disk: at most the last ``chunk_interval_s`` of messages,
plus the chunk being written, are lost.

Times are integer nanoseconds: ``log_time`` is when the recorder received a message,
``publish_time`` the message's own ``stamp_ns`` when it has one.
"""

from __future__ import annotations

import errno
import io
import os
import time
from collections.abc import Mapping
from typing import IO

from mcap.writer import CompressionType, IndexType, Writer

from vdamp_dash import wire
from vdamp_dash.recording.format import (
    CHUNK_INTERVAL_S,
    CHUNK_SIZE,
    PROFILE,
    SESSION_END_METADATA,
    SESSION_METADATA,
    topic_kind,
)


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
        device, kind = topic_kind(topic)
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
        self._writer.flush()  # mcap's way to end a chunk early (it also flushes the stream)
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
