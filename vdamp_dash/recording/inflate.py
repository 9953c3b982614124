"""Decompressing an MCAP chunk within :data:`~vdamp_dash.limits.MAX_CHUNK_BYTES`, however its
sizes lie.

A chunk record declares its uncompressed size; a zstd frame may declare one too, or none. A
file of 96 KB can hold chunks that inflate to gigabytes, and a decompressor given the whole
chunk at once allocates what it is told and inflates all of it. :func:`inflate` refuses a chunk
that declares more than the cap before it inflates anything, then reads it through the
compression's own streaming decompressor (zstandard's ``stream_reader``, lz4's
``LZ4FrameDecompressor`` with ``max_length``), which never produces more than asked for: the
declared size and one byte, so a chunk whose declared size lies is stopped there (and the file
checks the declared sizes against its caps before any chunk is inflated: ``scanner``).
"""

from __future__ import annotations

from collections.abc import Callable

import zstandard

from vdamp_dash.limits import MAX_CHUNK_BYTES


class InflateLimitError(ValueError):
    """A chunk (or file) would decompress to more than its cap."""


def _reader(raw, compression: str) -> Callable[[int], bytes]:
    """``read(n)``: the next at most ``n`` uncompressed bytes of ``raw`` (b"" at its end)."""
    if compression == "zstd":
        stream = zstandard.ZstdDecompressor().stream_reader(raw, read_across_frames=True)
        return stream.read
    if compression == "lz4":
        try:
            import lz4.frame  # type: ignore[import-not-found]
        except ImportError:
            raise ValueError("lz4 compression needs the lz4 package") from None
        d = lz4.frame.LZ4FrameDecompressor()
        pending = [bytes(raw)]

        def read(n: int) -> bytes:
            if d.eof:
                return b""
            data = pending.pop() if pending else b""
            return d.decompress(data, max_length=n)

        return read
    if compression == "":
        view = memoryview(raw)
        at = [0]

        def read(n: int) -> bytes:
            piece = bytes(view[at[0] : at[0] + n])
            at[0] += len(piece)
            return piece

        return read
    raise ValueError(f"unknown compression {compression!r}")


def inflate(raw, compression: str, declared: int, cap: int = MAX_CHUNK_BYTES) -> bytes:
    """The uncompressed bytes of a chunk's ``raw`` data, ``declared`` long by its header.

    Returns what it inflates to, at most ``declared`` bytes (a shorter result than declared is
    a damaged chunk: the caller compares the lengths).

    Raises
    ------
    InflateLimitError
        If ``declared`` is over ``cap`` (nothing is inflated), or the data inflate past
        ``declared`` (inflating stops one byte past it).
    ValueError, zstandard.ZstdError, RuntimeError
        If the data cannot be decompressed.
    """
    if declared > cap:
        raise InflateLimitError(
            f"declares {declared:,} bytes uncompressed, more than the limit of {cap:,} "
            "(limits.MAX_CHUNK_BYTES)"
        )
    read = _reader(raw, compression)
    parts: list[bytes] = []
    got = 0
    while got <= declared:  # (a short read: on; past the declared size: one byte, to know)
        piece = read(min(1 << 20, declared + 1 - got) if got < declared else 1)
        if not piece:
            break
        parts.append(piece)
        got += len(piece)
    if got > declared:
        raise InflateLimitError(
            f"inflates to more than the {declared:,} bytes it declares (a decompression bomb, or "
            "a damaged size: not inflated further)"
        )
    return parts[0] if len(parts) == 1 else b"".join(parts)


def inflate_cut(raw, compression: str, limit: int) -> bytes:
    """What can be inflated of a chunk the file ends in, at most ``limit`` bytes (its declared
    size, within the cap): the completed blocks; b"" if none."""
    read = _reader(raw, compression)
    parts: list[bytes] = []
    got = 0
    try:
        while got < limit:
            piece = read(min(1 << 17, limit - got))
            if not piece:
                break
            parts.append(piece)
            got += len(piece)
    except (zstandard.ZstdError, RuntimeError):  # keep what came before
        pass
    return b"".join(parts)
