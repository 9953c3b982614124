"""The recordings folder and uploads, for the dashboard's session browser.

:func:`list_recordings` (the recordings of one folder), :func:`resolve_recording` (a name from
a browser to a path in that folder, and nothing else) and :func:`validate_upload` (an uploaded
file checked and saved there), with the names an upload keeps (:func:`safe_name`) and shows
(:func:`shown_name`).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import os
import re
import tempfile
import unicodedata
from dataclasses import dataclass, field

from vdamp_dash.recording.format import MAGIC, RecordingError, _looks_like, looks_like_csv
from vdamp_dash.recording.reader import Recording, open_recording
from vdamp_dash.recording.recorder import recordings_folder

#: largest upload :func:`validate_upload` (and the dashboard's upload button) accepts (bytes)
MAX_UPLOAD_BYTES = 256 << 20
#: runs of characters an upload's name does not keep (\w is Unicode: letters, digits, "_")
_SAFE_NAME = re.compile(r"[^\w.-]+")


# --------------------------------------------------------------------------------------------
# The recordings folder
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RecordingInfo:
    """A recording in the recordings folder, as :func:`list_recordings` sees it.

    Attributes
    ----------
    name : str
        File name (no folder).
    path : str
    size : int
        Bytes.
    start : datetime or None
        UTC time of the first message (None without messages).
    duration_s : float
    devices : list of str
    counts : dict of str to int
        Messages per kind (``sample``, ``estimate``, ...), all devices together.
    messages : int
    intact : bool
        Closed properly and undamaged.
    problem : str or None
        What is wrong with it (e.g. a recording still being written, or a crashed one).
    mtime : float
        The file's modification time when listed.
    """

    name: str
    path: str
    size: int
    start: dt.datetime | None
    duration_s: float
    devices: list[str] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    messages: int = 0
    intact: bool = True
    problem: str | None = None
    mtime: float = 0.0


def _info(rec: Recording) -> RecordingInfo:
    kinds: dict[str, int] = {}
    for topic, n in rec.counts.items():
        parts = topic.split("/")
        kind = parts[-1] if len(parts) > 2 else topic
        kind = "config" if topic.endswith("/estimator/config") else kind
        kinds[kind] = kinds.get(kind, 0) + n
    start = dt.datetime.fromtimestamp(rec.start_ns / 1e9, tz=dt.UTC) if rec.message_count else None
    return RecordingInfo(
        rec.name,
        rec.path,
        rec.size,
        start,
        rec.duration_s,
        rec.devices,
        kinds,
        rec.message_count,
        rec.intact,
        rec.problem,
    )


def list_recordings(
    folder: str | os.PathLike[str] | None = None,
    cache: dict[str, tuple[int, int, RecordingInfo]] | None = None,
) -> list[RecordingInfo]:
    """The ``*.mcap`` files directly in ``folder`` (default :func:`recordings_folder`), newest
    first. Sub-folders and symbolic links are not followed; an unreadable file is listed with its
    ``problem``.

    ``cache`` (path -> (size, mtime_ns, info)), kept by the caller from one listing to the next:
    a file whose size and mtime are those cached is not opened again (a file without a summary
    is read whole to be listed), and the files gone are dropped from it."""
    folder = recordings_folder(folder)
    out: list[RecordingInfo] = []
    try:
        entries = list(os.scandir(folder))
    except FileNotFoundError:
        return []
    seen: set[str] = set()
    for entry in entries:
        if not entry.name.lower().endswith(".mcap") or entry.name.startswith("."):
            continue
        if entry.is_symlink() or not entry.is_file(follow_symlinks=False):
            continue
        try:
            st = entry.stat(follow_symlinks=False)
        except FileNotFoundError:  # gone meanwhile
            continue
        seen.add(entry.path)
        hit = None if cache is None else cache.get(entry.path)
        if hit is not None and hit[:2] == (st.st_size, st.st_mtime_ns):
            out.append(hit[2])
            continue
        try:
            with open_recording(entry.path, verify=False) as rec:
                info = _info(rec)
        except RecordingError as exc:
            info = RecordingInfo(
                entry.name, entry.path, st.st_size, None, 0.0, intact=False, problem=str(exc)
            )
        info = dataclasses.replace(info, mtime=st.st_mtime)
        if cache is not None:
            cache[entry.path] = (st.st_size, st.st_mtime_ns, info)
        out.append(info)
    if cache is not None:
        for path in set(cache) - seen:
            del cache[path]
    out.sort(key=lambda i: i.start.timestamp() if i.start else i.mtime, reverse=True)
    return out


def resolve_recording(name: str, folder: str | os.PathLike[str] | None = None) -> str:
    """The path of recording ``name`` in ``folder``; ValueError for anything else.

    ``name`` must be a plain file name (no folder part, no ``..``) of a regular ``.mcap`` file
    that is directly in the folder, so a name from a browser cannot reach any other file.
    """
    folder = recordings_folder(folder)
    if (
        not isinstance(name, str)
        or not name
        or name != os.path.basename(name)
        or "/" in name
        or "\\" in name
        or name in (".", "..")
        or "\0" in name
    ):
        raise ValueError(f"{name!r}: not a recording name (a file name without a folder)")
    if not name.lower().endswith(".mcap"):
        raise ValueError(f"{name!r}: not an .mcap file")
    path = os.path.join(folder, name)
    real_folder = os.path.realpath(folder)
    if os.path.dirname(os.path.realpath(path)) != real_folder or os.path.islink(path):
        raise ValueError(f"{name!r}: not a recording of {folder}")
    if not os.path.isfile(path):
        raise ValueError(f"{name!r}: no such recording in {folder}")
    return path


#: Unicode's Default_Ignorable_Code_Point ranges (DerivedCoreProperties.txt): characters that
#: show as nothing, some of them letters (U+3164 HANGUL FILLER) or marks (U+FE0F), so a name
#: holding them would look like another one on the page
_IGNORABLE = (
    (0x00AD, 0x00AD), (0x034F, 0x034F), (0x061C, 0x061C), (0x115F, 0x1160), (0x17B4, 0x17B5),
    (0x180B, 0x180F), (0x200B, 0x200F), (0x202A, 0x202E), (0x2060, 0x206F), (0x3164, 0x3164),
    (0xFE00, 0xFE0F), (0xFEFF, 0xFEFF), (0xFFA0, 0xFFA0), (0xFFF0, 0xFFF8), (0x1BCA0, 0x1BCA3),
    (0x1D173, 0x1D17A), (0xE0000, 0xE0FFF),
)  # fmt: skip


def _ignorable(c: str) -> bool:
    o = ord(c)
    return any(lo <= o <= hi for lo, hi in _IGNORABLE)


def _last_part(name: str) -> str:
    """The last path part of an upload's name (``/`` or ``\\`` separated), NFC-normalised."""
    return os.path.basename(unicodedata.normalize("NFC", str(name)).replace("\\", "/"))


