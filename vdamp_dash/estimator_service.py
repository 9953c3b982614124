"""``vdamp estimator``: estimate the damping of every device publishing on Zenoh.

For every device ``D`` seen on ``vdamp/*/sample`` the service keeps one
:class:`estimator.DampingEstimator` (vectorised over the device's joints) and publishes one
estimate per sample on ``vdamp/D/estimate``. It applies configs from
``vdamp/D/estimator/config`` live, answers the queryable ``vdamp/D/estimator/state`` (the
estimator's state, for the recorder) and publishes a status per device on ``vdamp/D/status``
about once a second.

Data flow inside the process::

    Zenoh threads: sample / config / query callbacks --enqueue--> bounded queue
    worker (run()): decode (vdamp_dash.wire) -> DeviceEstimator.on_sample -> publish estimate

The callbacks only enqueue (a full queue drops the sample and counts it as ``dropped``); the
worker does the work, so configs and state queries are handled between two samples, in order.

Bad input never stops the service: a malformed sample is ``rejected`` (the wire module names the
field), a repeated ``seq`` is a ``duplicate``, a late one ``out_of_order``, a gap counts the
``missing`` samples, a device restart (a new ``boot`` id, or ``seq`` back by more than
:data:`~vdamp_dash.service.RESTART_GAP`) resets the device's estimator and carries on
(``restarts``); each kind of problem is logged once and then summarised every 10 s.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import queue
import threading
import time
from collections.abc import Sequence
from typing import Any, NamedTuple

import zenoh

from estimator import DampingEstimator, EstimatorParams
from vdamp_dash import wire
from vdamp_dash.errors import CliError
from vdamp_dash.estimator_flags import add_estimator_arguments, params_from_args
from vdamp_dash.publisher import VECTOR_FIELDS
from vdamp_dash.service import (
    RESTART_GAP,
    STATUS_PERIOD,
    BackgroundService,
    LatencyStats,
    Periodic,
    RateLimitedLog,
    RateMeter,
    Seq,
    SeqTracker,
    boot_of,
    json_bools,
    make_status,
    settle,
    setup_logging,
    stop_on_signals,
)
from vdamp_dash.zenoh_conf import add_zenoh_arguments, open_session

HELP = "estimate the damping of every device publishing samples on Zenoh"

log = logging.getLogger("vdamp.estimator")

#: samples waiting for the worker; beyond this the callback drops them (counted)
QUEUE_SIZE = 4096
#: the most devices one service estimates (a flood of device names cannot exhaust memory)
MAX_DEVICES = 256

_E = wire.LIMIT_ESTIMATE
_SAMPLE, _CONFIG, _QUERY = 0, 1, 2


def state_key(device: str) -> str:
    """``vdamp/<device>/estimator/state``: the queryable of the estimator's state."""
    return f"{wire.PREFIX}/{wire.check_device(device)}/estimator/state"


