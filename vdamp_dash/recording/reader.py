"""Reading MCAP recordings, whole or cut short: :func:`open_recording`, :class:`Recording`.

:func:`open_recording` reads any MCAP file with its own small parser (:mod:`.scanner`, which
also tells what is damaged) and returns a :class:`Recording`: its channels, its readable chunks,
its metadata (the session's, merged: :attr:`Recording.session`), and what was lost
(:attr:`Recording.problem`). The messages are read chunk by chunk, each checked against its
CRC and inflated within the caps of :mod:`vdamp_dash.limits` (:mod:`.inflate`). A file that is
not MCAP at all raises :class:`~.format.RecordingError` with what it looks like instead.
"""

from __future__ import annotations

import json
import mmap
import os
import zlib
from collections.abc import Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import IO, Any

import zstandard

from vdamp_dash import wire
from vdamp_dash.errors import NOT_A_FILE, special_file
from vdamp_dash.limits import MAX_CHUNK_BYTES
from vdamp_dash.recording.format import (
    _MSG_HEAD,
    _MSG_RECORD,
    _OP_MESSAGE,
    _RECORD,
    MAGIC,
    SESSION_END_METADATA,
    SESSION_METADATA,
    ChannelInfo,
    ChunkInfo,
    LimitError,
    RecordedMessage,
    RecordingError,
    _looks_like,
    looks_like_csv,
    topic_kind,
)
from vdamp_dash.recording.inflate import InflateLimitError, inflate, inflate_cut
from vdamp_dash.recording.scanner import _Scanner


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
            device, _ = topic_kind(topic)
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