def safe_name(name: str) -> str:
    """The file name an upload named ``name`` is saved as: its last path part, ending in ``.mcap``.

    Kept are Unicode letters and digits (``str.isalnum``: ``Dämpfer``, ``测量``), the combining
    marks that follow them (the vowel signs of ``हिन्दी``), ``.``, ``_`` and ``-``; every run of
    anything else (spaces, quotes, path separators, control and format characters such as U+202E,
    and characters that show as nothing, such as U+3164 HANGUL FILLER, which Unicode counts as a
    letter) becomes one ``_``. The name is NFC-normalised first and loses leading and trailing ``._-`` (no
    hidden or dot names); its stem is cut to 100 characters and 200 bytes of UTF-8 (file systems
    allow 255); an empty stem is ``upload``.
    """
    base = _last_part(name)
    stem = base[:-5] if base[-5:].lower() == ".mcap" else base
    stem = "".join("\0" if _ignorable(c) else c for c in stem)  # (NUL: replaced below)

    def keep_marks(m: re.Match[str]) -> str:  # the marks that go with the letter before them
        run, k = m.group(), 0
        if m.start() and m.string[m.start() - 1].isalnum():
            while k < len(run) and unicodedata.category(run[k]).startswith("M"):
                k += 1
        return run[:k] + ("_" if k < len(run) else "")

    stem = _SAFE_NAME.sub(keep_marks, stem).lstrip("._-")[:100]
    stem = stem.encode()[:200].decode("utf-8", "ignore").rstrip("._-") or "upload"
    return stem + ".mcap"


