"""The damaged-file scanner: walk an MCAP file record by record and say what was lost.

:class:`_Scanner` fills a :class:`~.reader.Recording` for :func:`~.reader.open_recording`. It
walks the data section record by record, so it reads a file that has no summary (the recorder
was killed), a file cut at any byte, and a file with damaged chunks (checked against their
CRC); it says what was lost in :attr:`Recording.problem`, e.g. ``file was not closed properly
(no summary): read 12,345 messages up to t=41.2 s; the last 0.4 s were lost``. When the file
has a valid summary, its chunk indexes are checked against the records found: a chunk whose
record is damaged (opcode, length) is read where the index says its compressed bytes are, and
kept when its CRC checks (else named as damaged, with the time span and message count of the
index); the summary's statistics are checked against the messages that can be read. Of a chunk
the file was cut in, the completed zstd blocks are read.
"""

from __future__ import annotations

import bisect
import struct
import zlib
from typing import TYPE_CHECKING

from vdamp_dash.limits import (
    INFLATE_FLOOR_BYTES,
    MAX_CHUNK_BYTES,
    MAX_FILE_BYTES,
    MAX_INFLATE_RATIO,
)
from vdamp_dash.recording.format import (
    _CHUNK_HEAD,
    _FOOTER_LEN,
    _KNOWN_OPS,
    _MSG_HEAD,
    _OP_CHANNEL,
    _OP_CHUNK,
    _OP_CHUNK_INDEX,
    _OP_DATA_END,
    _OP_FOOTER,
    _OP_HEADER,
    _OP_MESSAGE,
    _OP_MESSAGE_INDEX,
    _OP_METADATA,
    _OP_SCHEMA,
    _OP_STATISTICS,
    _RECORD,
    _U16,
    _U32,
    _U64,
    CHUNK_INTERVAL_S,
    MAGIC,
    ChannelInfo,
    ChunkInfo,
    LimitError,
    RecordingError,
    _fmt_s,
    _IndexedChunk,
)

if TYPE_CHECKING:
    from vdamp_dash.recording.reader import Recording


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