class DeviceEstimator:
    """One device's estimator and bookkeeping, without I/O (the service's sans-IO core).

    Parameters
    ----------
    device : str
        The device name.
    params : EstimatorParams
        Initial parameters (changed by :meth:`on_config`).
    restart_gap : int
        See :class:`vdamp_dash.service.SeqTracker`.
    problems : RateLimitedLog, optional
        Where problems are logged without flooding.

    The estimator itself is created at the first sample, when the number of joints is known,
    and created afresh when a sample arrives with another number of joints.
    """

    def __init__(
        self,
        device: str,
        params: EstimatorParams,
        restart_gap: int = RESTART_GAP,
        problems: RateLimitedLog | None = None,
    ) -> None:
        self.device = device
        self.params = params
        self.config_rev = 0
        self.estimator: DampingEstimator | None = None
        self.tracker = SeqTracker(restart_gap)
        self.counts: dict[str, int] = {
            "received": 0,
            "published": 0,
            "dropped": 0,
            "rejected": 0,
            "duplicate": 0,
            "out_of_order": 0,
            "missing": 0,
            "restarts": 0,
            "configs": 0,
            "configs_refused": 0,
            "diverged": 0,
        }
        self.last_error: str | None = None
        self.last_seq: int | None = None
        self.last_stamp_ns: int | None = None
        self.latency = LatencyStats()
        self.rate = RateMeter()
        self._problems = problems or RateLimitedLog(log)

    @property
    def joints(self) -> int | None:
        return None if self.estimator is None else self.estimator.joints

    def _problem(self, kind: str, message: str) -> None:
        self.last_error = f"{kind}: {message}"
        self._problems.warning(f"{self.device}: {kind}", message)

    # -- samples --------------------------------------------------------------------------------

    def on_sample(self, payload: Any) -> bytes | None:
        """Estimate one sample payload; returns the estimate payload, or None if there is none.

        None means the sample was rejected, a duplicate, late (out of order), or made the
        estimator diverge (it is then reset); each is counted and logged.
        """
        counts = self.counts
        counts["received"] += 1
        try:
            sample = decode_sample(payload)
        except wire.WireError as exc:
            counts["rejected"] += 1
            self._problem("rejected sample", str(exc))
            return None
        est = self.estimator
        if est is None or est.joints != sample.joints:
            if est is not None:
                log.warning(
                    "%s: %d joints instead of %d: a fresh estimator",
                    self.device,
                    sample.joints,
                    est.joints,
                )
            est = self.estimator = DampingEstimator(self.params, sample.joints)
            self.tracker.reset()
        verdict, missing = self.tracker.check(sample.seq, sample.boot)
        if verdict is Seq.NEXT:
            pass
        elif verdict is Seq.GAP:
            counts["missing"] += missing
        elif verdict is Seq.DUPLICATE:
            counts["duplicate"] += 1
            self._problem("duplicate sample", f"seq {sample.seq} again")
            return None
        elif verdict is Seq.OUT_OF_ORDER:
            counts["out_of_order"] += 1
            self._problem("out-of-order sample", f"seq {sample.seq} after {self.tracker.last}")
            return None
        elif verdict is Seq.RESTART:
            counts["restarts"] += 1
            est.reset()
            log.warning(
                "%s: the device restarted (seq %d after %s): estimator reset",
                self.device,
                sample.seq,
                self.last_seq,
            )
        out = est.update(sample.velocity, sample.torque)
        payload = _ENCODER.encode(sample.seq, sample.stamp_ns, out, self.config_rev)
        if payload is None or not math.isfinite(float(est.covariance.sum())):
            counts["diverged"] += 1
            est.reset()
            self._problem(
                "estimator diverged", f"non-finite state at seq {sample.seq}; estimator reset"
            )
            return None
        self.last_seq = sample.seq
        self.last_stamp_ns = sample.stamp_ns
        return payload

    def published(self, latency_ns: int) -> None:
        """Count one published estimate and its processing latency."""
        self.counts["published"] += 1
        self.rate.tick()
        self.latency.add(latency_ns)

    # -- configs --------------------------------------------------------------------------------

    def on_config(self, payload: Any) -> bool:
        """Apply a config payload; False (and ``last_error``) if it is refused.

        A refused config changes nothing: the estimator keeps its last valid parameters.
        Accepted configs increase ``config_rev``, which every later estimate carries.
        """
        try:
            cfg = wire.decode_config(payload)
            new = self.params.replace(**cfg.params)
        except ValueError as exc:  # WireError, or EstimatorParams naming the field
            self.counts["configs_refused"] += 1
            self.last_error = f"config refused: {exc}"
            self._problems.warning(f"{self.device}: config refused", str(exc))
            return False
        self.params = new
        if self.estimator is not None:
            self.estimator.set_params(new)
            if cfg.reset:
                self.estimator.reset()
        self.config_rev += 1
        self.counts["configs"] += 1
        log.info(
            "%s: config rev %d%s: %s",
            self.device,
            self.config_rev,
            " (reset)" if cfg.reset else "",
            json.dumps(dict(cfg.params), separators=(",", ":")),
        )
        return True

    # -- state and status --------------------------------------------------------------------------

    def state(self) -> dict[str, Any]:
        """The estimator's state after the last estimated sample (the ``estimator/state`` reply).

        ``seq`` and ``stamp_ns`` are those of the last sample the estimator processed; a replay
        that sets this state and feeds the samples after ``seq`` reproduces the estimates.
        """
        est = self.estimator
        out: dict[str, Any] = {
            "v": wire.WIRE_VERSION,
            "device": self.device,
            "seq": self.last_seq,
            "stamp_ns": self.last_stamp_ns,
            "params": self.params.to_dict(),
            "config_rev": self.config_rev,
            "joints": self.joints,
            "boot": self.tracker.boot,
        }
        if est is None:
            out.update(weights=None, covariance=None, sigma=None, last_v=None)
        else:
            out.update(
                weights=est.weights.tolist(),
                covariance=est.covariance.tolist(),
                sigma=est.sigma.tolist(),
                # the velocity the robust variant falls back on for a rejected sample
                last_v=est.get_state().last_v.tolist(),
            )
        return out

    def status(self, started: float, queue_length: int = 0) -> wire.Status:
        self._problems.flush()
        return make_status(
            "estimator",
            self.device,
            started,
            self.counts,
            self.rate.rate(),
            latency_ms=self.latency.summary(),
            params=self.params.to_dict(),
            last_error=self.last_error,
            extra={
                "joints": self.joints,
                "config_rev": self.config_rev,
                "seq": self.last_seq,
                "boot": self.tracker.boot,
                "queue": queue_length,
            },
        )


