"""The dashboard's data, without viser or Zenoh: ring buffers, windows, decimation, readouts.

Data flow inside the dashboard::

    zenoh RingChannel --> ingest thread: wire.decode_* --> DeviceData.add_samples / add_estimates
                                                              (numpy ring buffers, one lock)
    refresh thread (>= 20 Hz): DeviceData.window(...) --> minmax_decimate --> uPlot data

Every chart series gets at most ``max_points`` points: above that the window is cut into buckets
and each bucket keeps its minimum and its maximum, in the order they occurred (PlotJuggler's
trick), so a one-sample spike stays visible at any zoom. Bucket edges are aligned to the absolute
row count of the buffer and the bucket size is a power of two, so the picture does not shimmer
as the window slides.

Times are float seconds since the device's first sample (its "session"); a device whose ``seq``
or ``stamp_ns`` jumps back (a restarted simulator, a replay seeking back) starts a new session
and its buffers are cleared.
"""

from __future__ import annotations

import math
import threading
import time
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np
import numpy.typing as npt

from vdamp_dash import wire
from vdamp_dash.dashboard.decode import (
    SAMPLE_COLUMNS,
    EstimateBlock,
    SampleBlock,
    decode_estimates,
    decode_samples,
)
from vdamp_dash.dashboard.web_flags import WINDOW_MAX_S, WINDOW_MIN_S
from vdamp_dash.limits import DASH_BUFFER_BYTES

FloatArray = npt.NDArray[np.float64]

#: the default number of rows kept per device (65.5 s at 1 kHz: the longest window and a margin)
DEFAULT_CAPACITY = 1 << 16
#: bound on the floats a device's buffers may hold (capacity shrinks for devices with many joints)
MAX_FLOATS_PER_DEVICE = 12_000_000
#: a time step back larger than this (s) starts a new session
RESTART_BACK_S = 0.5
#: a fixed session origin (a replay's start) is taken by a device whose first sample is
#: stamped from this much before it to this much after it (ns)
FIXED_ORIGIN_SLACK_NS = 60 * 1_000_000_000
FIXED_ORIGIN_SPAN_NS = 7 * 86_400 * 1_000_000_000
#: the received sample rate is measured over this long (s); a device silent for longer has 0 Hz
RATE_WINDOW_S = 2.0
#: a service's status (published about once a second) older than this (s) is stale
STATUS_STALE_S = 3.0
#: the most devices the dashboard keeps (buffers, menu entries), and the most devices it keeps
#: statuses, references and configs of without samples: names anyone can make up must not fill
#: its memory. A new device beyond them takes the place of the one heard from longest ago, if
#: that one has been silent for RATE_WINDOW_S; else its samples are rejected (and counted).
MAX_DEVICES = 64
#: the most services whose statuses the dashboard keeps per device (a status names its service
#: with any string): beyond it, the one heard from longest ago goes
MAX_SERVICES = 16

# Columns of the sample buffer: time, seq, then one block of J columns per field.
SAMPLE_FIELDS = SAMPLE_COLUMNS
# Columns of the estimate buffer: time, seq, config_rev, order, then per-joint blocks; "torque" and
# "damping_ref" are the measured torque and the reference of the sample each estimate answers.
# "re_damping" is the damping re-estimated by a replay (vdamp/D/reestimate) for the same sample.
ESTIMATE_FIELDS = (
    "damping",
    "damping_std",
    "torque_est",
    "forgetting",
    "torque",
    "damping_ref",
    "re_damping",
)


class RingBuffer:
    """The newest ``capacity`` rows of ``columns`` float64 columns.

    Every row is stored twice, at ``i`` and ``i + capacity``, so that the newest ``n`` rows are
    always one contiguous slice (no copy, no wrap-around case).

    Parameters
    ----------
    capacity : int
        Rows kept, >= 1.
    columns : int
        Columns per row, >= 1.
    """

    def __init__(self, capacity: int, columns: int) -> None:
        if capacity < 1 or columns < 1:
            raise ValueError(f"capacity and columns must be >= 1, got {capacity}, {columns}")
        self.capacity = int(capacity)
        self.columns = int(columns)
        self._data = np.zeros((2 * self.capacity, self.columns))
        #: rows written since creation (or the last clear)
        self.total = 0
        #: how many times the buffer was cleared (caches of its rows check it)
        self.generation = 0

    def __len__(self) -> int:
        return min(self.total, self.capacity)

    def clear(self) -> None:
        self.total = 0
        self.generation += 1

    def extend(self, rows: npt.ArrayLike) -> None:
        """Append rows, shape ``(n, columns)``; only the newest ``capacity`` are kept."""
        rows = np.asarray(rows, dtype=np.float64)
        if rows.ndim != 2 or rows.shape[1] != self.columns:
            raise ValueError(f"rows: expected shape (n, {self.columns}), got {rows.shape}")
        n = rows.shape[0]
        if n == 0:
            return
        cap = self.capacity
        if n > cap:
            self.total += n - cap
            rows = rows[-cap:]
            n = cap
        start = self.total % cap
        first = min(n, cap - start)
        for offset in (0, cap):
            self._data[offset + start : offset + start + first] = rows[:first]
            if first < n:
                self._data[offset : offset + n - first] = rows[first:]
        self.total += n

    def latest(self, n: int | None = None) -> FloatArray:
        """The newest ``n`` rows (all kept rows by default), oldest first, as a view."""
        size = len(self)
        n = size if n is None else max(0, min(int(n), size))
        end = self.total % self.capacity + self.capacity
        return self._data[end - n : end]

    def assign(self, n: int, rows: npt.NDArray[np.int64], col: int, values: FloatArray) -> None:
        """Overwrite ``latest(n)[rows, col:col + k]`` with ``values`` (k columns), both copies."""
        end = self.total % self.capacity + self.capacity
        i = end - n + np.asarray(rows, dtype=np.int64)
        twin = np.where(i >= self.capacity, i - self.capacity, i + self.capacity)
        k = values.shape[1]
        self._data[i, col : col + k] = values
        self._data[twin, col : col + k] = values

    def last(self) -> FloatArray | None:
        """The newest row (a view), or None when empty."""
        return self.latest(1)[0] if self.total else None

    def since(self, t0: float, column: int = 0) -> tuple[FloatArray, int]:
        """The kept rows whose ``column`` (non-decreasing, e.g. time) is >= ``t0``.

        Returns
        -------
        rows : ndarray, shape (n, columns)
            A view, oldest first.
        first : int
            The absolute index (count of rows written before it) of ``rows[0]``.
        """
        rows = self.latest()
        i = int(np.searchsorted(rows[:, column], t0, side="left"))
        return rows[i:], self.total - rows.shape[0] + i


