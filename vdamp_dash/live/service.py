"""Plumbing shared by the Zenoh services (``vdamp sim``, ``vdamp estimator``, ``vdamp play-csv``,
the hardware :class:`~vdamp_dash.live.publisher.DevicePublisher`).

Nothing here talks to the network: the services are thin shells that call these pieces.

- :func:`stop_on_signals`: SIGINT and SIGTERM set a :class:`threading.Event` (a second one
  interrupts for real).
- :class:`SeqTracker`: classifies each sample's ``seq`` (next, gap, duplicate, out of order,
  device restart), so a restarted device is resynchronised instead of counted out of order for
  ever.
- :class:`RateLimitedLog`: the first occurrence of each kind of problem is logged at once, later
  ones as one summary line per 10 s.
- :class:`LatencyStats`, :class:`RateMeter`, :class:`Periodic`: what a status reports.
- :func:`make_status`: a :class:`vdamp_dash.wire.Status` with the common fields filled in.
- :func:`compile_kernels`: the numba kernels a service calls live, compiled before its clock
  starts (a slow first start said in words).
"""

from __future__ import annotations

import enum
import gc
import logging
import math
import os
import secrets
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from typing import Any, TextIO

import numpy as np
import numpy.typing as npt

from vdamp_dash import wire

#: seconds between two statuses of a service
STATUS_PERIOD = 1.0
#: seconds between two summary lines of one kind of repeated problem
LOG_SUMMARY_PERIOD = 10.0
#: a ``seq`` this far below the last one means the device restarted (not a late sample)
RESTART_GAP = 500
#: live changes (configs, references, excitations) of one kind logged at once per
#: LOG_SUMMARY_PERIOD; the rest of a flood of them is summarised (:func:`change_log`)
CHANGES_LOGGED = 10

_startup_log = logging.getLogger("vdamp.startup")

FloatArray = npt.NDArray[np.float64]


def new_boot_id() -> str:
    """A random id for one run of a device (16 hex digits), sent as the sample field ``boot``."""
    return secrets.token_hex(8)


# --------------------------------------------------------------------------------------------
# Signals
# --------------------------------------------------------------------------------------------