class EstimateEncoder:
    """Estimates to JSON in one format string (12 significant digits), cached per (J, n).

    Numbers beyond ``wire.LIMIT_ESTIMATE`` are written as that bound (a diverging paper-variant
    estimator shows ``1e12``). The output decodes with :func:`vdamp_dash.wire.decode_estimate`.
    """

    def __init__(self) -> None:
        self._formats: dict[tuple[int, int], str] = {}

    def _format(self, joints: int, order: int) -> str:
        fmt = self._formats.get((joints, order))
        if fmt is None:
            row = "[" + ",".join(["%.12g"] * joints) + "]"
            w = "[" + ",".join(["[" + ",".join(["%.12g"] * order) + "]"] * joints) + "]"
            fmt = (
                '{"v":1,"seq":%d,"stamp_ns":%d,"damping":' + row + ',"torque_est":' + row
                + ',"forgetting":' + row + ',"weights":' + w + ',"damping_std":' + row
                + ',"updated":%s,"config_rev":%d,"error":' + row + "}"
            )  # fmt: skip
            self._formats[(joints, order)] = fmt
        return fmt

    def encode(self, seq: int, stamp_ns: int, out: Any, config_rev: int) -> bytes | None:
        """The payload of an :class:`estimator.Estimate` of one sample (arrays of shape (J,)).

        None if a number is not finite (NaN or infinite: the estimator diverged).
        """
        d, t, f = out.damping.tolist(), out.torque_est.tolist(), out.forgetting.tolist()
        s, e = out.damping_std.tolist(), out.error.tolist()
        w = out.weights.ravel().tolist()
        # NaN and infinities propagate through the sum (and sums beyond 1e308 overflow to inf)
        if not math.isfinite(sum(d) + sum(t) + sum(s) + sum(e) + sum(w) + sum(f)):
            return None
        if max(map(abs, d)) > _E or max(map(abs, t)) > _E or max(map(abs, w)) > _E:
            d, t, w = _bound(d), _bound(t), _bound(w)
        if max(s) > _E or max(map(abs, e)) > _E:
            s, e = _bound(s), _bound(e)
        fmt = self._format(len(d), out.weights.shape[1])
        args = (seq, stamp_ns, *d, *t, *f, *w, *s, json_bools(out.updated), config_rev, *e)
        return (fmt % args).encode("ascii")


def _bound(values: list[float]) -> list[float]:
    return [min(max(x, -_E), _E) for x in values]


