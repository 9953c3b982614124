"""``vdamp replay``: republish a recording on Zenoh; :class:`ReplayController` for the dashboard.

A replay publishes every recorded message on its key expression (the MCAP topic), payload bytes
unchanged and in the recorded order, encoding ``application/json``, with the recorded timing
(``log_time`` deltas divided by the speed; speed 0 is as fast as possible). The dashboard then
shows it as it would a live session. It publishes only keys under ``vdamp/**``, and no control
messages (references, estimator configs, the simulator's excitation and controller mode:
:data:`CONTROL_SUFFIXES`) unless asked (``--with-control``), so that a recording never drives a
live device.

Re-estimation: the controller can also run the estimator on the replayed samples
(:class:`vdamp_dash.mcap_estimate.Reestimator`) and publish its estimates on
``vdamp/D/reestimate`` (same payload as ``vdamp/D/estimate``), so the dashboard can draw them
beside the recorded ones. With the recorded parameters, state and configs it reproduces the
recorded estimates; with other parameters it shows what they would have given.

Also here, for the dashboard's file handling: :func:`list_recordings` (the recordings of one
folder), :func:`resolve_recording` (a name from a browser to a path in that folder, and nothing
else) and :func:`validate_upload` (an uploaded file checked and saved there).

Seeking in a replay with re-estimation continues the recursion from a checkpoint taken while
playing (every :data:`CHECKPOINT_EVERY` chunks) and runs it, without publishing, up to the new
position, so the re-estimates after a seek are the same as without it.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import datetime as dt
import json
import os
import re
import sys
import tempfile
import threading
import time
import unicodedata
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from estimator import EstimatorParams
from vdamp_dash import mcap_io, wire
from vdamp_dash.errors import CliError, recording_error
from vdamp_dash.mcap_estimate import Reestimator, gc_paused, recorded_params
from vdamp_dash.recorder import recordings_folder

HELP = "replay an MCAP recording on Zenoh with its recorded timing (and re-estimate it)"

#: key of the re-estimates of device D: ``vdamp/D/reestimate``
REESTIMATE_SUFFIX = wire.REESTIMATE_SUFFIX
#: a checkpoint of the re-estimation every this many chunks (0.5 s each): seeks replay <= 10 s
CHECKPOINT_EVERY = 20
#: largest upload :func:`validate_upload` (and the dashboard's upload button) accepts (bytes)
MAX_UPLOAD_BYTES = 256 << 20
#: runs of characters an upload's name does not keep (\w is Unicode: letters, digits, "_")
_SAFE_NAME = re.compile(r"[^\w.-]+")


def reestimate_key(device: str) -> str:
    """``vdamp/<device>/reestimate``: where a replay publishes its re-estimates."""
    return wire.reestimate_key(device)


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


def _info(rec: mcap_io.Recording) -> RecordingInfo:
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
            with mcap_io.open_recording(entry.path, verify=False) as rec:
                info = _info(rec)
        except mcap_io.RecordingError as exc:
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
        What :func:`vdamp_dash.mcap_io.open_recording` found wrong with it and what was lost
        (:attr:`vdamp_dash.mcap_io.Recording.problem`, e.g. ``"file was not closed properly (no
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
    if not data.startswith(mcap_io.MAGIC):
        hint = ""
        if mcap_io.looks_like_csv(data[:64]):
            hint = "; stream a CSV log with vdamp play-csv FILE --device D, and Record records it"
        raise ValueError(
            f"{shown}: not an MCAP file (no MCAP magic at the start: "
            f"{mcap_io._looks_like(data[:64])}){hint}"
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
            with mcap_io.open_recording(tmp) as rec:
                if not rec.message_count:
                    raise ValueError(f"{shown}: the recording holds no message")
                problem = None if rec.intact else rec.problem or "damaged"
        except mcap_io.RecordingError as exc:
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


# --------------------------------------------------------------------------------------------
# The controller
# --------------------------------------------------------------------------------------------


@dataclass
class _Clock:
    """Where the replay's timing is anchored: the wall time of the message at ``rel``."""

    timing: int = -1  # the controller's timing revision the anchor belongs to
    wall: float = 0.0
    rel: int = 0


