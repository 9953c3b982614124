"""``vdamp record``: record ``vdamp/**`` to an MCAP file; :class:`Recorder` does it in-process.

A :class:`Recorder` subscribes to ``vdamp/**`` (or ``vdamp/D/**`` for chosen devices) on a Zenoh
session it is given. Its callbacks only stamp the receive time and push ``(key, payload, time)``
into a bounded queue; a writer thread writes them with :class:`RecordingWriter`
(one channel per key expression, JSON messages with the wire's JSON Schemas, zstd chunks closed
and fsynced at least every 0.5 s, indexes and a summary). ``log_time`` is the receive time,
``publish_time`` the message's ``stamp_ns`` (the receive time for messages without one).

When it starts, the recorder asks every estimator for its state (``vdamp/D/estimator/state``,
a short timeout; it records without it if nobody answers) and writes a ``vdamp.session``
metadata record: software version, host, start time, devices, and each estimator's parameters
and state, from which a replay re-estimates exactly what was estimated live. When it stops it
writes ``vdamp.session.end``: the last reference (damping profile) and estimator status
parameters seen per device, and the counts.

A full disk (or any other write error) stops the recording with a clear :attr:`Recorder.error`;
the process hosting the recorder keeps running, and what was written stays readable.

Examples
--------
>>> with zenoh.open(conf) as session, Recorder(session, "recordings") as rec:  # doctest: +SKIP
...     time.sleep(10)
>>> rec.stats.messages  # doctest: +SKIP
20000
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import queue
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import IO, Any

from vdamp_dash import wire
from vdamp_dash.errors import CliError, os_message
from vdamp_dash.limits import MAX_RECORDED_CHANNELS
from vdamp_dash.recording.format import CHUNK_INTERVAL_S, SESSION_FORMAT, RecordingError, stamp_of
from vdamp_dash.recording.reader import open_recording
from vdamp_dash.recording.repair import repair, repair_output, repair_part
from vdamp_dash.recording.writer import RecordingWriter, is_disk_full

HELP = "record vdamp/** (samples, estimates, references, configs, status) to an MCAP file"

#: environment variable naming the recordings folder
FOLDER_ENV = "VDAMP_RECORDINGS"
#: the recordings folder when neither ``--folder`` nor :data:`FOLDER_ENV` says
DEFAULT_FOLDER = "recordings"
#: messages the queue between the Zenoh callbacks and the writer thread holds
QUEUE_SIZE = 200_000
#: payload bytes that queue holds at most (a flood of large payloads would otherwise fill memory
#: with up to QUEUE_SIZE of them, and a stop would wait for the writer to drain them all: at
#: ~120 MB/s of writing, 32 MiB is drained in well under a second)
QUEUE_BYTES = 32 << 20
#: how long :meth:`Recorder.start` waits for the estimators' state (s)
STATE_TIMEOUT_S = 0.5
#: key expression of an estimator's state queryable
STATE_KEY = wire.STATE_KEY_TEMPLATE
#: what the recorder records besides the wire's five kinds, ``vdamp/<device>/<suffix>``: a
#: replay's re-estimates and the simulator's excitation changes
EXTRA_SUFFIXES = (wire.REESTIMATE_SUFFIX, wire.EXCITATION_SUFFIX)


def recorded_key(key: str) -> bool:
    """Whether the recorder records ``key``: one of the wire's key expressions
    (``wire.parse_key``) or ``vdamp/<device>/<suffix>`` of :data:`EXTRA_SUFFIXES`, the device
    name valid (``wire.check_device``)."""
    try:
        wire.parse_key(key)
        return True
    except wire.WireError:
        pass
    parts = key.split("/", 2)
    if len(parts) != 3 or parts[0] != wire.PREFIX or parts[2] not in EXTRA_SUFFIXES:
        return False
    try:
        wire.check_device(parts[1])
    except wire.WireError:
        return False
    return True


class RecorderError(RuntimeError):
    """The recording could not start (the folder cannot be written, the file exists, ...)."""


def recordings_folder(folder: str | os.PathLike[str] | None = None) -> str:
    """``folder``, else ``$VDAMP_RECORDINGS``, else ``./recordings``."""
    if folder is not None:
        return os.fspath(folder)
    return os.environ.get(FOLDER_ENV) or DEFAULT_FOLDER


def check_folder(folder: str | None, flag: str) -> None:
    """CliError if the recordings folder (``folder`` given by ``flag``, else
    ``$VDAMP_RECORDINGS``, else the default) is a file; a folder not made yet is fine."""
    path = recordings_folder(folder)
    if os.path.exists(path) and not os.path.isdir(path):
        where = (
            flag
            if folder is not None
            else f"${FOLDER_ENV}"
            if os.environ.get(FOLDER_ENV)
            else "the default folder"
        )
        raise CliError(f"{where} {path}: is a file, not a folder of recordings")


def file_name(start_ns: int, devices: Sequence[str] = ()) -> str:
    """``20261214T031500Z_rig1.mcap``: the UTC start time and the devices (``all`` if none)."""
    stamp = dt.datetime.fromtimestamp(start_ns / 1e9, tz=dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    names = sorted(devices)
    label = "+".join(names[:3]) + (f"+{len(names) - 3}" if len(names) > 3 else "")
    return f"{stamp}_{label or 'all'}.mcap"


@dataclass(frozen=True)
class RecorderStats:
    """What a recorder has done so far (or, from :meth:`Recorder.stop`, in all).

    Attributes
    ----------
    path : str or None
        The file.
    messages : int
        Messages written to the file.
    received : int
        Messages received (written + queued + dropped).
    dropped : int
        Messages lost: the queue was full, or the recording had stopped on an error.
    ignored : int
        Messages not recorded for what they are: a key that is not a vdamp key
        (:func:`recorded_key`), a key beyond ``limits.MAX_RECORDED_CHANNELS`` distinct ones, a
        payload over ``wire.MAX_PAYLOAD_BYTES``.
    last_ignored : str or None
        Why the last of them was not recorded (its key and the limit).
    bytes : int
        Size of the file so far.
    duration_s : float
        Since the start.
    counts : dict of str to int
        Messages written per topic.
    error : str or None
        Why the recording stopped early (e.g. the disk is full).
    recording : bool
        Whether it is still recording.
    """

    path: str | None = None
    messages: int = 0
    received: int = 0
    dropped: int = 0
    ignored: int = 0
    last_ignored: str | None = None
    bytes: int = 0
    duration_s: float = 0.0
    counts: dict[str, int] = field(default_factory=dict)
    error: str | None = None
    recording: bool = False


_STOP = object()


class Recorder:
    """Record ``vdamp/**`` from a Zenoh session to an MCAP file (a context manager).

    Parameters
    ----------
    session : zenoh.Session
        An open session; the recorder declares its subscribers on it and undeclares them on
        :meth:`stop` (it never closes the session).
    folder : path, optional
        Recordings folder (created if needed); default :func:`recordings_folder`.
    devices : sequence of str, optional
        Record only these devices (``vdamp/D/**``); None records ``vdamp/**``.
    path : path, optional
        Write exactly this file instead of a name made of the start time and devices.
    queue_size : int
        Capacity of the queue between the callbacks and the writer; when full, messages are
        dropped and counted.
    queue_bytes : int
        The most payload bytes that queue holds (a message larger than this alone is still
        queued when the queue is empty); beyond it, messages are dropped and counted.
    state_timeout_s : float
        How long :meth:`start` waits for the estimators' state; 0 does not ask.
    chunk_interval_s : float
        A chunk is closed, flushed and fsynced at least this often.
    opener : callable, optional
        ``opener(path) -> binary file`` (tests inject faults with it); default ``open(path, "xb")``.
    on_error : callable, optional
        Called with the message when the recording stops on an error (from the writer thread).
    """

    def __init__(
        self,
        session: Any,
        folder: str | os.PathLike[str] | None = None,
        devices: Sequence[str] | None = None,
        *,
        path: str | os.PathLike[str] | None = None,
        queue_size: int = QUEUE_SIZE,
        queue_bytes: int = QUEUE_BYTES,
        state_timeout_s: float = STATE_TIMEOUT_S,
        chunk_interval_s: float = CHUNK_INTERVAL_S,
        opener: Callable[[str], IO[bytes]] | None = None,
        on_error: Callable[[str], None] | None = None,
    ) -> None:
        self._session = session
        self._folder = recordings_folder(folder)
        self._devices = [wire.check_device(d) for d in devices] if devices else None
        self._path_arg = os.fspath(path) if path is not None else None
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self._queue_bytes = int(queue_bytes)
        self._queued_bytes = 0  # payload bytes in the queue (under self._lock)
        self._state_timeout = float(state_timeout_s)
        self._chunk_interval = float(chunk_interval_s)
        self._opener = opener
        self._on_error = on_error
        self._lock = threading.Lock()
        self._subscribers: list[Any] = []
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()
        self._accepting = False
        self._started = False
        self._stopped = False
        self._path: str | None = None
        self._fh: IO[bytes] | None = None
        self._writer: RecordingWriter | None = None
        self._start_ns = 0
        self._start_mono = 0.0
        self._end_mono: float | None = None
        self._dropped = 0
        self._ignored = 0
        self._last_ignored: str | None = None
        #: the keys taken in so far, each a channel of the file (under self._lock)
        self._keys: set[str] = set()
        self._bytes = 0
        self._counts: dict[str, int] = {}
        self._error: str | None = None
        self._last_reference: dict[str, bytes] = {}
        self._last_status_params: dict[str, Any] = {}
        self.states: dict[str, dict[str, Any]] = {}
        self._final: RecorderStats | None = None

    # -- public --------------------------------------------------------------------------------
    @property
    def path(self) -> str | None:
        """The file being (or last) written."""
        return self._path

    @property
    def recording(self) -> bool:
        return self._started and not self._stopped and self._error is None

    @property
    def error(self) -> str | None:
        """Why the recording stopped early, or None."""
        return self._error

    @property
    def stats(self) -> RecorderStats:
        """Counts so far (cheap; safe from any thread)."""
        if self._final is not None:
            return self._final
        end = self._end_mono if self._end_mono is not None else time.monotonic()
        with self._lock:
            messages = sum(self._counts.values())
            return RecorderStats(
                path=self._path,
                messages=messages,
                received=messages + self._queue.qsize() + self._dropped,
                dropped=self._dropped,
                ignored=self._ignored,
                last_ignored=self._last_ignored,
                bytes=self._bytes,
                duration_s=max(0.0, end - self._start_mono) if self._started else 0.0,
                counts=dict(self._counts),
                error=self._error,
                recording=self.recording,
            )

    def start(self) -> str:
        """Subscribe, snapshot the estimators' state, create the file; returns its path.

        Raises
        ------
        RecorderError
            If already started, or the file cannot be created (the message says why).
        """
        if self._started:
            raise RecorderError("this recorder was already started; make a new one")
        self._started = True
        self._start_ns = time.time_ns()
        self._start_mono = time.monotonic()
        self._accepting = True
        keys = [f"vdamp/{d}/**" for d in self._devices] if self._devices else [wire.ALL]
        try:
            for k in keys:
                self._subscribers.append(self._session.declare_subscriber(k, self._on_sample))
            self.states = self._ask_states()
            devices = self._devices or sorted(self.states)
            self._path = self._make_path(devices)
            self._fh = self._open(self._path)
            self._writer = RecordingWriter(self._fh, chunk_interval_s=self._chunk_interval)
            self._writer.start(self._session_metadata(devices))
            self._bytes = self._tell()
        except BaseException as exc:
            self._accepting = False
            self._undeclare()
            self._close_file()
            self._stopped = True
            self._end_mono = time.monotonic()
            if isinstance(exc, RecorderError):
                raise
            if isinstance(exc, OSError):
                raise RecorderError(
                    os_message(exc, self._path or self._path_arg or self._folder)
                ) from None
            raise
        self._thread = threading.Thread(target=self._run, name="vdamp-recorder", daemon=True)
        self._thread.start()
        return self._path

    def stop(self, timeout: float = 30.0) -> RecorderStats:
        """Stop receiving, write what is queued, finish the file exactly once; final stats.

        Safe to call more than once and after an error; never raises for a write error
        (see :attr:`RecorderStats.error`).
        """
        if self._final is not None:
            return self._final
        if not self._started:
            self._final = RecorderStats()
            return self._final
        self._accepting = False
        self._undeclare()
        self._stopping.set()
        if self._thread is threading.current_thread():  # stop() from on_error
            self._close_file()
            self._stopped = True
            self._final = RecorderStats(**{**self.stats.__dict__, "recording": False})
            return self._final
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                self._fail_msg("the writer did not finish in time; the file may lack its summary")
        self._close_file()
        self._stopped = True
        if self._end_mono is None:
            self._end_mono = time.monotonic()
        stats = self.stats
        self._final = RecorderStats(**{**stats.__dict__, "recording": False})
        return self._final

    def __enter__(self) -> Recorder:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- zenoh callback (keep it short: it runs on zenoh's threads) ---------------------------
    def _on_sample(self, sample: Any) -> None:
        t = time.time_ns()
        if not self._accepting:
            if self._error is not None:
                with self._lock:
                    self._dropped += 1
            return
        key = str(sample.key_expr)
        payload = sample.payload
        n = len(payload)  # (before copying it out: a flood's drops cost next to nothing)
        why = None
        if key not in self._keys and not recorded_key(key):
            why = f"{key[:120]}: not recorded: not a vdamp key"
        elif n > wire.MAX_PAYLOAD_BYTES:
            why = (
                f"{key}: not recorded: a payload of {n:,} bytes, more than the limit of "
                f"{wire.MAX_PAYLOAD_BYTES:,} (wire.MAX_PAYLOAD_BYTES)"
            )
        with self._lock:
            if why is None and key not in self._keys and len(self._keys) >= MAX_RECORDED_CHANNELS:
                why = (
                    f"{key}: not recorded: the recording has {MAX_RECORDED_CHANNELS} keys "
                    "already, the most it takes (limits.MAX_RECORDED_CHANNELS)"
                )
            if why is not None:
                self._ignored += 1
                self._last_ignored = why
                return
            if self._queued_bytes and self._queued_bytes + n > self._queue_bytes:
                self._dropped += 1
                return
            self._keys.add(key)
            self._queued_bytes += n
        try:
            self._queue.put_nowait((key, payload.to_bytes(), t))
        except queue.Full:
            with self._lock:
                self._dropped += 1
                self._queued_bytes -= n

    # -- writer thread -------------------------------------------------------------------------
    def _run(self) -> None:
        w = self._writer
        q = self._queue
        assert w is not None
        try:
            while True:
                timeout = min(w.due_in(), 0.1)
                try:
                    item = q.get(timeout=timeout) if timeout > 0 else q.get_nowait()
                except queue.Empty:
                    item = None
                if item is not None:
                    self._write(w, item)
                    for _ in range(4096):  # drain what is there without waiting
                        try:
                            self._write(w, q.get_nowait())
                        except queue.Empty:
                            break
                w.tick()
                # what the file holds so far (chunks written; the one being filled is not yet)
                self._bytes = self._tell()
                if self._stopping.is_set() and q.empty():
                    break
            w.finish(self._end_metadata())
            self._bytes = self._tell()
        except Exception as exc:  # never let a write error escape the thread
            self._fail(exc)
        finally:
            if self._end_mono is None:
                self._end_mono = time.monotonic()

    def _write(self, w: RecordingWriter, item: tuple[str, bytes, int]) -> None:
        topic, data, t = item
        stamp = stamp_of(data)
        w.write(topic, data, t, t if stamp is None else stamp)
        with self._lock:
            self._counts[topic] = self._counts.get(topic, 0) + 1
            self._queued_bytes -= len(data)
        if topic.endswith("/reference"):
            self._last_reference[topic.split("/")[1]] = data
        elif topic.endswith("/status"):
            self._note_status(topic.split("/")[1], data)

    def _note_status(self, device: str, data: bytes) -> None:
        """From a status: an estimator's parameters, and the damping profile that a simulator
        or device says it follows (its ``reference``: the session's profile also when it was
        set by ``vdamp sim --profile`` and never published on ``vdamp/D/reference``)."""
        if b'"estimator"' not in data and b'"reference"' not in data:
            return
        try:  # (the wire's parser: a status nested too deep is not a recording error)
            obj = wire.parse_payload(data)
        except wire.WireError:
            return
        if not isinstance(obj, dict):
            return
        if obj.get("service") == "estimator" and isinstance(obj.get("params"), dict):
            self._last_status_params[device] = obj["params"]
        ref = obj.get("reference")
        if isinstance(ref, dict) and isinstance(ref.get("profile"), str):
            ref = {"v": wire.WIRE_VERSION, **ref}
            self._last_reference[device] = json.dumps(ref, separators=(",", ":")).encode()

    def _fail(self, exc: BaseException) -> None:
        if is_disk_full(exc):
            msg = (
                f"the disk is full ({exc.strerror or 'no space left on device'}): recording "
                f"stopped; {self._path} stays readable up to the last chunk written"
            )
        elif isinstance(exc, OSError):
            msg = f"{os_message(exc, self._path or '')}: recording stopped"
        else:
            msg = f"recording stopped on an unexpected error ({type(exc).__name__}: {exc})"
        self._fail_msg(msg)

    def _fail_msg(self, msg: str) -> None:
        self._accepting = False
        with self._lock:
            if self._error is None:
                self._error = msg
            # what was queued is lost
            while True:
                try:
                    self._queue.get_nowait()
                    self._dropped += 1
                except queue.Empty:
                    break
            self._queued_bytes = 0
        self._end_mono = time.monotonic()
        if self._on_error is not None:
            try:
                self._on_error(msg)
            except Exception:
                pass

    # -- helpers -------------------------------------------------------------------------------
    def _ask_states(self) -> dict[str, dict[str, Any]]:
        """Each estimator's state, from its ``vdamp/D/estimator/state`` queryable (or none)."""
        if self._state_timeout <= 0:
            return {}
        out: dict[str, dict[str, Any]] = {}
        keys = (
            [STATE_KEY.format(device=d) for d in self._devices]
            if self._devices
            else [STATE_KEY.format(device="*")]
        )
        for k in keys:
            try:
                replies = self._session.get(k, timeout=self._state_timeout)
                for reply in replies:
                    ok = getattr(reply, "ok", None)
                    if ok is None:
                        continue
                    try:  # (the name goes into the file's name and metadata)
                        device = wire.check_device(str(ok.key_expr).split("/")[1])
                    except (wire.WireError, IndexError):
                        continue
                    state = json.loads(ok.payload.to_bytes())
                    if isinstance(state, dict):
                        out[device] = state
            except Exception:  # a broken or absent state service never stops a recording
                continue
        return out

    def _make_path(self, devices: Sequence[str]) -> str:
        if self._path_arg is not None:
            parent = os.path.dirname(os.path.abspath(self._path_arg))
            os.makedirs(parent, exist_ok=True)
            return self._path_arg
        os.makedirs(self._folder, exist_ok=True)
        base = file_name(self._start_ns, devices)
        path = os.path.join(self._folder, base)
        n = 2
        while os.path.exists(path):
            path = os.path.join(self._folder, f"{base[:-5]}-{n}.mcap")
            n += 1
        return path

    def _open(self, path: str) -> IO[bytes]:
        if self._opener is not None:
            return self._opener(path)
        if os.path.exists(path):
            raise RecorderError(f"{path}: already exists; choose another file")
        return open(path, "xb")

    def _tell(self) -> int:
        try:
            return int(self._fh.tell()) if self._fh is not None else self._bytes
        except (OSError, ValueError):
            return self._bytes

    def _close_file(self) -> None:
        fh, self._fh = self._fh, None
        if fh is not None:
            try:
                fh.close()
            except OSError as exc:
                if self._error is None:
                    self._fail(exc)

    def _undeclare(self) -> None:
        subs, self._subscribers = self._subscribers, []
        for sub in subs:
            try:
                sub.undeclare()
            except Exception:
                pass

    def _session_metadata(self, devices: Sequence[str]) -> dict[str, str]:
        from vdamp_dash import __version__

        start = dt.datetime.fromtimestamp(self._start_ns / 1e9, tz=dt.UTC)
        meta = {
            "format": SESSION_FORMAT,
            "software": f"vdamp {__version__}",
            "version": __version__,
            "wire_version": str(wire.WIRE_VERSION),
            "host": socket.gethostname(),
            "pid": str(os.getpid()),
            "start_time_ns": str(self._start_ns),
            "start_time": start.isoformat(timespec="milliseconds").replace("+00:00", "Z"),
            "devices": json.dumps(list(devices)),
            "record_all": json.dumps(self._devices is None),
            "chunk_interval_s": repr(self._chunk_interval),
            "estimator_state_asked": json.dumps(self._state_timeout > 0),
        }
        for device, state in sorted(self.states.items()):
            meta[f"estimator_state.{device}"] = json.dumps(state, separators=(",", ":"))
            if isinstance(state.get("params"), dict):
                meta[f"estimator_params.{device}"] = json.dumps(state["params"])
        return meta

    def _end_metadata(self) -> dict[str, str]:
        end_ns = time.time_ns()
        with self._lock:
            counts = dict(self._counts)
            dropped = self._dropped
        seen = sorted({t.split("/")[1] for t in counts if t.count("/") >= 2})
        meta = {
            "end_time_ns": str(end_ns),
            "devices_seen": json.dumps(seen),
            "messages": str(sum(counts.values())),
            "dropped": str(dropped),
        }
        for device, data in sorted(self._last_reference.items()):
            meta[f"reference.{device}"] = data.decode("utf-8", "replace")
        for device, params in sorted(self._last_status_params.items()):
            meta[f"status_params.{device}"] = json.dumps(params)
        return meta


# --------------------------------------------------------------------------------------------
# vdamp record
# --------------------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from vdamp_dash.live.zenoh_conf import add_zenoh_arguments

    parser.add_argument(
        "-o",
        "--output",
        metavar="FILE",
        help="write this file (default: FOLDER/<start>_<dev>.mcap)",
    )
    parser.add_argument(
        "--folder",
        metavar="DIR",
        default=None,
        help=f"recordings folder (default ${FOLDER_ENV}, else ./{DEFAULT_FOLDER})",
    )
    parser.add_argument(
        "--duration", type=float, metavar="S", default=None, help="stop after S seconds"
    )
    parser.add_argument(
        "--device",
        action="append",
        metavar="D",
        default=None,
        help="record only this device (repeatable; default: every device)",
    )
    parser.add_argument(
        "--state-timeout",
        type=float,
        metavar="S",
        default=STATE_TIMEOUT_S,
        help=f"wait this long for the estimators' state at the start (default {STATE_TIMEOUT_S})",
    )
    parser.add_argument(
        "--repair",
        metavar="FILE",
        default=None,
        help="do not record: write a fixed copy of FILE (to -o, default FILE.repaired.mcap)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress line")
    add_zenoh_arguments(parser)


def human_bytes(n: float) -> str:
    """``n`` bytes in decimal units, as a user reads them: ``512 B``, ``1.5 MB``."""
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n:.1f} GB"


#: (flag, dest, default) of the flags that only recording uses: refused with --repair
_RECORDING_ONLY = (
    ("--folder", "folder", None),
    ("--duration", "duration", None),
    ("--device", "device", None),
    ("--state-timeout", "state_timeout", STATE_TIMEOUT_S),
    ("--mode", "mode", None),
    ("--connect", "connect", []),
    ("--listen", "listen", []),
    ("--zenoh-config", "zenoh_config", None),
    ("--no-multicast", "no_multicast", False),
)


def _repair(args: argparse.Namespace) -> int:
    given = [flag for flag, dest, default in _RECORDING_ONLY if getattr(args, dest) != default]
    if given:
        raise CliError(
            f"{', '.join(given)}: not used by --repair, which only writes a fixed copy of "
            f"{args.repair} (it takes -o OUT and --quiet)"
        )
    target = repair_output(args.repair, args.output)
    try:
        out, rec = repair(args.repair, args.output, progress=not args.quiet)
    except RecordingError as exc:
        raise CliError(str(exc)) from None
    except OSError as exc:
        if exc.filename in (None, repair_part(target)):  # writing the copy failed
            exc.filename = target
            raise CliError(
                f"{os_message(exc, target)}: no copy written ({args.repair} is unchanged)"
            ) from None
        raise CliError(os_message(exc, args.repair)) from None
    print(f"{rec.name}: {rec.problem or 'nothing was wrong'}", file=sys.stderr)
    written = rec.message_count if rec.written is None else rec.written
    print(f"wrote {out}: {written:,} messages, {rec.duration_s:.1f} s", file=sys.stderr)
    return 0


def _publish_status(
    session: Any, rec: Recorder, device: str, started: float, last: list[float]
) -> None:
    """``vdamp/<device>/status`` of a running ``vdamp record``; ``last`` = [time, messages]."""
    s = rec.stats
    now = time.monotonic()
    rate = (s.messages - last[1]) / (now - last[0]) if now > last[0] else 0.0
    last[:] = [now, s.messages]
    try:
        status = wire.Status(
            service="recorder",
            device=device,
            stamp_ns=time.time_ns(),
            pid=os.getpid(),
            rate_hz=max(0.0, rate),
            counts={
                "received": s.received,
                "published": s.messages,
                "dropped": s.dropped,
                "rejected": s.ignored,
            },
            uptime_s=time.monotonic() - started,
            last_error=s.error,
            extra={"path": s.path or "", "bytes": s.bytes},
        )
        session.put(wire.status_key(device), status.to_json(), encoding=wire.ENCODING)
    except Exception:
        pass


def _status_device() -> str:
    host = "".join(c if c.isalnum() or c in "_.-" else "-" for c in socket.gethostname())
    return ("recorder-" + host)[:64]


def run(args: argparse.Namespace) -> int:
    if args.repair:
        return _repair(args)
    if args.duration is not None and not args.duration > 0:
        raise CliError(f"--duration {args.duration}: must be > 0 seconds")
    devices = args.device
    if devices:
        for d in devices:
            try:
                wire.check_device(d)
            except wire.WireError as exc:
                raise CliError(f"--device {d!r}: {str(exc).split(': ', 1)[-1]}") from None
    if not (math.isfinite(args.state_timeout) and 0 <= args.state_timeout <= 60):
        raise CliError(
            f"--state-timeout {args.state_timeout}: must be in [0, 60] seconds (0: do not ask)"
        )
    if args.output is not None and not args.output:
        raise CliError("-o: empty; name the MCAP file to write (or leave -o out)")
    if args.output and os.path.isdir(args.output):
        raise CliError(
            f"-o {args.output}: is a folder; -o names the file to write "
            f"(--folder {args.output} records into that folder, naming the file itself)"
        )
    if args.output and os.path.exists(args.output):
        raise CliError(f"{args.output}: already exists; choose another file")
    if not args.output:
        check_folder(args.folder, "--folder")

    from vdamp_dash.live.zenoh_conf import open_session

    stop = threading.Event()

    def on_signal(signum: int, frame: Any) -> None:
        stop.set()

    old = {}
    if threading.current_thread() is threading.main_thread():
        old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with open_session(args) as session:
            rec = Recorder(
                session,
                args.folder,
                devices,
                path=args.output,
                state_timeout_s=args.state_timeout,
                on_error=lambda msg: stop.set(),
            )
            try:
                path = rec.start()
            except RecorderError as exc:
                raise CliError(str(exc)) from None
            got = ", ".join(sorted(rec.states)) or "none answered"
            print(f"recording to {path} (estimator state: {got})", file=sys.stderr, flush=True)
            started = time.monotonic()
            status_device = _status_device()
            # one line rewritten in place on a terminal; one line per update in a log file
            tty = sys.stderr.isatty()
            lead, tail = ("\r", "") if tty else ("", "\n")
            last = [started, 0.0]
            try:
                while not stop.is_set():
                    left = None if args.duration is None else args.duration - rec.stats.duration_s
                    if left is not None and left <= 0:
                        break
                    stop.wait(1.0 if left is None else min(1.0, left))
                    _publish_status(session, rec, status_device, started, last)
                    if not args.quiet:
                        s = rec.stats
                        print(
                            f"{lead}{os.path.basename(path)}: "
                            f"{s.messages:,} messages, {human_bytes(s.bytes)}, "
                            f"{s.dropped:,} dropped, {s.duration_s:.0f} s",
                            end=tail,
                            file=sys.stderr,
                            flush=True,
                        )
            finally:
                final = rec.stop()
                if not args.quiet and tty:
                    print(file=sys.stderr)
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
    print(
        f"wrote {final.path}: {final.messages:,} messages, {human_bytes(final.bytes)}, "
        f"{final.dropped:,} dropped, {final.duration_s:.1f} s",
        file=sys.stderr,
    )
    if final.ignored:
        print(
            f"  {final.ignored:,} messages not recorded; the last: {final.last_ignored}",
            file=sys.stderr,
        )
    if final.error:
        print(f"vdamp: error: {final.error}", file=sys.stderr)
        if final.path:  # what a reader gets of it (the messages after the last chunk are lost)
            try:
                with open_recording(final.path) as back:
                    readable = sum(back.counts.values())
                print(f"{final.path}: {readable:,} messages can be read", file=sys.stderr)
            except (RecordingError, OSError) as exc:
                print(f"{final.path}: cannot be read back: {exc}", file=sys.stderr)
        return 1
    return 0