@numba.njit(cache=True, nogil=True)
def _minmax_buckets(x, y, starts, ends, x_out, y_out):  # pragma: no cover - compiled
    inf = np.inf
    for b in range(starts.shape[0]):
        s, e = starts[b], ends[b]
        x_out[2 * b] = x[s]
        x_out[2 * b + 1] = x[e - 1]
        for c in range(y.shape[1]):
            lo, hi, i_lo, i_hi = inf, -inf, -1, -1
            for i in range(s, e):
                v = y[i, c]
                if v < lo:  # NaN compares false: ignored
                    lo, i_lo = v, i
                if v > hi:
                    hi, i_hi = v, i
            if i_lo < 0:
                y_out[2 * b, c] = np.nan
                y_out[2 * b + 1, c] = np.nan
            elif i_lo <= i_hi:
                y_out[2 * b, c] = lo
                y_out[2 * b + 1, c] = hi
            else:
                y_out[2 * b, c] = hi
                y_out[2 * b + 1, c] = lo


def compile_kernels() -> bool:
    """Compile :func:`_minmax_buckets` for the arguments :func:`minmax_decimate` and
    :class:`BucketCache` give it (the same types), or load it from numba's on-disk cache; True if
    it had to be compiled. A second of work once per install, with the interpreter's lock held:
    ``vdamp demo`` and ``vdamp dash`` call it before they start, not at a page's first chart."""
    misses = sum(_minmax_buckets.stats.cache_misses.values())
    minmax_decimate(np.arange(8.0), np.zeros((8, 2)), 4)
    return sum(_minmax_buckets.stats.cache_misses.values()) > misses


def bucket_size(n: int, max_points: int) -> int:
    """The smallest power of two ``b`` such that ``n`` rows, cut at any alignment into buckets
    of ``b``, make at most ``max_points // 2`` buckets (head and tail may be partial)."""
    nb_max = max_points // 2
    b = 1
    while (n + 2 * b - 2) // b > nb_max:
        b <<= 1
    return b


def minmax_decimate(
    x: FloatArray, y: FloatArray, max_points: int, first_index: int = 0
) -> tuple[FloatArray, FloatArray]:
    """Min/max decimation for display: at most ``max_points`` points, extremes kept.

    Parameters
    ----------
    x : ndarray, shape (n,)
        Non-decreasing abscissae.
    y : ndarray, shape (n, k)
        ``k`` series. NaN entries are ignored; a bucket of NaN only gives NaN.
    max_points : int
        Largest number of output points, >= 4.
    first_index : int
        Absolute index of row 0, so that bucket edges stay put while a window slides.

    Returns
    -------
    x_out : ndarray, shape (m,)
    y_out : ndarray, shape (m, k)
        With ``n <= max_points``, copies of the inputs. Otherwise the rows are grouped in
        buckets of ``b`` consecutive rows (:func:`bucket_size`), edges at absolute indices that
        are multiples of ``b``; each bucket gives two points, at its first and its last
        abscissa, holding for every series its minimum and its maximum in the order in which
        they occur.
    """
    if max_points < 4:
        raise ValueError(f"max_points: must be >= 4, got {max_points}")
    n = x.shape[0]
    y = np.asarray(y, dtype=np.float64)
    if y.ndim == 1:
        y = y[:, None]
    if n <= max_points:
        return np.array(x, dtype=np.float64), np.array(y)
    b = bucket_size(n, max_points)
    head = (-first_index) % b
    starts = np.concatenate((np.zeros(1, np.int64), np.arange(head or b, n, b, dtype=np.int64)))
    ends = np.append(starts[1:], n)
    x_out = np.empty(2 * starts.shape[0])
    y_out = np.empty((2 * starts.shape[0], y.shape[1]))
    _minmax_buckets(
        np.ascontiguousarray(x, dtype=np.float64),
        np.ascontiguousarray(y),
        starts,
        ends,
        x_out,
        y_out,
    )
    return x_out, y_out