@contextmanager
def deferred_sigint() -> Iterator[None]:
    """Hold a Ctrl-C (SIGINT) that comes within the block until its end, then deliver it to
    the handler there was before: for code that catches every exception, KeyboardInterrupt
    included (trimesh's import does, around its optional imports, for about half a second),
    which would otherwise swallow it. A SIGINT ignored before (a command started with ``&`` by
    a non-interactive shell) stays ignored; outside the main thread nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = signal.getsignal(signal.SIGINT)
    if before is signal.SIG_IGN or before is None:
        yield
        return
    got: list[int] = []
    signal.signal(signal.SIGINT, lambda signum, frame: got.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, before)
        if got:
            signal.raise_signal(signal.SIGINT)


@contextmanager
def stop_on_signals(stop: threading.Event) -> Iterator[threading.Event]:
    """Within the block, SIGINT (Ctrl-C) and SIGTERM set ``stop`` instead of killing the process.

    The service loop sees ``stop`` and returns, so its subscribers are undeclared and its session
    closed. A second signal while stopping raises :class:`KeyboardInterrupt` (SIGINT) or exits
    with status 143 (SIGTERM), for a process that does not stop by itself. Outside the main thread
    (a service run inside another program) signals are left alone.
    """
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous: dict[int, Any] = {}

    def handler(signum: int, frame: object) -> None:
        if stop.is_set():
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            raise SystemExit(128 + signum)
        stop.set()

    for signum in (signal.SIGINT, signal.SIGTERM):
        previous[signum] = signal.signal(signum, handler)
    try:
        yield stop
    finally:
        for signum, old in previous.items():
            signal.signal(signum, old)


def settle() -> None:
    """Collect garbage once and freeze what survives (modules, compiled kernels), for services.

    The cyclic garbage collector then never walks those objects again: its full collections
    stay short while the service runs (no latency spikes from numba's and numpy's object
    graphs), and the process exits in tens of milliseconds instead of a second spent in the
    final collection. Call it once, after the imports and warm-up, before the main loop.
    """
    gc.collect()
    gc.freeze()


#: a start-up step still running after this long (s) is announced, so that a user knows why
#: nothing happens yet
SLOW_START_S = 1.0


def compile_kernels(
    program: str, kernels: Mapping[str, Callable[[], bool]], out: TextIO | None = None
) -> bool:
    """Compile (or load from numba's cache) the numba kernels a service calls live, before its
    clock starts; True if any had to be compiled.

    Parameters
    ----------
    program : str
        What ``out`` names as speaking, e.g. ``"vdamp demo"``.
    kernels : mapping of str to callable
        What each kernel serves for a user (``"the estimator"``) to the function that compiles
        it and returns whether it had to (``estimator.rls.compile_kernel``).
    out : text stream, optional
        Where a slow start is announced (default ``sys.stderr``).

    A kernel compiled on a service's first sample stalls, for the seconds of its compilation,
    the thread that delivered the sample: in ``vdamp demo`` the simulator's publishing thread
    itself (Zenoh hands a sample to a subscriber of the same session on the thread that puts
    it), which then skipped the seconds of samples it had missed; and the interpreter's lock,
    held for much of it, slows every other thread. Compiling is slow once per install (numba then
    keeps the machine code on disk: ``__pycache__`` beside the sources, or ``NUMBA_CACHE_DIR``);
    when this takes longer than :data:`SLOW_START_S`, ``out`` says once what is going on. The
    outcome is logged at info level on ``vdamp.startup``.
    """
    out = sys.stderr if out is None else out
    what = _and(list(kernels))
    them = "it" if len(kernels) == 1 else "them"
    note = threading.Timer(
        SLOW_START_S,
        lambda: print(
            f"{program}: getting {what} ready: compiling {them} for this machine takes a few "
            f"seconds, once per install (later starts load {them} from numba's cache)",
            file=out,
            flush=True,
        ),
    )
    note.daemon = True
    t0 = time.monotonic()
    note.start()
    try:
        compiled = [name for name, compile_ in kernels.items() if compile_()]
    finally:
        note.cancel()
    took = time.monotonic() - t0
    if compiled:
        _startup_log.info("compiled %s in %.1f s (numba, cached now)", _and(compiled), took)
    else:
        _startup_log.info("loaded %s from numba's cache in %.2f s", what, took)
    return bool(compiled)


def _and(names: list[str]) -> str:
    """``"a"``, ``"a and b"``, ``"a, b and c"``."""
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


# --------------------------------------------------------------------------------------------
# Sequence numbers
# --------------------------------------------------------------------------------------------


class Seq(enum.Enum):
    """What a sample's ``seq`` says, relative to the last accepted sample of its device."""

    FIRST = "first"  #: the first sample seen from the device: accepted
    NEXT = "next"  #: last + 1: accepted
    GAP = "gap"  #: beyond last + 1: accepted; the samples in between are missing
    DUPLICATE = "duplicate"  #: equal to the last one: ignored
    OUT_OF_ORDER = "out_of_order"  #: a little below the last one (late): ignored
    RESTART = "restart"  #: the device restarted (new ``boot``, or far below): accepted, resync


class SeqTracker:
    """Sans-IO bookkeeping of one device's sample sequence numbers.

    A device restart is recognised by a change of the sample's ``boot`` field, or, for devices
    that do not send one, by ``seq`` going back by more than ``restart_gap``; samples a little
    below the last one are late and are ignored (the recursion cannot go back in time).

    Examples
    --------
    >>> t = SeqTracker()
    >>> [t.check(s, boot="b1")[0].value for s in (0, 1, 3, 3, 2)]
    ['first', 'next', 'gap', 'duplicate', 'out_of_order']
    >>> t.check(0, boot="b2")[0].value  # another boot id: the device restarted
    'restart'
    >>> t.check(900)[0].value, t.check(100)[0].value  # no boot id: back by more than 500
    ('gap', 'restart')
    """

    def __init__(self, restart_gap: int = RESTART_GAP) -> None:
        self.restart_gap = int(restart_gap)
        self.last: int | None = None
        self.boot: str | None = None

    def reset(self) -> None:
        self.last = None
        self.boot = None

    def check(self, seq: int, boot: str | None = None) -> tuple[Seq, int]:
        """Classify ``seq``; returns ``(verdict, number of missing samples before it)``.

        Accepted samples (FIRST, NEXT, GAP, RESTART) become the new reference.
        """
        last = self.last
        if last is None:
            verdict, missing = Seq.FIRST, 0
        elif boot is not None and self.boot is not None and boot != self.boot:
            verdict, missing = Seq.RESTART, 0
        elif seq == last + 1:
            verdict, missing = Seq.NEXT, 0
        elif seq > last:
            verdict, missing = Seq.GAP, seq - last - 1
        elif seq == last:
            return Seq.DUPLICATE, 0
        elif last - seq > self.restart_gap:
            verdict, missing = Seq.RESTART, 0
        else:
            return Seq.OUT_OF_ORDER, 0
        self.last = seq
        if boot is not None:
            self.boot = boot
        return verdict, missing


# --------------------------------------------------------------------------------------------
# Logging without flooding
# --------------------------------------------------------------------------------------------


class RateLimitedLog:
    """Log the first problem of each kind at once, then one summary per ``period`` seconds.

    Parameters
    ----------
    logger : logging.Logger
        Where the lines go.
    period : float
        Seconds between two lines of one kind.
    clock : callable
        ``time.monotonic`` (tests pass a fake).
    level : int
        The lines' level: WARNING (problems), or INFO for news that may come in floods (the
        live changes a service applies).
    burst : int
        Occurrences of a kind logged at once in a ``period`` before the rest are summarised
        (1: the first only); a kind quiet for a ``period`` starts afresh.

    Examples
    --------
    A flood of 1,000 malformed samples a second gives one line at once, then one line such as
    ``"rejected sample: 9,999 more in the last 10 s; last: velocity[0]: must be finite"``
    every 10 s (written by :meth:`flush`, which the services call about once a second).
    """

    def __init__(
        self,
        logger: logging.Logger,
        period: float = LOG_SUMMARY_PERIOD,
        clock: Callable[[], float] = time.monotonic,
        *,
        level: int = logging.WARNING,
        burst: int = 1,
    ) -> None:
        self.logger = logger
        self.period = float(period)
        self.clock = clock
        self.level = level
        self.burst = max(1, int(burst))
        # kind -> [start of its period, occurrences not logged since, last message, lines
        # logged at once in the period]
        self._kinds: dict[str, list[Any]] = {}
        self._lock = threading.Lock()

    def warning(self, kind: str, message: str) -> None:
        """Report one occurrence of a problem of ``kind`` (e.g. ``"rejected sample"``)."""
        self.report(kind, message)

    def report(self, kind: str, message: str) -> None:
        """Report one occurrence of ``kind`` (logged at the log's ``level``)."""
        now = self.clock()
        with self._lock:
            entry = self._kinds.get(kind)
            if entry is None:
                self._kinds[kind] = [now, 0, message, 1]
                line = f"{kind}: {message}"
            else:
                if not entry[1] and now - entry[0] >= self.period:  # quiet for a period
                    entry[0], entry[3] = now, 0
                if not entry[1] and entry[3] < self.burst:
                    entry[2] = message
                    entry[3] += 1
                    line = f"{kind}: {message}"
                else:
                    entry[1] += 1
                    entry[2] = message
                    line = (
                        self._summary(kind, entry, now) if now - entry[0] >= self.period else None
                    )
        if line is not None:
            self.logger.log(self.level, line)

    def flush(self) -> None:
        """Write the summaries that are due (call this periodically)."""
        now = self.clock()
        lines = []
        with self._lock:
            for kind, entry in self._kinds.items():
                if entry[1] and now - entry[0] >= self.period:
                    lines.append(self._summary(kind, entry, now))
        for line in lines:
            self.logger.log(self.level, line)

    def _summary(self, kind: str, entry: list[Any], now: float) -> str:
        line = f"{kind}: {entry[1]:,} more in the last {now - entry[0]:.0f} s; last: {entry[2]}"
        entry[0], entry[1], entry[3] = now, 0, self.burst  # (the rest of the flood: summarised)
        return line


def change_log(logger: logging.Logger) -> RateLimitedLog:
    """The log of the live changes a service applies: INFO lines, :data:`CHANGES_LOGGED` of a
    kind at once per period, then a summary (a flood of valid changes does not flood the log)."""
    return RateLimitedLog(logger, level=logging.INFO, burst=CHANGES_LOGGED)


def setup_logging(level: str = "info") -> None:
    """Log lines ``vdamp <service>: message`` to stderr (the CLI commands call this)."""
    root = logging.getLogger("vdamp")
    if not root.handlers:
        handler = logging.StreamHandler()
        handler.setFormatter(logging.Formatter("%(name)s: %(message)s"))
        root.addHandler(handler)
        root.propagate = False
    root.setLevel(level.upper())


# --------------------------------------------------------------------------------------------
# Status figures
# --------------------------------------------------------------------------------------------


class LatencyStats:
    """Latencies of the current status interval: nanoseconds in, ``p50/p99/max`` in ms out.

    Holds at most ``capacity`` values per interval (the newest win), so memory is bounded
    whatever the rate.
    """

    def __init__(self, capacity: int = 1 << 14) -> None:
        self._buf = np.zeros(capacity, dtype=np.int64)
        self._n = 0

    def add(self, ns: int) -> None:
        self._buf[self._n % self._buf.shape[0]] = ns
        self._n += 1

    def __len__(self) -> int:
        return min(self._n, self._buf.shape[0])

    def summary(self, reset: bool = True) -> dict[str, float] | None:
        """``{"p50": ms, "p99": ms, "max": ms}`` of the values added since the last reset."""
        n = len(self)
        if n == 0:
            return None
        values = self._buf[:n] / 1e6
        p50, p99 = np.percentile(values, (50, 99))
        out = {"p50": round(float(p50), 4), "p99": round(float(p99), 4)}
        out["max"] = round(float(values.max()), 4)
        if reset:
            self._n = 0
        return {k: max(v, 0.0) for k, v in out.items()}


class RateMeter:
    """Events per second between two calls of :meth:`rate`."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self.count = 0
        self._t0 = clock()

    def tick(self, n: int = 1) -> None:
        self.count += n

    def rate(self) -> float:
        now = self.clock()
        dt = now - self._t0
        value = self.count / dt if dt > 0 else 0.0
        self.count, self._t0 = 0, now
        return value


class Periodic:
    """``due()`` is True once per ``period`` seconds (on a monotonic clock, without drift)."""

    def __init__(
        self,
        period: float = STATUS_PERIOD,
        clock: Callable[[], float] = time.monotonic,
        first: float | None = None,
    ) -> None:
        self.period = float(period)
        self.clock = clock
        self.next = clock() + (self.period if first is None else first)

    def due(self) -> bool:
        now = self.clock()
        if now < self.next:
            return False
        self.next += self.period
        if self.next <= now:  # fell behind (suspended): do not fire a burst
            self.next = now + self.period
        return True


def make_status(
    service: str,
    device: str,
    started: float,
    counts: Mapping[str, int],
    rate_hz: float,
    *,
    latency_ms: Mapping[str, float] | None = None,
    params: Mapping[str, Any] | None = None,
    last_error: str | None = None,
    extra: Mapping[str, Any] | None = None,
) -> wire.Status:
    """A :class:`wire.Status` stamped now; ``started`` is the service's ``time.monotonic()``.

    ``last_error`` is made valid Unicode first (:func:`valid_text`): a reason naming a field of
    a refused payload may hold what the payload held."""
    return wire.Status(
        service=service,
        device=device,
        stamp_ns=time.time_ns(),
        pid=os.getpid(),
        rate_hz=round(max(rate_hz, 0.0), 3),
        counts={k: min(v, wire.INT64_MAX) for k, v in counts.items()},  # (a seq jump of 2**63)
        uptime_s=round(max(time.monotonic() - started, 0.0), 3),
        latency_ms=latency_ms,
        params=params,
        last_error=None if last_error is None else valid_text(last_error),
        extra=dict(extra or {}),
    )


valid_text = wire.valid_text


def all_within(values: FloatArray, limit: float) -> bool:
    """True if every value is finite and ``|value| <= limit`` (NaN fails the comparison)."""
    return bool(np.all(np.abs(values) <= limit))


def finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None


class BackgroundService:
    """``start()``/``stop()``/``with`` for a service whose ``run(stop_event)`` blocks.

    Subclasses set ``self._stop = threading.Event()``, ``self._thread = None`` and
    ``self.error = None`` and name their thread with :meth:`_thread_name`.
    """

    _stop: threading.Event
    _thread: threading.Thread | None
    error: BaseException | None

    def run(self, stop: threading.Event) -> None:  # pragma: no cover - defined by subclasses
        raise NotImplementedError

    def _thread_name(self) -> str:
        return f"vdamp-{type(self).__name__}"

    def start(self):
        """Run in a background thread (until :meth:`stop`)."""
        if self._thread is not None:
            raise RuntimeError("already started")
        self._stop.clear()

        def target() -> None:
            try:
                self.run(self._stop)
            except BaseException as exc:  # kept for the owner to inspect
                self.error = exc
                logging.getLogger("vdamp").exception("%s stopped", self._thread_name())

        self._thread = threading.Thread(target=target, name=self._thread_name(), daemon=True)
        self._thread.start()
        return self

    @property
    def running(self) -> bool:
        """Whether the service's thread is running (started and not yet returned)."""
        return self._thread is not None and self._thread.is_alive()

    def stop(self, timeout: float = 3.0) -> None:
        """Stop the background thread and wait for it (undeclares everything)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