def encode_estimate(seq: int, stamp_ns: int, out: Any, config_rev: int) -> bytes:
    """The JSON of an :class:`estimator.Estimate` of one sample (arrays of shape (J,))."""
    payload = _ENCODER.encode(seq, stamp_ns, out, config_rev)
    if payload is None:
        raise ValueError("estimate: not finite")
    return payload


_ENCODER = EstimateEncoder()


class Decoded(NamedTuple):
    """What the estimator needs of a sample."""

    seq: int
    stamp_ns: int
    velocity: Sequence[float]
    torque: Sequence[float]
    joints: int
    boot: str | None


_NUMBERS = frozenset({float, int})
_SCALARS = frozenset({str, int, float, bool, type(None)})
_LIMITS = {name: (lo, hi) for name, lo, hi in VECTOR_FIELDS}


def decode_sample(payload: Any) -> Decoded:
    """Decode and validate a sample payload; raises :class:`vdamp_dash.wire.WireError`.

    The common case (a sample as the vdamp publishers write it) is checked here in a few
    vectorised operations; anything else goes through :meth:`vdamp_dash.wire.Sample.from_dict`,
    which accepts exactly the same samples and names the offending field. ``tests`` check that
    the fast path never accepts what the wire module rejects.
    """
    obj = wire.parse_payload(payload)
    fast = _decode_plain(obj)
    if fast is not None:
        return fast
    s = wire.Sample.from_dict(obj)
    return Decoded(s.seq, s.stamp_ns, s.velocity, s.torque, s.joints, boot_of(s.extra))


def _decode_plain(obj: Any) -> Decoded | None:
    """The sample if it is plainly valid, else None (then the wire module decides).

    Plain Python on the decoded lists: C-level ``sum``, ``min`` and ``max`` per field, no numpy
    (whose per-call cost dominates at a few joints).
    """
    if type(obj) is not dict:
        return None
    v = obj.get("v", 1)
    seq, stamp, pos = obj.get("seq"), obj.get("stamp_ns"), obj.get("position")
    if type(v) is not int or v != 1 or type(seq) is not int or type(stamp) is not int:
        return None
    if not (0 <= seq <= wire.INT64_MAX and 0 <= stamp <= wire.INT64_MAX) or type(pos) is not list:
        return None
    J = len(pos)
    if not 0 < J <= wire.MAX_JOINTS:
        return None
    boot = None
    for k, val in obj.items():
        limits = _LIMITS.get(k)
        if limits is not None:
            if type(val) is not list or len(val) != J or not set(map(type, val)) <= _NUMBERS:
                return None
            try:
                total = sum(val)  # NaN if any is NaN (inf, -inf: caught by the bounds)
            except OverflowError:
                return None
            if total != total or min(val) < limits[0] or max(val) > limits[1]:
                return None
        elif k == "saturated":
            if type(val) is not list or len(val) != J or set(map(type, val)) != {bool}:
                return None
        elif k != "v" and k != "seq" and k != "stamp_ns":
            t = type(val)
            if t not in _SCALARS or (t is float and not math.isfinite(val)):
                return None
            if k == "boot" and (t is str or t is int):
                boot = str(val)
    velocity, torque = obj.get("velocity"), obj.get("torque")
    if velocity is None or torque is None:
        return None
    return Decoded(seq, stamp, velocity, torque, J, boot)