class BucketCache:
    """The min/max buckets of some columns of a :class:`RingBuffer`, each computed once.

    What :func:`minmax_decimate` computes over a window, kept up to date as rows arrive: a
    bucket of ``b`` rows (absolute indices ``[i b, (i + 1) b)``) is reduced once, when it is
    complete, so a refresh costs the new rows and the points drawn, not the whole window.

    Parameters
    ----------
    source : RingBuffer
        The rows.
    extract : callable
        ``extract(rows) -> (x, y)``: the abscissae ``(n,)`` and the ``k`` series ``(n, k)`` of a
        block of rows.
    width : int
        ``k``.
    b : int
        Rows per bucket.
    """

    def __init__(
        self,
        source: RingBuffer,
        extract: Callable[[FloatArray], tuple[FloatArray, FloatArray]],
        width: int,
        b: int,
    ) -> None:
        self.source, self.extract, self.width, self.b = source, extract, int(width), int(b)
        self._slots = source.capacity // self.b + 2
        self._x = np.empty((self._slots, 2))
        self._y = np.empty((self._slots, 2, self.width))
        self._gen = -1
        self._first = 0  # first bucket id computed since the last reset
        self._next = 0  # next bucket id to compute

    def _reduce(self, rows: FloatArray) -> tuple[FloatArray, FloatArray]:
        x, y = self.extract(rows)
        n = x.shape[0]
        starts = np.arange(0, n, self.b, dtype=np.int64)
        ends = np.minimum(starts + self.b, n)
        x_out = np.empty(2 * starts.shape[0])
        y_out = np.empty((2 * starts.shape[0], self.width))
        _minmax_buckets(
            np.ascontiguousarray(x, dtype=np.float64),
            np.ascontiguousarray(y, dtype=np.float64),
            starts,
            ends,
            x_out,
            y_out,
        )
        return x_out, y_out

    def update(self) -> None:
        """Reduce the buckets completed since the last call."""
        src, b = self.source, self.b
        oldest = src.total - len(src)
        first_whole = -(-oldest // b)
        if src.generation != self._gen:
            self._gen = src.generation
            self._first = self._next = first_whole
        start = max(self._next, first_whole)
        end = src.total // b
        if end > start:
            start = max(start, end - self._slots + 1)
            rows = src.latest(src.total - start * b)[: (end - start) * b]
            x, y = self._reduce(rows)
            slots = np.arange(start, end) % self._slots
            self._x[slots] = x.reshape(-1, 2)
            self._y[slots] = y.reshape(-1, 2, self.width)
            if start > self._next:
                self._first = start
        self._next = max(self._next, end)

    def window(self, t0: float) -> tuple[FloatArray, FloatArray]:
        """The buckets that start at or after ``t0``, and the newest rows' partial bucket."""
        self.update()
        src, b = self.source, self.b
        first = max(self._first, self._next - self._slots + 1, -(-(src.total - len(src)) // b))
        ids = np.arange(first, self._next)
        slots = ids % self._slots
        i = int(np.searchsorted(self._x[slots, 0], t0, side="left"))
        x = self._x[slots[i:]].reshape(-1)
        y = self._y[slots[i:]].reshape(-1, self.width)
        tail = src.total - self._next * b
        if 0 < tail <= len(src):
            tx, ty = self._reduce(src.latest(tail))
            keep = tx >= t0
            x, y = np.concatenate((x, tx[keep])), np.concatenate((y, ty[keep]))
        return x, y


def finite_or_zero(y: FloatArray) -> FloatArray:
    """``y`` with a series that has no finite value replaced by zeros.

    uPlot loses the whole y scale of a chart when one of its series has no finite value.
    """
    if y.size and not np.isfinite(y).any():
        return np.zeros_like(y)
    return y


def clamp_window(seconds: float) -> float:
    """The displayed window, clamped to ``[WINDOW_MIN_S, WINDOW_MAX_S]``."""
    if not math.isfinite(seconds):
        return WINDOW_MAX_S
    return min(WINDOW_MAX_S, max(WINDOW_MIN_S, float(seconds)))


def nrmse_percent(measured: FloatArray, estimated: FloatArray) -> float:
    """Eq. 30: RMS of ``measured - estimated`` over the range of ``measured``, in percent.

    NaN when fewer than two finite pairs or a zero range.
    """
    ok = np.isfinite(measured) & np.isfinite(estimated)
    if ok.sum() < 2:
        return math.nan
    m, e = measured[ok], estimated[ok]
    span = float(m.max() - m.min())
    if span <= 0:
        return math.nan
    return 100.0 * math.sqrt(float(np.mean((m - e) ** 2))) / span


#: the damping error counts only samples whose reference is at least this (N m s/rad): a
#: relative error against a D_d near 0 means nothing (eq. 31 with a0 = 0 reaches 1e-20, and
#: the readout said 1e25 %)
DAMPING_ERROR_FLOOR = 0.1


def damping_error_percent(estimate: FloatArray, reference: FloatArray) -> tuple[float, float]:
    """Relative damping error ``|D - D_d| / D_d`` in percent: (mean, max) where ``D_d`` is at
    least :data:`DAMPING_ERROR_FLOOR`."""
    ok = np.isfinite(estimate) & np.isfinite(reference) & (reference >= DAMPING_ERROR_FLOOR)
    if not ok.any():
        return math.nan, math.nan
    err = 100.0 * np.abs(estimate[ok] - reference[ok]) / reference[ok]
    return float(err.mean()), float(err.max())


def _find_seq(seqs: FloatArray, wanted: npt.NDArray[np.int64]) -> tuple[np.ndarray, np.ndarray]:
    """Rows of ``seqs`` (a recent, increasing column) holding ``wanted``: (positions, found)."""
    m = seqs.shape[0]
    if m == 0:
        return np.zeros(wanted.shape, np.int64), np.zeros(wanted.shape, bool)
    pos = (m - 1 - (int(seqs[-1]) - wanted)).clip(0, m - 1)
    ok = seqs[pos] == wanted
    if not ok.all():
        pos = np.searchsorted(np.ascontiguousarray(seqs), wanted).clip(0, m - 1)
        ok = seqs[pos] == wanted
    return pos, ok


@dataclass
class Readouts:
    """Numbers shown next to the charts for one joint over the window."""

    nrmse: float = math.nan
    damping_err_mean: float = math.nan
    damping_err_max: float = math.nan
    damping: float = math.nan
    damping_std: float = math.nan
    damping_ref: float = math.nan
    forgetting: float = math.nan
    weights: tuple[float, ...] = ()
    normal_force: float = math.nan
    position: float = math.nan
    velocity: float = math.nan


@dataclass
class Window:
    """What the charts of one joint show: decimated arrays, ready for uPlot."""

    #: sample-based series: x and columns position, velocity, normal_force, torque, damping_ref
    s_t: FloatArray
    s_y: FloatArray
    #: estimate-based series: x and columns torque, torque_est, damping_ref, damping,
    #: damping - std, damping + std, forgetting, re-estimated damping (NaN without a replay)
    e_t: FloatArray
    e_y: FloatArray
    #: coefficients of the current order: x and one column per coefficient
    w_t: FloatArray
    w_y: FloatArray
    readouts: Readouts
    #: the newest sample time, s (session time), or NaN
    t_end: float


@dataclass
class ServiceStatus:
    """The last status a service published about a device, and when it arrived."""

    status: wire.Status
    received: float  # time.monotonic()

    def age(self, now: float) -> float:
        """Seconds since it arrived, at ``now`` (``time.monotonic()``)."""
        return now - self.received

    def stale(self, now: float) -> bool:
        """Whether the service has been silent for more than :data:`STATUS_STALE_S` at ``now``
        (its figures are then not live: a stopped service's last status stays)."""
        return self.age(now) > STATUS_STALE_S


@dataclass
class DeviceData:
    """Everything the dashboard keeps about one device. Not thread-safe: callers hold a lock.

    Parameters
    ----------
    name : str
        The device name ``D``.
    joints : int
        ``J``, fixed by the first sample; a sample with another J starts a new session.
    capacity : int
        Rows per ring buffer (shrunk to keep ``MAX_FLOATS_PER_DEVICE``).
    """

    name: str
    joints: int
    capacity: int = DEFAULT_CAPACITY
    origin_ns: int | None = None
    #: the origin every session takes (the replay view: the recording's start, so the charts'
    #: x is the recording's time, a seek back included); None: each session's first sample
    fixed_origin_ns: int | None = None
    #: monotonic arrival time of the last sample and estimate (None: never)
    last_sample_at: float | None = None
    last_estimate_at: float | None = None
    #: counters: samples and estimates received, seq gaps, estimates with no matching sample,
    #: payloads rejected by the wire decoder, sessions started
    counts: dict[str, int] = field(default_factory=dict)
    status: dict[str, ServiceStatus] = field(default_factory=dict)
    #: arrival-time minus stamp, ms, of the last batch of samples (the device's clock vs ours)
    latency_ms: float = math.nan
    #: recent (monotonic arrival time, samples) pairs for the received rate
    _rate_marks: list[tuple[float, int]] = field(default_factory=list)
    #: order n of the newest estimates, and the session time since when it holds
    order: int = 0
    order_since: float = -math.inf
    _last_seq: int = -1
    _last_t: float = -math.inf

    def __post_init__(self) -> None:
        j = self.joints
        s_cols = 2 + len(SAMPLE_FIELDS) * j
        e_cols = 4 + (len(ESTIMATE_FIELDS) + wire.MAX_ORDER) * j
        cap = min(self.capacity, max(1024, MAX_FLOATS_PER_DEVICE // (2 * (s_cols + e_cols))))
        self.capacity = cap
        self.samples = RingBuffer(cap, s_cols)
        self.estimates = RingBuffer(cap, e_cols)
        #: re-estimates waiting for (or joined to) their estimate: seq, then damping per joint
        self.reestimates = RingBuffer(min(cap, 16_384), 1 + j)
        for name in ("samples", "estimates", "gaps", "unmatched", "rejected", "sessions"):
            self.counts.setdefault(name, 0)

    @property
    def nbytes(self) -> int:
        """The bytes its buffers take (once filled: numpy's zeros are given pages as written)."""
        return (
            self.samples._data.nbytes + self.estimates._data.nbytes + self.reestimates._data.nbytes
        )

    # ---------------------------------------------------------------- column layout
    def s_col(self, name: str, joint: int) -> int:
        return 2 + SAMPLE_FIELDS.index(name) * self.joints + joint

    def e_col(self, name: str, joint: int) -> int:
        return 4 + ESTIMATE_FIELDS.index(name) * self.joints + joint

    def w_col(self, joint: int, i: int) -> int:
        return 4 + len(ESTIMATE_FIELDS) * self.joints + joint * wire.MAX_ORDER + i

    # ---------------------------------------------------------------- ingest
    def restart(self) -> None:
        """Start a new session: forget the data and its seq gaps (not the status)."""
        self.samples.clear()
        self.estimates.clear()
        self.reestimates.clear()
        self.origin_ns = None
        self.counts["gaps"] = 0  # (a replay seeked back would count the same gaps again)
        self._last_seq = -1
        self._last_t = -math.inf
        self.order, self.order_since = 0, -math.inf
        self.counts["sessions"] += 1

    def session_time(self, stamp_ns: npt.ArrayLike) -> FloatArray:
        """Seconds since the session's origin."""
        return (np.asarray(stamp_ns, dtype=np.int64) - (self.origin_ns or 0)) * 1e-9

    def add_samples(self, block: SampleBlock, now: float, wall_ns: int) -> None:
        """Append decoded samples (in arrival order) of this device.

        Parameters
        ----------
        block : SampleBlock
            Samples with ``joints`` joints.
        now : float
            ``time.monotonic()`` at arrival.
        wall_ns : int
            ``time.time_ns()`` at arrival (for the latency).
        """
        n = len(block)
        if n == 0:
            return
        seq, stamp = block.seq, block.stamp_ns
        if self.origin_ns is None:
            self.origin_ns = self._origin_for(int(stamp[0]))
        t = self.session_time(stamp)
        # a jump back in time or seq (restarted publisher, replay seeking back): new session
        prev_t = np.empty_like(t)
        prev_t[0], prev_t[1:] = self._last_t, t[:-1]
        prev_seq = np.empty_like(seq)
        prev_seq[0] = self._last_seq if self._last_seq >= 0 else seq[0] - 1
        prev_seq[1:] = seq[:-1]
        step = seq - prev_seq
        back = (t - prev_t < -RESTART_BACK_S) | (step < -1000)
        if back.any():
            i = int(np.flatnonzero(back)[-1])
            self.restart()
            self.add_samples(block.tail(i), now, wall_ns)
            return
        self.counts["gaps"] += int(np.maximum(step - 1, 0).sum())
        rows = np.empty((n, self.samples.columns))
        rows[:, 0] = t
        rows[:, 1] = seq
        j = self.joints
        for f, name in enumerate(SAMPLE_FIELDS):
            rows[:, 2 + f * j : 2 + (f + 1) * j] = block.fields[name]
        self.samples.extend(rows)
        self._last_seq = int(seq[-1])
        self._last_t = float(t[-1])
        self.counts["samples"] += n
        self.last_sample_at = now
        self.latency_ms = (wall_ns - int(stamp[-1])) * 1e-6
        self._rate_marks.append((now, self.counts["samples"]))
        while len(self._rate_marks) > 2 and now - self._rate_marks[1][0] > RATE_WINDOW_S:
            del self._rate_marks[0]

    def _origin_for(self, first_ns: int) -> int:
        """The origin of a session whose first sample is stamped ``first_ns``: the fixed one if
        the stamp is near it (a device whose clock was far from the recorder's gets its own),
        else that stamp's whole second."""
        fixed = self.fixed_origin_ns
        if fixed is not None and -FIXED_ORIGIN_SLACK_NS <= first_ns - fixed <= FIXED_ORIGIN_SPAN_NS:
            return fixed
        return first_ns - first_ns % 1_000_000_000

    def add_estimates(self, block: EstimateBlock, now: float) -> None:
        """Append decoded estimates, each joined with the sample it answers (by ``seq``)."""
        n = len(block)
        if n == 0:
            return
        self.last_estimate_at = now
        self.counts["estimates"] += n
        if self.origin_ns is None:
            self.counts["unmatched"] += n
            return
        seq = block.seq
        # the sample an estimate answers is among the newest ones: at the row its seq says when
        # seqs are consecutive, else found by bisection
        s_rows = self.samples.latest(min(len(self.samples), 8192))
        s_seq = s_rows[:, 1]
        pos, ok = _find_seq(s_seq, seq)
        self.counts["unmatched"] += int((~ok).sum())
        if not ok.any():
            return
        pos = pos[ok]
        j, order = self.joints, block.order
        rows = np.full((pos.shape[0], self.estimates.columns), np.nan)
        rows[:, 0] = s_rows[pos, 0]
        rows[:, 1] = seq[ok]
        rows[:, 2] = block.config_rev[ok]
        rows[:, 3] = order
        for f, name in enumerate(ESTIMATE_FIELDS[:4]):
            rows[:, 4 + f * j : 4 + (f + 1) * j] = block.fields[name][ok]
        for name in ("torque", "damping_ref"):
            c, sc = self.e_col(name, 0), self.s_col(name, 0)
            rows[:, c : c + j] = s_rows[pos, sc : sc + j]
        if len(self.reestimates):  # a replay re-estimates: its answer usually comes first
            r_rows = self.reestimates.latest(min(len(self.reestimates), 8192))
            r_pos, r_ok = _find_seq(r_rows[:, 0], rows[:, 1].astype(np.int64))
            c = self.e_col("re_damping", 0)
            rows[r_ok, c : c + j] = r_rows[r_pos[r_ok], 1 : 1 + j]
        w0 = self.w_col(0, 0)
        w = rows[:, w0 : w0 + j * wire.MAX_ORDER].reshape(-1, j, wire.MAX_ORDER)
        w[:, :, :order] = block.weights[ok]
        rows[:, w0 : w0 + j * wire.MAX_ORDER] = w.reshape(-1, j * wire.MAX_ORDER)
        # estimates arrive in sample order; one out of order is dropped rather than unsorting time
        t = rows[:, 0]
        last = self.estimates.last()
        prev = last[0] if last is not None else -math.inf
        mono = t >= np.maximum.accumulate(np.concatenate(([prev], t)))[:-1]
        rows = rows[mono]
        if rows.shape[0]:
            if order != self.order:
                self.order = order
                self.order_since = float(rows[0, 0])
            self.estimates.extend(rows)

    def add_reestimates(self, block: EstimateBlock, now: float) -> None:
        """File re-estimates (``vdamp/D/reestimate``): joined to the estimates of the same seq."""
        n = len(block)
        if n == 0 or block.joints != self.joints:
            return
        self.counts["reestimates"] = self.counts.get("reestimates", 0) + n
        rows = np.empty((n, 1 + self.joints))
        rows[:, 0] = block.seq
        rows[:, 1:] = block.fields["damping"]
        self.reestimates.extend(rows)
        e_rows = self.estimates.latest(min(len(self.estimates), 8192))  # a view: updated in place
        if e_rows.shape[0] == 0:
            return
        pos, ok = _find_seq(e_rows[:, 1], block.seq)
        if ok.any():  # estimates that came first
            self.estimates.assign(
                e_rows.shape[0], pos[ok], self.e_col("re_damping", 0), rows[ok, 1:]
            )

    def add_status(self, status: wire.Status, now: float) -> None:
        _put_status(self.status, ServiceStatus(status, now))

    def rate_hz(self, now: float) -> float:
        """Samples per second received over the last :data:`RATE_WINDOW_S` before ``now``
        (``time.monotonic()``, the clock of the arrival times).

        Measured between the arrivals of the last ~2 s (NaN with fewer than two); 0 once the
        device has sent nothing for longer than the window, so a device that stopped does not
        keep showing its last rate.
        """
        if self.last_sample_at is not None and now - self.last_sample_at > RATE_WINDOW_S:
            return 0.0
        if len(self._rate_marks) < 2:
            return math.nan
        (t0, n0), (t1, n1) = self._rate_marks[0], self._rate_marks[-1]
        return (n1 - n0) / (t1 - t0) if t1 > t0 else math.nan

    # ---------------------------------------------------------------- views
    def _extractor(
        self, kind: str, joint: int
    ) -> tuple[RingBuffer, Callable[[FloatArray], tuple[FloatArray, FloatArray]], int]:
        """The buffer, ``rows -> (x, y)`` and the width of chart group ``kind`` of ``joint``.

        Groups: ``"s"`` samples (position, velocity, normal force, torque, damping reference: what
        the charts draw with or without an estimator); ``"e"`` estimates (torque,
        estimated torque, reference, damping, damping -+ std, forgetting); ``"w"`` estimates'
        coefficients (all :data:`wire.MAX_ORDER` columns).
        """
        if kind == "s":
            names = ("position", "velocity", "normal_force", "torque", "damping_ref")
            cols = [self.s_col(n, joint) for n in names]
            return self.samples, lambda rows: (rows[:, 0], rows[:, cols]), len(cols)
        if kind == "w":
            w0 = self.w_col(joint, 0)
            return (
                self.estimates,
                lambda rows: (rows[:, 0], rows[:, w0 : w0 + wire.MAX_ORDER]),
                wire.MAX_ORDER,
            )
        c = {n: self.e_col(n, joint) for n in ESTIMATE_FIELDS}

        def extract(rows: FloatArray) -> tuple[FloatArray, FloatArray]:
            d, std = rows[:, c["damping"]], rows[:, c["damping_std"]]
            y = np.column_stack(
                (
                    rows[:, c["torque"]],
                    rows[:, c["torque_est"]],
                    rows[:, c["damping_ref"]],
                    d,
                    d - std,
                    d + std,
                    rows[:, c["forgetting"]],
                    rows[:, c["re_damping"]],
                )
            )
            return rows[:, 0], y

        return self.estimates, extract, 8

    def _decimated(
        self, kind: str, joint: int, t0: float, max_points: int
    ) -> tuple[FloatArray, FloatArray]:
        """Chart group ``kind`` of ``joint`` from ``t0`` on, at most ``max_points`` per series.

        Bucket caches are kept per group and joint while their bucket size stays within a
        factor two of the ideal (hysteresis: a window hovering around a power of two does not
        rebuild its cache at every refresh).
        """
        buf, extract, width = self._extractor(kind, joint)
        rows, _ = buf.since(t0)
        n = rows.shape[0]
        if n <= max_points:  # few enough: every row
            if n == 0:
                return np.zeros(0), np.zeros((0, width))
            x, y = extract(rows)
            return np.array(x), np.array(y)
        b = bucket_size(n, max_points)
        caches: dict[tuple[str, int], BucketCache] = self.__dict__.setdefault("_caches", {})
        cache = caches.get((kind, joint))
        if cache is None or not b <= cache.b <= 2 * b or cache.source is not buf:
            cache = caches[(kind, joint)] = BucketCache(buf, extract, width, b)
        return cache.window(t0)

    def window(self, joint: int, seconds: float, max_points: int) -> Window:
        """The decimated chart data of ``joint`` over the last ``seconds`` (fresh arrays).

        Readouts are left empty (see :meth:`readouts`, which costs a pass over the window).
        """
        if not 0 <= joint < self.joints:
            raise ValueError(f"joint: must be in [0, {self.joints - 1}], got {joint}")
        seconds = clamp_window(seconds)
        t_end = self.t_end()
        r = Readouts()
        if math.isnan(t_end):
            e = np.zeros(0)
            return Window(e, np.zeros((0, 5)), e, np.zeros((0, 8)), e, np.zeros((0, 1)), r, t_end)
        t0 = t_end - seconds
        s_t, s_y = self._decimated("s", joint, t0, max_points)
        e_t, e_y = self._decimated("e", joint, t0, max_points)
        w_t, w_y = self._decimated("w", joint, max(t0, self.order_since), max_points)
        w_y = w_y[:, : max(1, self.order)]
        if s_t.shape[0]:
            r.position, r.velocity, r.normal_force = (float(v) for v in s_y[-1, :3])
        if e_t.shape[0]:
            r.damping, r.damping_std = float(e_y[-1, 3]), float(e_y[-1, 5] - e_y[-1, 3])
        return Window(s_t, s_y, e_t, e_y, w_t, w_y, r, t_end)

    def t_end(self) -> float:
        """The newest sample (or estimate) time, s; NaN when there is none."""
        last = self.samples.last()
        t_end = float(last[0]) if last is not None else math.nan
        e_last = self.estimates.last()
        if e_last is not None and not t_end >= e_last[0]:
            t_end = float(e_last[0])
        return t_end

    def readouts(self, joint: int, seconds: float) -> Readouts:
        """NRMSE (eq. 30), damping error and the newest values of ``joint`` over the window."""
        r = Readouts()
        t_end = self.t_end()
        if math.isnan(t_end):
            return r
        t0 = t_end - clamp_window(seconds)
        s_rows, _ = self.samples.since(t0)
        if s_rows.shape[0]:
            last = s_rows[-1]
            r.position = float(last[self.s_col("position", joint)])
            r.velocity = float(last[self.s_col("velocity", joint)])
            r.normal_force = float(last[self.s_col("normal_force", joint)])
            r.damping_ref = float(last[self.s_col("damping_ref", joint)])
        e_rows, _ = self.estimates.since(t0)
        if e_rows.shape[0]:
            d = e_rows[:, self.e_col("damping", joint)]
            ref = e_rows[:, self.e_col("damping_ref", joint)]
            r.nrmse = nrmse_percent(
                e_rows[:, self.e_col("torque", joint)], e_rows[:, self.e_col("torque_est", joint)]
            )
            r.damping_err_mean, r.damping_err_max = damping_error_percent(d, ref)
            last = e_rows[-1]
            r.damping = float(last[self.e_col("damping", joint)])
            r.damping_std = float(last[self.e_col("damping_std", joint)])
            r.forgetting = float(last[self.e_col("forgetting", joint)])
            order = int(last[3])
            w0 = self.w_col(joint, 0)
            r.weights = tuple(float(v) for v in last[w0 : w0 + order])
        return r


@dataclass
class WireNote:
    """The last reference or config seen on the wire for a device (from anyone)."""

    message: wire.Reference | wire.Config
    received: float


def _put_status(table: dict[str, ServiceStatus], entry: ServiceStatus) -> None:
    """``table[service] = entry``, making room first (the service heard from longest ago goes)
    when ``table`` already holds :data:`MAX_SERVICES` other services."""
    service = entry.status.service
    if service not in table:
        while len(table) >= MAX_SERVICES:
            del table[min(table, key=lambda name: table[name].received)]
    table[service] = entry


def _bounded(table: dict[str, Any], device: str, default: Any) -> Any:
    """``table.setdefault(device, default)``, making room first (the oldest entry goes) when
    ``table`` already holds :data:`MAX_DEVICES` other devices."""
    if device not in table:
        while len(table) >= MAX_DEVICES:
            del table[next(iter(table))]
        table[device] = default
    return table[device]


class BufferBudget:
    """The bytes the device buffers of every model that shares it may take together
    (``limits.DASH_BUFFER_BYTES``: the dashboard's live and replay views share one). A device
    that would take the total past it takes the place of a silent one, or is not kept."""

    def __init__(self, limit_bytes: int = DASH_BUFFER_BYTES) -> None:
        self.limit_bytes = int(limit_bytes)
        self._models: weakref.WeakSet[DashboardModel] = weakref.WeakSet()

    def add(self, model: DashboardModel) -> None:
        self._models.add(model)

    def used(self) -> int:
        """The bytes taken now (a model no longer used gives its bytes back as it goes)."""
        return sum(d.nbytes for m in list(self._models) for d in list(m.devices.values()))


class DashboardModel:
    """Every device heard on ``vdamp/**``; decodes payloads and files them.

    Thread-safe: :meth:`ingest` (the ingest thread) and the readers (the refresh thread, GUI
    callbacks) hold :attr:`lock`; decoding, the costly part, runs outside it.
    """

    def __init__(
        self,
        capacity: int = DEFAULT_CAPACITY,
        origin_ns: int | None = None,
        budget: BufferBudget | None = None,
    ) -> None:
        self.lock = threading.RLock()
        self.capacity = capacity
        #: the memory its devices' buffers share with other models' (its own if none given)
        self.budget = budget if budget is not None else BufferBudget()
        self.budget.add(self)
        #: every device's session origin (see DeviceData.fixed_origin_ns); None: its own
        self.origin_ns = origin_ns
        self.devices: dict[str, DeviceData] = {}
        #: status of devices that have not published a sample yet: device -> service -> status
        self.early_status: dict[str, dict[str, ServiceStatus]] = {}
        self.references: dict[str, WireNote] = {}
        self.configs: dict[str, WireNote] = {}
        #: payloads the decoder rejected: count and the last error ("key: message")
        self.rejected = 0
        self.last_error: str | None = None
        self._keys: dict[str, tuple[str, str]] = {}

    def device_names(self) -> list[str]:
        with self.lock:
            return sorted(set(self.devices) | set(self.early_status))

    def ingest(
        self,
        batch: list[tuple[str, bytes]],
        now: float | None = None,
        wall_ns: int | None = None,
        *,
        rejected: Sequence[str] = (),
    ) -> None:
        """Decode and file ``(key expression, payload)`` pairs received in this order.

        ``rejected``: the errors (``"key: message"``) of payloads rejected before decoding
        (:class:`~vdamp_dash.dashboard.feed.Feed` does not copy one larger than the wire's
        limit), counted with the decoder's."""
        now = time.monotonic() if now is None else now
        wall_ns = time.time_ns() if wall_ns is None else wall_ns
        payloads: dict[tuple[str, str], list[Any]] = {}
        others: list[tuple[str, str, Any]] = []
        errors: list[str] = list(rejected)
        keys = self._keys
        for keyexpr, payload in batch:
            parsed = keys.get(keyexpr)
            if parsed is None:
                try:
                    parsed = wire.parse_key(keyexpr)
                except wire.WireError:  # another vdamp key: sim/excitation, estimator/state, ...
                    parts = str(keyexpr).split("/")
                    re_ = (wire.parse_extension_key(keyexpr) or ("", ""))[1] == "reestimate"
                    parsed = (parts[1], "reestimate") if re_ else ("", "")
                if len(keys) < 10_000:
                    keys[keyexpr] = parsed
            device, kind = parsed
            if kind == "sample" or kind == "estimate" or kind == "reestimate":
                payloads.setdefault(parsed, []).append(payload)
            elif kind:
                try:
                    others.append(wire.decode_message(keyexpr, payload))
                except wire.WireError as exc:
                    errors.append(f"{keyexpr}: {exc}")
        decoded: list[tuple[str, str, list[Any]]] = []
        for (device, kind), items in payloads.items():  # samples before estimates
            if kind == "sample":
                blocks, errs = decode_samples(items)
            else:
                blocks, errs = decode_estimates(items)
            decoded.append((device, kind, blocks))
            errors += [f"vdamp/{device}/{kind}: {e}" for e in errs]
        # samples, then re-estimates, then estimates (each joins what came before it)
        decoded.sort(key=lambda d: ("sample", "reestimate", "estimate").index(d[1]))
        with self.lock:
            for device, kind, blocks in decoded:
                for block in blocks:
                    if kind == "sample":
                        # a change of J starts a new device record
                        dev = self._device(device, block.joints, now)
                        if dev is None:
                            errors.append(
                                f"vdamp/{device}/sample: ignored: the dashboard keeps at most "
                                f"{MAX_DEVICES} devices in {self.budget.limit_bytes >> 20} MiB "
                                "of buffers (limits.DASH_BUFFER_BYTES), none of them silent"
                            )
                            self.rejected += len(block) - 1
                            continue
                        dev.add_samples(block, now, wall_ns)
                    else:
                        dev = self.devices.get(device)
                        if dev is None:
                            continue
                        if block.joints != dev.joints:
                            dev.counts["unmatched"] += len(block)
                        elif kind == "estimate":
                            dev.add_estimates(block, now)
                        else:
                            dev.add_reestimates(block, now)
            for device, kind, message in others:
                if kind == "status":
                    if device in self.devices:
                        self.devices[device].add_status(message, now)
                    else:
                        table = _bounded(self.early_status, device, {})
                        _put_status(table, ServiceStatus(message, now))
                elif kind == "reference":
                    _bounded(self.references, device, None)
                    self.references[device] = WireNote(message, now)
                elif kind == "config":
                    _bounded(self.configs, device, None)
                    self.configs[device] = WireNote(message, now)
            if errors:
                self.rejected += len(errors)
                self.last_error = wire.valid_text(errors[-1])  # (the page must encode it)

    def _device(self, name: str, joints: int, now: float | None = None) -> DeviceData | None:
        """The record of device ``name`` with ``joints`` joints (made if needed); None if there
        is no room for a new device (:data:`MAX_DEVICES`, :attr:`budget`)."""
        dev = self.devices.get(name)
        if dev is None and len(self.devices) >= MAX_DEVICES and not self._forget_silent(now, name):
            return None
        if dev is None or dev.joints != joints:
            old = dev
            dev = DeviceData(name, joints, self.capacity, fixed_origin_ns=self.origin_ns)
            freed = old.nbytes if old is not None else 0
            while self.budget.used() - freed + dev.nbytes > self.budget.limit_bytes:
                if not self._forget_silent(now, name):
                    return None
            if old is not None:
                dev.status = old.status
                dev.counts["sessions"] = old.counts["sessions"] + 1
            for entry in self.early_status.pop(name, {}).values():
                _put_status(dev.status, entry)
            self.devices[name] = dev
        return dev

    def _forget_silent(self, now: float | None, keep: str = "") -> bool:
        """Forget the device heard from longest ago (but ``keep``) if it has been silent for
        RATE_WINDOW_S."""
        now = time.monotonic() if now is None else now

        def heard(dev: DeviceData) -> float:
            times = [t for t in (dev.last_sample_at, dev.last_estimate_at) if t is not None]
            return max(times, default=-math.inf)

        others = [(n, d) for n, d in self.devices.items() if n != keep]
        if not others:
            return False
        name, dev = min(others, key=lambda nd: heard(nd[1]))
        if now - heard(dev) < RATE_WINDOW_S:
            return False
        del self.devices[name]
        return True

    def status_of(self, device: str) -> dict[str, ServiceStatus]:
        with self.lock:
            dev = self.devices.get(device)
            return dict(dev.status if dev is not None else self.early_status.get(device, {}))