def remap_topic(topic: str, remap: Mapping[str, str]) -> tuple[str, str | None]:
    """``(key to publish on, new device name or None)`` for a recorded ``topic``."""
    prefix, _, rest = topic.partition("/")
    device, _, tail = rest.partition("/")
    new = remap.get(device) if prefix == wire.PREFIX and tail else None
    if new is None:
        return topic, None
    return f"{wire.PREFIX}/{new}/{tail}", new


class _StatusRenamer:
    """A publisher that rewrites the ``device`` of the statuses it puts (see ``remap``)."""

    def __init__(self, pub: Any, device: str) -> None:
        self._pub, self._device = pub, device

    def put(self, data: bytes) -> None:
        try:
            obj = json.loads(data)
        except (ValueError, RecursionError):  # not a status: published as recorded
            obj = None
        if isinstance(obj, dict) and "device" in obj:
            obj["device"] = self._device
            data = json.dumps(obj, separators=(",", ":")).encode()
        self._pub.put(data)

    def undeclare(self) -> None:
        self._pub.undeclare()


#: the key suffixes of control messages (``vdamp/D/<suffix>``), replayed only with control
CONTROL_SUFFIXES = (
    "/reference", "/estimator/config", "/" + wire.EXCITATION_SUFFIX, "/" + wire.CONTROLLER_SUFFIX
)  # fmt: skip


def _unplayable(
    channel: mcap_io.ChannelInfo, remap: Mapping[str, str], with_control: bool = False
) -> str | None:
    """Why a recorded channel cannot (or may not) be replayed on Zenoh as vdamp publishes, or
    None."""
    if not channel.topic.startswith(wire.PREFIX + "/"):
        return f"not under {wire.PREFIX}/** (a replay publishes vdamp's keys only)"
    if not with_control and channel.topic.endswith(CONTROL_SUFFIXES):
        return "a control message (it could drive a live device); replayed with --with-control"
    if channel.message_encoding != "json":
        return f"its messages are {channel.message_encoding or 'of no stated encoding'}, not JSON"
    key = remap_topic(channel.topic, remap)[0]
    if "*" in key or "$" in key:
        return "a wildcard is no key to publish on"
    try:
        import zenoh

        zenoh.KeyExpr(key)
    except zenoh.ZError as exc:
        return f"not a Zenoh key expression ({str(exc).split(':')[0]})"
    return None