class EstimatorService(BackgroundService):
    """Estimate every device publishing on ``vdamp/<device>/sample``.

    Parameters
    ----------
    session : zenoh.Session
        An open session (owned by the caller).
    params : EstimatorParams, optional
        Initial parameters of every device's estimator (changed per device by configs).
    device : str
        ``"*"`` (default): every device; or one device name.
    queue_size : int
        Samples waiting for the worker before the callback drops them.
    status_period : float
        Seconds between statuses.
    restart_gap : int
        See :class:`vdamp_dash.service.SeqTracker`.

    Use :meth:`run` in a thread of your own (it returns when ``stop`` is set), or
    :meth:`start` / :meth:`stop` (or ``with``) to run it in a background thread.
    """

    def __init__(
        self,
        session: zenoh.Session,
        params: EstimatorParams | None = None,
        *,
        device: str = "*",
        queue_size: int = QUEUE_SIZE,
        status_period: float = STATUS_PERIOD,
        restart_gap: int = RESTART_GAP,
    ) -> None:
        if device != "*":
            wire.check_device(device)
        self.session = session
        self.params = params if params is not None else EstimatorParams()
        self.device = device
        self.queue_size = int(queue_size)
        self.status_period = float(status_period)
        self.restart_gap = restart_gap
        self.devices: dict[str, DeviceEstimator] = {}
        self._queue: queue.SimpleQueue[tuple[Any, ...]] = queue.SimpleQueue()
        self._dropped: dict[str, int] = {}
        self._drop_lock = threading.Lock()
        self._publishers: dict[str, tuple[zenoh.Publisher, zenoh.Publisher]] = {}
        self._problems = RateLimitedLog(log)
        self._started = time.monotonic()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.error: BaseException | None = None

    # -- Zenoh callbacks: enqueue only ---------------------------------------------------------

    def _on_sample(self, sample: zenoh.Sample) -> None:
        now = time.monotonic_ns()
        if self._queue.qsize() >= self.queue_size:
            key = str(sample.key_expr)
            with self._drop_lock:
                self._dropped[key] = self._dropped.get(key, 0) + 1
            return
        self._queue.put((_SAMPLE, str(sample.key_expr), sample.payload.to_bytes(), now))

    def _on_config(self, sample: zenoh.Sample) -> None:
        if self._queue.qsize() < 2 * self.queue_size:
            self._queue.put((_CONFIG, str(sample.key_expr), sample.payload.to_bytes(), 0))

    def _on_query(self, query: zenoh.Query) -> None:
        if self._queue.qsize() < 2 * self.queue_size:
            self._queue.put((_QUERY, "", query, 0))
        else:
            query.reply_err(b"the estimator is overloaded; try again")
            query.drop()

    # -- the worker ------------------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        """Estimate until ``stop`` is set; then publish final statuses and undeclare everything."""
        d = self.device
        s = self.session
        with (
            # Direct callbacks (on Zenoh's receiving thread, enqueue only): a config and the
            # samples after it are enqueued in the order they arrived. (Indirect callbacks run
            # in one Python thread per subscriber, which can reorder them.)
            s.declare_subscriber(
                f"{wire.PREFIX}/{d}/sample",
                zenoh.handlers.Callback(self._on_sample, indirect=False),
            ),
            s.declare_subscriber(
                f"{wire.PREFIX}/{d}/estimator/config",
                zenoh.handlers.Callback(self._on_config, indirect=False),
            ),
            s.declare_queryable(
                f"{wire.PREFIX}/{d}/estimator/state",
                zenoh.handlers.Callback(self._on_query, indirect=False),
            ),
        ):
            log.info(
                "estimating %s on %s/%s/sample",
                "every device" if d == "*" else f"device {d}",
                wire.PREFIX,
                d,
            )
            try:
                self._work(stop)
            finally:
                self._publish_statuses()
                for pubs in self._publishers.values():
                    for p in pubs:
                        p.undeclare()
                self._publishers.clear()

    def _work(self, stop: threading.Event) -> None:
        get = self._queue.get
        statuses = Periodic(self.status_period)
        while not stop.is_set():
            try:
                item = get(timeout=0.05)
            except queue.Empty:
                item = None
            if item is not None:
                kind = item[0]
                if kind == _SAMPLE:
                    self._handle_sample(item[1], item[2], item[3])
                elif kind == _CONFIG:
                    self._handle_config(item[1], item[2])
                else:
                    self._answer(item[2])
            if statuses.due():
                self._publish_statuses()

    def _device(self, key: str, suffix: str) -> DeviceEstimator | None:
        name = key[len(wire.PREFIX) + 1 : len(key) - len(suffix)]
        dev = self.devices.get(name)
        if dev is not None:
            return dev
        try:
            wire.check_device(name)
        except wire.WireError as exc:
            self._problems.warning("ignored key", f"{key}: {exc}")
            return None
        if len(self.devices) >= MAX_DEVICES:
            self._problems.warning("ignored device", f"{name}: more than {MAX_DEVICES} devices")
            return None
        dev = DeviceEstimator(name, self.params, self.restart_gap, self._problems)
        self.devices[name] = dev
        pubs = (
            self.session.declare_publisher(
                wire.estimate_key(name),
                encoding=zenoh.Encoding.APPLICATION_JSON,
                express=True,
                congestion_control=zenoh.CongestionControl.BLOCK,
            ),
            self.session.declare_publisher(
                wire.status_key(name), encoding=zenoh.Encoding.APPLICATION_JSON
            ),
        )
        self._publishers[name] = pubs
        log.info("new device %s", name)
        return dev

    def _handle_sample(self, key: str, payload: bytes, received_ns: int) -> None:
        dev = self._device(key, "/sample")
        if dev is None:
            return
        out = dev.on_sample(payload)
        if out is not None:
            self._publishers[dev.device][0].put(out)
            dev.published(time.monotonic_ns() - received_ns)

    def _handle_config(self, key: str, payload: bytes) -> None:
        dev = self._device(key, "/estimator/config")
        if dev is not None:
            dev.on_config(payload)

    def _answer(self, query: zenoh.Query) -> None:
        try:
            wanted = query.key_expr
            for name, dev in self.devices.items():
                k = zenoh.KeyExpr(state_key(name))
                if dev.estimator is not None and wanted.intersects(k):
                    body = json.dumps(dev.state(), separators=(",", ":"), allow_nan=False)
                    query.reply(k, body.encode(), encoding=zenoh.Encoding.APPLICATION_JSON)
        except (ValueError, zenoh.ZError) as exc:
            log.warning("state query %s: %s", query.selector, exc)
            try:
                query.reply_err(str(exc).encode())
            except zenoh.ZError:
                pass
        finally:
            query.drop()

    def _publish_statuses(self) -> None:
        with self._drop_lock:
            dropped, self._dropped = self._dropped, {}
        for key, n in dropped.items():
            dev = self._device(key, "/sample")
            if dev is not None:
                dev.counts["dropped"] += n
                dev.counts["received"] += n
                self._problems.warning(f"{dev.device}: dropped samples", f"{n} (queue full)")
        qlen = self._queue.qsize()
        for name, dev in self.devices.items():
            try:
                self._publishers[name][1].put(dev.status(self._started, qlen).to_json())
            except wire.WireError as exc:  # a bug: say so, keep estimating
                log.error("%s: status not published: %s", name, exc)
        self._problems.flush()

    # -- in-process use ---------------------------------------------------------------------------

    def _thread_name(self) -> str:
        return "vdamp-estimator"


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--device", default="*", help="estimate this device only (default: every device)"
    )
    parser.add_argument(
        "--queue-size",
        type=int,
        default=QUEUE_SIZE,
        help=f"samples waiting for the worker before new ones are dropped (default {QUEUE_SIZE})",
    )
    parser.add_argument(
        "--log-level", default="info", choices=("debug", "info", "warning", "error")
    )
    add_estimator_arguments(parser)
    add_zenoh_arguments(parser)


def run(args: argparse.Namespace) -> int:
    setup_logging(args.log_level)
    try:
        params = params_from_args(args)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    if args.device != "*":
        try:
            wire.check_device(args.device)
        except wire.WireError as exc:
            raise CliError(
                f"--device {args.device!r}: {str(exc).partition(':')[2].strip()}"
            ) from None
    if args.queue_size < 1:
        raise CliError(f"--queue-size {args.queue_size}: must be >= 1")
    # Compile the numba kernel before joining the network, so the first sample is not late.
    DampingEstimator(params, 1).update(0.0, 0.0)
    settle()
    stop = threading.Event()
    with open_session(args) as session, stop_on_signals(stop):
        EstimatorService(session, params, device=args.device, queue_size=args.queue_size).run(stop)
    return 0
