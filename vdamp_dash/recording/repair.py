"""Repairing a recording, and what the commands say of a damaged one.

:func:`repair` writes a fixed copy that every MCAP reader opens (every readable message, its
channels and metadata, and a :data:`~.format.REPAIR_METADATA` record), and says how many
messages it wrote; :func:`problem_note` is the line the commands print of a damaged file, with
the command that repairs it.
"""

from __future__ import annotations

import os
import shlex
import sys
import time
from collections.abc import Iterator

from vdamp_dash.recording.format import (
    REPAIR_METADATA,
    SESSION_METADATA,
    RecordedMessage,
    RecordingError,
)
from vdamp_dash.recording.reader import Recording, open_recording
from vdamp_dash.recording.writer import RecordingWriter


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