class ReplayController:
    """Play a recording on a Zenoh session from its own thread: play, pause, seek, speed, loop.

    Parameters
    ----------
    session : zenoh.Session
        Where to publish (the controller declares publishers on it and undeclares them on
        :meth:`close`; it never closes the session).
    reestimate : bool or EstimatorParams, optional
        None/False: no re-estimation. True: re-estimate with the recorded parameters, state and
        configs (reproduces the recorded estimates). EstimatorParams: re-estimate with these from
        a fresh state, recorded configs ignored.
    kinds : iterable of str, optional
        Publish only these message kinds (:data:`vdamp_dash.wire.KINDS`); default all.
    devices : iterable of str, optional
        Publish (and re-estimate) only these devices; default all.
    remap : mapping of str to str, optional
        Publish device ``D``'s messages as device ``remap[D]`` (``vdamp/D/...`` becomes
        ``vdamp/<remap[D]>/...``), so that a replay does not mix with a live device of the same
        name. Payloads are unchanged except the ``device`` of statuses, which names the new one.
    on_end : callable, optional
        Called (from the replay thread) when the end of the range is reached without ``loop``.
    with_control : bool
        Also publish the recorded control messages (references, estimator configs, excitation:
        :data:`CONTROL_SUFFIXES`); default False, so a recording cannot drive a live device.

    Attributes
    ----------
    published : int
        Messages published (recorded and re-estimated) since the last :meth:`load`.
    """

    def __init__(
        self,
        session: Any,
        *,
        reestimate: bool | EstimatorParams | None = None,
        kinds: Iterable[str] | None = None,
        devices: Iterable[str] | None = None,
        remap: Mapping[str, str] | None = None,
        on_end: Callable[[], None] | None = None,
        with_control: bool = False,
    ) -> None:
        self._with_control = bool(with_control)
        self._remap = dict(remap or {})
        for old, new in self._remap.items():
            wire.check_device(old)
            wire.check_device(new)
        self._session = session
        self._cv = threading.Condition()
        self._rec: mcap_io.Recording | None = None
        self._old: list[mcap_io.Recording] = []
        self._gen = 0
        self._playing = False
        self._speed = 1.0
        self._timing = 0  # bumped when the speed changes
        self._passes = 1  # the pass of a loop being played (1 for the first)
        self._loop = False
        self._pos_ns = 0  # from the recording's first message; written by the replay thread
        self._start_at: int | None = None  # where the next generation starts (a seek)
        self._start_ns = 0
        self._end_ns: int | None = None
        self._reestimate: bool | EstimatorParams | None = reestimate or None
        self._kinds = None if kinds is None else set(kinds)
        self._devices = None if devices is None else set(devices)
        self._on_end = on_end
        self._closed = False
        self._publishers: dict[str, Any] = {}
        self._checkpoints: dict[int, Any] = {}
        self._recorded: dict[str, EstimatorParams] | None = None
        self._recorded_topics: dict[str, bool] = {}  # recorded topic -> whether it is replayed
        self._unplayable: dict[str, str] = {}  # recorded topic -> why it is not replayed
        self._error: str | None = None
        self._ended = False
        self.published = 0
        self.reestimated = 0
        self._thread = threading.Thread(target=self._worker, name="vdamp-replay", daemon=True)
        self._thread.start()

    # -- properties ---------------------------------------------------------------------------
    @property
    def recording(self) -> mcap_io.Recording | None:
        """The loaded recording (its ``problem`` says what was lost if it was damaged)."""
        return self._rec

    @property
    def duration_s(self) -> float:
        return self._rec.duration_s if self._rec is not None else 0.0

    @property
    def position_s(self) -> float:
        """Where the replay is, in s from the recording's start."""
        at = self._start_at
        return (at if at is not None else self._pos_ns) / 1e9

    @property
    def unplayable(self) -> dict[str, str]:
        """Topics of the loaded recording that are not replayed, and why (not JSON, or not a
        key expression one can publish on)."""
        return dict(self._unplayable)

    @property
    def playing(self) -> bool:
        return self._playing

    @property
    def ended(self) -> bool:
        """Whether the replay reached the end of its range (and stopped there)."""
        return self._ended

    @property
    def error(self) -> str | None:
        """Why the replay thread stopped, if it did on an error (e.g. a damaged chunk)."""
        return self._error

    @property
    def speed(self) -> float:
        """Replay speed: 1 is real time, 2 twice as fast, 0 as fast as possible."""
        return self._speed

    @speed.setter
    def speed(self, value: float) -> None:
        value = float(value)
        if not value >= 0 or value == float("inf"):
            raise ValueError(f"speed: must be a finite number >= 0, got {value!r}")
        with self._cv:
            self._speed = value
            self._timing += 1
            self._cv.notify_all()

    @property
    def loop(self) -> bool:
        """Start again at the start of the range when the end is reached."""
        return self._loop

    @property
    def passes(self) -> int:
        """The pass being played since the recording was loaded: 1, then 2 after a loop, ..."""
        return self._passes

    @loop.setter
    def loop(self, value: bool) -> None:
        with self._cv:
            self._loop = bool(value)
            self._cv.notify_all()

    @property
    def reestimate(self) -> bool | EstimatorParams | None:
        return self._reestimate

    @reestimate.setter
    def reestimate(self, value: bool | EstimatorParams | None) -> None:
        """Turn re-estimation off (None/False), on with the recorded settings (True), or on with
        other parameters; it restarts from the current position."""
        with self._cv:
            self._reestimate = value or None
            self._checkpoints = {}
            self._recorded_topics = {}
            self._gen += 1
            self._cv.notify_all()

    # -- control ------------------------------------------------------------------------------
    def load(self, path: str | os.PathLike[str]) -> mcap_io.Recording:
        """Open a recording (paused at its start); returns it.

        Raises
        ------
        ValueError
            (:class:`vdamp_dash.mcap_io.RecordingError`) if it cannot be read.
        """
        rec = mcap_io.open_recording(path)
        recorded = recorded_params(rec)
        unplayable = {}
        for ch in rec.channels.values():
            why = _unplayable(ch, self._remap, self._with_control)
            if why is not None:
                unplayable[ch.topic] = why
        with self._cv:
            if self._rec is not None:
                self._old.append(self._rec)
            self._rec = rec
            self._recorded = recorded
            self._recorded_topics = {}
            self._unplayable = unplayable
            self._checkpoints = {}
            self._playing = False
            self._ended = False
            self._error = None
            self._passes = 1
            self._pos_ns = 0
            self._start_at = 0
            self._start_ns = 0
            self._end_ns = None
            self.published = 0
            self.reestimated = 0
            self._gen += 1
            self._cv.notify_all()
        return rec

    def set_range(self, start_s: float | None = None, end_s: float | None = None) -> None:
        """Play only ``[start_s, end_s)`` (s from the recording's start); seeks to ``start_s``."""
        with self._cv:
            self._start_ns = max(0, int(round((start_s or 0.0) * 1e9)))
            self._end_ns = None if end_s is None else int(round(end_s * 1e9))
            if self._end_ns is not None and self._end_ns <= self._start_ns:
                raise ValueError(f"end {end_s} s: must be after the start {start_s or 0} s")
        self.seek(self._start_ns / 1e9)

    def play(self) -> None:
        """Play from the current position (from the start of the range after the end)."""
        with self._cv:
            if self._rec is None:
                raise ValueError("no recording loaded")
            if self._ended:
                self._ended = False
                self._pos_ns = self._start_at = self._start_ns
                self._gen += 1
            self._playing = True
            self._timing += 1
            self._cv.notify_all()

    def pause(self) -> None:
        with self._cv:
            self._playing = False
            self._cv.notify_all()

    def seek(self, seconds: float) -> None:
        """Go to ``seconds`` from the recording's start (clamped to the recording)."""
        with self._cv:
            total = int(self._rec.end_ns - self._rec.start_ns) if self._rec else 0
            self._pos_ns = self._start_at = min(max(0, int(round(float(seconds) * 1e9))), total)
            self._ended = False
            self._gen += 1
            self._cv.notify_all()

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the replay ends (or stops on an error); False on timeout."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cv:
            while not (self._ended or self._error or self._closed):
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return False
                self._cv.wait(left if left is not None else 0.5)
        return True

    def close(self) -> None:
        """Stop the thread, undeclare the publishers, close the recordings."""
        with self._cv:
            if self._closed:
                return
            self._closed = True
            self._playing = False
            self._gen += 1
            self._cv.notify_all()
        self._thread.join(10.0)
        for pub in self._publishers.values():
            try:
                pub.undeclare()
            except Exception:
                pass
        self._publishers = {}
        for rec in [*self._old, *([self._rec] if self._rec else [])]:
            rec.close()
        self._old = []

    def __enter__(self) -> ReplayController:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the replay thread ---------------------------------------------------------------------
    def _worker(self) -> None:
        while True:
            with self._cv:
                while not self._closed and not (self._playing and self._rec is not None):
                    self._cv.wait()
                if self._closed:
                    return
                for old in self._old:
                    old.close()
                self._old = []
                gen, rec = self._gen, self._rec
                # a seek's target, not _pos_ns: the thread may have written the position of
                # the message it was publishing after the seek set it
                start = self._start_at if self._start_at is not None else self._pos_ns
                self._start_at = None
            try:
                self._play_from(rec, gen, start)
            except Exception as exc:  # a damaged chunk, a closed session: stop, never crash
                with self._cv:
                    self._error = f"replay stopped: {exc}"
                    self._playing = False
                    self._cv.notify_all()

    def _publisher(self, topic: str) -> Any:
        """The publisher of a recorded topic (on its remapped key, if its device is remapped)."""
        pub = self._publishers.get(topic)
        if pub is None:
            import zenoh

            out, new_device = remap_topic(topic, self._remap)
            # BLOCK: a replay as fast as possible waits for the network rather than drop
            pub = self._session.declare_publisher(
                out,
                encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
            if new_device is not None and topic.endswith("/status"):
                pub = _StatusRenamer(pub, new_device)
            self._publishers[topic] = pub
        return pub

    def _wanted(self, topic: str, cache: dict[str, bool]) -> bool:
        ok = cache.get(topic)
        if ok is None and topic in self._unplayable:
            ok = cache[topic] = False
        if ok is None:
            device, kind = mcap_io._topic_kind(topic)
            if topic.endswith("/" + REESTIMATE_SUFFIX):
                kind = "reestimate"
            ok = (self._kinds is None or kind in self._kinds) and (
                self._devices is None or device in self._devices
            )
            cache[topic] = ok
        return ok

    def _new_reestimator(self, rec: mcap_io.Recording) -> Reestimator | None:
        how = self._reestimate
        if not how:
            return None
        if how is True:
            r = Reestimator.for_recording(
                rec, None, reproduce=True, devices=self._devices, recorded=self._recorded
            )
            r.lean = True  # the recorded estimates say which samples the service took
            return r
        return Reestimator.for_recording(rec, how, reproduce=False, devices=self._devices)

    def _prepare(
        self, rec: mcap_io.Recording, chunks: list[mcap_io.ChunkInfo], c: int, gen: int
    ) -> Reestimator | None:
        """A re-estimator that has seen every message before chunk ``c``."""
        r = self._new_reestimator(rec)
        if r is None:
            return None
        cps = [k for k in self._checkpoints if k <= c]
        k0 = max(cps) if cps else 0
        if cps:
            r.restore(self._checkpoints[k0])
        for k in range(k0, c):
            if self._gen != gen:
                return r
            if k % CHECKPOINT_EVERY == 0 and k not in self._checkpoints:
                self._checkpoints[k] = r.checkpoint()
            r.feed(rec.chunk_messages(chunks[k]))
        return r

    def _play_from(self, rec: mcap_io.Recording, gen: int, start_rel: int) -> None:
        chunks = list(rec.readable_chunks())
        clock = _Clock()
        wanted: dict[str, bool] = {}
        target = rec.start_ns + start_rel
        while True:
            c = 0
            while c < len(chunks) and chunks[c].end_ns < target:
                c += 1
            reest = self._prepare(rec, chunks, c, gen)
            for k in range(c, len(chunks)):
                if reest is not None and k % CHECKPOINT_EVERY == 0 and k not in self._checkpoints:
                    self._checkpoints[k] = reest.checkpoint()
                with gc_paused():  # decoding and re-estimating one chunk: milliseconds
                    msgs, extra = self._chunk(
                        rec, chunks[k], reest, wanted, target if k == c else None
                    )
                with gc_paused() if self._speed == 0 else contextlib.nullcontext():
                    go = self._publish(rec, msgs, extra, wanted, gen, clock)
                if not go:
                    return
            if reest is not None:
                for b in reest.finish():
                    topic = reestimate_key(b.device)
                    if self._wanted(topic, wanted):
                        for payload in b.payloads():
                            if payload is not None:
                                self._publisher(topic).put(payload)
                                self.reestimated += 1
            if not self._reached_end(gen):
                return
            target = rec.start_ns + self._start_ns  # loop: again from the start of the range
            clock.timing = -1

    def _chunk(
        self,
        rec: mcap_io.Recording,
        chunk: mcap_io.ChunkInfo,
        reest: Reestimator | None,
        wanted: dict[str, bool],
        target: int | None,
    ) -> tuple[list[mcap_io.RecordedMessage], dict[int, list[tuple[str, bytes]]]]:
        """A chunk's messages (from ``target`` on) and the re-estimates to publish after each."""
        msgs = rec.chunk_messages(chunk)
        if target is not None:
            cut = 0
            while cut < len(msgs) and msgs[cut].log_time < target:
                cut += 1
            if reest is not None and cut:
                reest.feed(msgs[:cut])
            msgs = msgs[cut:]
        extra: dict[int, list[tuple[str, bytes]]] = {}
        if reest is not None:
            base = reest.fed
            for b in reest.feed(msgs):
                topic = reestimate_key(b.device)
                if self._wanted(topic, wanted):
                    for at, payload in zip(b.at, b.payloads(), strict=True):
                        if payload is not None:
                            extra.setdefault(at - base, []).append((topic, payload))
        return msgs, extra

    def _publish(
        self,
        rec: mcap_io.Recording,
        msgs: list[mcap_io.RecordedMessage],
        extra: dict[int, list[tuple[str, bytes]]],
        wanted: dict[str, bool],
        gen: int,
        clock: _Clock,
    ) -> bool:
        """Publish ``msgs`` with their timing; False when the replay stops or restarts."""
        t0 = rec.start_ns
        end_rel = self._end_ns
        recorded = self._recorded_topics
        publishers = self._publishers
        publish = self._publisher
        for i, m in enumerate(msgs):
            topic = m[0]
            rel = m[1] - t0
            if end_rel is not None and rel >= end_rel:
                self._reached_end(gen)
                return False
            if self._gen != gen or not self._playing:
                if not self._hold(gen):
                    return False
                clock.timing = -1
            if self._speed > 0 and not self._wait_for(rel, gen, clock):
                return False
            ok = recorded.get(topic)
            if ok is None:
                # re-estimates recorded from an earlier replay are not replayed beside new ones
                again = self._reestimate and topic.endswith("/" + REESTIMATE_SUFFIX)
                ok = recorded[topic] = self._wanted(topic, wanted) and not again
            if ok:
                (publishers.get(topic) or publish(topic)).put(m[3])
                self.published += 1
            if extra:
                more = extra.get(i)
                if more:
                    for re_topic, payload in more:
                        (publishers.get(re_topic) or publish(re_topic)).put(payload)
                        self.reestimated += 1
            self._pos_ns = rel
        return True

    def _wait_for(self, rel: int, gen: int, clock: _Clock) -> bool:
        """Sleep until the message at ``rel`` (ns from the start) is due at the current speed."""
        if clock.timing != self._timing:
            clock.timing = self._timing
            clock.wall, clock.rel = time.monotonic(), rel
        while True:
            speed = self._speed
            if speed <= 0:
                return True
            delay = clock.wall + (rel - clock.rel) / 1e9 / speed - time.monotonic()
            if delay <= 0.0005:
                return True
            with self._cv:
                self._cv.wait(min(delay, 0.25))
            if self._gen != gen or not self._playing or clock.timing != self._timing:
                if not self._hold(gen):
                    return False
                clock.timing = self._timing
                clock.wall, clock.rel = time.monotonic(), rel

    def _hold(self, gen: int) -> bool:
        """Wait while paused; False when the replay must restart (seek, load, close)."""
        with self._cv:
            while not self._playing and self._gen == gen and not self._closed:
                self._cv.wait()
            return self._gen == gen and not self._closed

    def _reached_end(self, gen: int) -> bool:
        """At the end of the range: True to loop, else pause there (False)."""
        with self._cv:
            if self._gen != gen:
                return False
            if self._loop and self._playing:
                self._pos_ns = self._start_ns
                self._timing += 1
                self._passes += 1
                return True
            total = self._rec.end_ns - self._rec.start_ns if self._rec else 0
            self._pos_ns = min(self._end_ns, total) if self._end_ns is not None else total
            self._playing = False
            self._ended = True
            self._cv.notify_all()
        if self._on_end is not None:
            try:
                self._on_end()
            except Exception:
                pass
        return False


# --------------------------------------------------------------------------------------------
# vdamp replay
# --------------------------------------------------------------------------------------------


#: how long ``vdamp replay`` keeps its session open after the last message (s)
LINGER_S = 1.0
#: the largest ``--start``/``--end`` (s): about 30 years, within int64 nanoseconds
MAX_TIME_S = 1e9


def progress_bar(start: float, end: float, loop: bool, disable: bool = False) -> Any:
    """The replay's progress bar: session time from ``start`` to ``end`` (s), its time remaining
    reckoned from what this replay has played (tqdm's ``initial``: a replay from 30 s does not
    count the first 30 s as played in no time); a loop has no end, so its bar counts passes."""
    from tqdm import tqdm

    timing = "{postfix} [{elapsed}]" if loop else " [{elapsed}<{remaining}]"
    return tqdm(
        total=round(end, 1),
        initial=round(start, 1),
        unit="s",
        bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} s" + timing,  # postfix: ", pass 1"
        postfix="pass 1" if loop else None,
        disable=disable,
        file=sys.stderr,
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from vdamp_dash.estimator_flags import add_estimator_arguments
    from vdamp_dash.zenoh_conf import add_zenoh_arguments

    parser.add_argument("file", help="an MCAP recording (vdamp record)")
    parser.add_argument(
        "--speed",
        type=float,
        default=1.0,
        metavar="X",
        help="replay speed: 1 real time (default), 10 ten times faster, 0 as fast as possible",
    )
    parser.add_argument("--loop", action="store_true", help="start again at the end")
    parser.add_argument(
        "--start",
        type=float,
        default=None,
        metavar="S",
        help="start S s after the recording's start",
    )
    parser.add_argument(
        "--end", type=float, default=None, metavar="S", help="stop S s after the recording's start"
    )
    parser.add_argument(
        "--reestimate",
        action="store_true",
        help="also re-estimate the samples and publish on vdamp/D/reestimate (with the recorded "
        "parameters and state, or with the estimator flags below)",
    )
    parser.add_argument(
        "--device",
        action="append",
        metavar="D",
        default=None,
        help="replay only this device (repeatable)",
    )
    parser.add_argument(
        "--remap",
        action="append",
        metavar="D=NEW",
        default=None,
        help="publish device D as NEW (repeatable), so the replay does not mix with a live "
        "device D; like ros2 bag play --remap",
    )
    parser.add_argument(
        "--kind",
        action="append",
        choices=[*wire.KINDS, "reestimate"],
        default=None,
        help="publish only this kind of message (repeatable; default all; the re-estimates "
        "of --reestimate are the kind reestimate)",
    )
    parser.add_argument(
        "--with-control",
        action="store_true",
        help="also publish the recorded references, estimator configs and excitation (default: "
        "none, so that a recording never drives a live device)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_zenoh_arguments(parser)
    add_estimator_arguments(parser)
    from vdamp_dash.ros.estimate import add_bag_arguments  # issue 23: ROS 2 bags

    add_bag_arguments(parser)


def parse_remap(items: Iterable[str]) -> dict[str, str]:
    """``["rig1=rig1-replay", ...]`` as a dict; CliError naming the bad ``--remap``."""
    out: dict[str, str] = {}
    for item in items:
        old, sep, new = item.partition("=")
        if not sep:
            raise CliError(f"--remap {item!r}: expected D=NEW, e.g. rig1=rig1-replay")
        for name in (old, new):
            try:
                wire.check_device(name)
            except wire.WireError as exc:
                raise CliError(f"--remap {item!r}: {exc}") from None
        if old in out and out[old] != new:
            raise CliError(f"--remap {item!r}: {old} is already remapped to {out[old]}")
        out[old] = new
    return out


def run(args: argparse.Namespace) -> int:
    from vdamp_dash.ros import bag

    if bag.is_bag(args.file):  # issue 23: a ROS 2 bag's JointStates as vdamp samples
        from vdamp_dash.ros import replay_bag

        return replay_bag.run(args)
    from vdamp_dash.estimator_flags import explicit_changes, params_from_args
    from vdamp_dash.zenoh_conf import open_session

    if not args.speed >= 0 or args.speed == float("inf"):
        raise CliError(f"--speed {args.speed}: must be a finite number >= 0")
    for flag, value in (("--start", args.start), ("--end", args.end)):
        if value is not None and not 0 <= value <= MAX_TIME_S:
            raise CliError(f"{flag} {value}: must be in [0, {MAX_TIME_S:g}] seconds")
    # (in whole ns, as the range is played: --end 1e-10 is the start too)
    start_ns = round((args.start or 0.0) * 1e9)
    if args.end is not None and round(args.end * 1e9) <= start_ns:
        after = f"--start {args.start}" if args.start is not None else "the start of the recording"
        raise CliError(f"--end {args.end}: must be after {after}")
    try:
        rec = mcap_io.open_recording(args.file)
    except mcap_io.RecordingError as exc:
        raise recording_error(
            exc,
            "vdamp replay plays MCAP recordings; vdamp play-csv FILE --device D streams a CSV "
            "log as a device",
        ) from None
    rec.close()
    if rec.problem:
        print(mcap_io.problem_note(rec, args.file), file=sys.stderr)
    if args.start is not None and args.start > rec.duration_s:
        raise CliError(f"--start {args.start}: the recording lasts {rec.duration_s:.1f} s")
    in_file = rec.devices
    for d in args.device or ():
        if d not in in_file:
            raise CliError(
                f"--device {d}: no messages of it in {rec.name} "
                f"(devices with messages: {', '.join(in_file) or 'none'})"
            )
    remap = parse_remap(args.remap or [])
    played = set(args.device or in_file)
    targets: dict[str, str] = {}
    for old, new in remap.items():
        if old not in played:
            continue
        twin = targets.setdefault(new, old)
        if twin != old:
            raise CliError(
                f"--remap {old}={new}: {twin} is remapped to {new} already; two devices on one "
                "name would mix their messages"
            )
        if new in played and new not in remap:
            raise CliError(
                f"--remap {old}={new}: {new} is a device of {rec.name} too, replayed under its "
                f"own name; the two would mix their messages (remap {new} as well, or pick "
                "another name)"
            )
    for old in remap:
        if old not in in_file:
            print(
                f"warning: --remap {old}={remap[old]}: {old} names no device of {rec.name} "
                f"(its devices: {', '.join(in_file) or 'none'}); nothing is remapped by it",
                file=sys.stderr,
            )
    reest: bool | EstimatorParams | None = True if args.reestimate else None
    explicit = explicit_changes(args)
    if explicit:  # checked with or without --reestimate, so a wrong value is never ignored
        try:
            params = params_from_args(args)
        except ValueError as exc:
            raise CliError(str(exc)) from None
        if not args.reestimate:
            flags = ", ".join("--" + name.replace("_", "-") for name in explicit)
            raise CliError(
                f"{flags}: estimator parameters apply to re-estimation only; "
                "add --reestimate to re-estimate the samples with them"
            )
        reest = params
    if args.reestimate and args.kind and REESTIMATE_SUFFIX not in args.kind:
        kinds = " ".join(f"--kind {k}" for k in args.kind)
        raise CliError(
            f"--reestimate: {kinds} publishes no re-estimates; add --kind {REESTIMATE_SUFFIX}"
        )
    stop = threading.Event()
    from vdamp_dash.service import stop_on_signals

    with stop_on_signals(stop), open_session(args) as session:
        with ReplayController(
            session,
            reestimate=reest,
            kinds=args.kind,
            devices=args.device,
            remap=remap,
            with_control=args.with_control,
        ) as ctl:
            ctl.load(args.file)
            for topic, why in ctl.unplayable.items():
                print(f"{rec.name}: topic {topic!r} not replayed: {why}", file=sys.stderr)
            ctl.speed = args.speed
            ctl.loop = args.loop
            if args.start is not None or args.end is not None:
                ctl.set_range(args.start, args.end)
            end = min(args.end, ctl.duration_s) if args.end is not None else ctl.duration_s
            start = min(args.start or 0.0, end)
            began = time.monotonic()
            ctl.play()
            with progress_bar(start, end, args.loop, args.no_progress) as bar:
                while not stop.is_set():
                    done = ctl.wait(0.2)
                    pos = min(ctl.position_s, end)
                    if args.loop:
                        bar.set_postfix_str(f"pass {ctl.passes}", refresh=False)
                    bar.n = round(pos, 1)
                    bar.refresh()
                    if done:
                        break
            elapsed = time.monotonic() - began
            if not stop.is_set():
                # Zenoh sends what its queue still holds while the session is open; closing
                # it at once lost the last few hundred messages of a fast replay
                stop.wait(LINGER_S)
            if ctl.error:
                print(f"vdamp: error: {ctl.error}", file=sys.stderr)
                return 1
            print(
                f"replayed {ctl.published:,} messages"
                + (f" and {ctl.reestimated:,} re-estimates" if reest else "")
                + f" in {elapsed:.1f} s",
                file=sys.stderr,
            )
    return 0