def shown_name(name: str) -> str:
    """An upload's name as its errors show it: as the user sent it (``data.csv``, not the
    ``data.csv.mcap`` it would be saved as), its last path part, with control and invisible
    characters (a U+202E that turns the text around) as ``?`` and cut to 100 characters."""
    base = _last_part(name)
    base = "".join(
        "?" if _ignorable(c) or unicodedata.category(c) in ("Cc", "Cf", "Zl", "Zp") else c
        for c in base
    )
    return (base[:99] + "…" if len(base) > 100 else base) or "upload"


def binary_size(n: int) -> str:
    """A size in binary units, as the upload limit is spelled everywhere: ``256 MiB``, ``1 GiB``,
    ``300.5 MiB``, ``2.0 KiB``, ``512 B`` (a whole number of the unit has no decimals)."""
    for unit, shift in (("GiB", 30), ("MiB", 20), ("KiB", 10)):
        if n >= 1 << shift:
            whole = n % (1 << shift) == 0
            return f"{n / (1 << shift):.{0 if whole else 1}f} {unit}"
    return f"{n} B"


def check_upload_size(name: str, size: int, max_bytes: int = MAX_UPLOAD_BYTES) -> None:
    """Raise ValueError if an upload of ``size`` bytes is empty or over ``max_bytes``: the
    check the dashboard makes as soon as a tab announces an upload, before its data arrive,
    and :func:`validate_upload` again on the data."""
    shown = shown_name(name)
    if size <= 0:
        raise ValueError(f"{shown}: the file is empty")
    if size > max_bytes:
        raise ValueError(
            f"{shown}: {binary_size(size)} ({size:,} bytes), more than the limit of "
            f"{binary_size(max_bytes)}"
        )


def validate_upload(
    name: str,
    data: bytes,
    max_bytes: int = MAX_UPLOAD_BYTES,
    folder: str | os.PathLike[str] | None = None,
) -> tuple[str, str | None]:
    """Check an uploaded recording and save it in the recordings folder.

    Checks that it is not empty and at most ``max_bytes``, starts with the MCAP magic, and can be
    read (a recording cut short or damaged is accepted: it is read up to where it ends, damaged
    chunks skipped). The file is saved under :func:`safe_name` of ``name`` (with ``-2``, ``-3``,
    ... if taken); nothing is written when a check fails.

    Returns
    -------
    path : str
        Where it was saved.
    problem : str or None
        What :func:`open_recording` found wrong with it and what was lost
        (:attr:`Recording.problem`, e.g. ``"file was not closed properly (no
        summary): read 2,892 messages up to t=1.4 s; the last 0.1 s were lost"``); None when it
        is intact.

    Raises
    ------
    ValueError
        Naming what is wrong, with the name as uploaded (:func:`shown_name`), e.g.
        ``"notes.mcap: not an MCAP file (no MCAP magic at the
        start: it looks like text ('hello'))"``.
    """
    shown = shown_name(name)
    if not isinstance(data, bytes | bytearray | memoryview):
        raise ValueError(f"{shown}: the upload must be bytes, got {type(data).__name__}")
    data = bytes(data)
    check_upload_size(name, len(data), max_bytes)
    if not data.startswith(MAGIC):
        hint = ""
        if looks_like_csv(data[:64]):
            hint = "; stream a CSV log with vdamp play-csv FILE --device D, and Record records it"
        raise ValueError(
            f"{shown}: not an MCAP file (no MCAP magic at the start: "
            f"{_looks_like(data[:64])}){hint}"
        )
    folder = recordings_folder(folder)
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".upload-", suffix=".part", dir=folder)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        try:
            with open_recording(tmp) as rec:
                if not rec.message_count:
                    raise ValueError(f"{shown}: the recording holds no message")
                problem = None if rec.intact else rec.problem or "damaged"
        except RecordingError as exc:
            raise ValueError(f"{shown}: {str(exc).split(': ', 1)[-1]}") from None
        saved = safe_name(name)
        stem = saved[:-5]
        n = 1
        while True:
            path = os.path.join(folder, saved if n == 1 else f"{stem}-{n}.mcap")
            try:
                os.link(tmp, path)  # fails if the name is taken: never overwrites
                break
            except FileExistsError:
                n += 1
            except OSError:  # no hard links on this file system
                if not os.path.exists(path):
                    os.replace(tmp, path)
                    break
                n += 1
        return path, problem
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
