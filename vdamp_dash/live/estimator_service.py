"""``vdamp estimator``: estimate the damping of every device publishing on Zenoh.

For every device ``D`` seen on ``vdamp/*/sample`` the service keeps one
:class:`estimator.DampingEstimator` (vectorised over the device's joints) and publishes one
estimate per sample on ``vdamp/D/estimate``. It applies configs from
``vdamp/D/estimator/config`` live, answers the queryable ``vdamp/D/estimator/state`` (the
estimator's state, for the recorder) and publishes a status per device on ``vdamp/D/status``
about once a second.

Data flow inside the process::

    Zenoh's receiving thread: sample callback -> decode (vdamp_dash.wire.read_sample)
        -> DeviceEstimator.on_sample -> put the estimate         (config, query: likewise)
    run(): a status per device once a second

Samples, configs and state queries are handled one at a time, in the order they arrived, so a
config applies between two samples and a state reply is that after a whole sample.

Bad input never stops the service: a malformed sample is ``rejected`` (the wire module names the
field), a repeated ``seq`` is a ``duplicate``, a late one ``out_of_order``, a gap counts the
``missing`` samples, a device restart (a new ``boot`` id, or ``seq`` back by more than
:data:`~vdamp_dash.live.service.RESTART_GAP`) resets the device's estimator and carries on
(``restarts``; a boot id that comes back after another's is named as two publishers on one
device name, in the log and the status's ``last_error``); each kind of problem is logged once
and then summarised every 10 s.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time

import zenoh

from estimator import EstimatorParams
from estimator.rls import compile_kernel
from vdamp_dash import wire
from vdamp_dash.device_policy import DeviceEstimator
from vdamp_dash.device_policy import encode_estimate as encode_estimate  # (its old home)
from vdamp_dash.errors import CliError
from vdamp_dash.estimator_flags import add_estimator_arguments, params_from_args
from vdamp_dash.live.service import (
    RESTART_GAP,
    STATUS_PERIOD,
    BackgroundService,
    Periodic,
    RateLimitedLog,
    compile_kernels,
    settle,
    setup_logging,
    stop_on_signals,
)
from vdamp_dash.live.zenoh_conf import add_zenoh_arguments, open_session

HELP = "estimate the damping of every device publishing samples on Zenoh"

log = logging.getLogger("vdamp.estimator")

#: the most devices one service estimates (a flood of device names cannot exhaust memory)
MAX_DEVICES = 256
#: a device estimated before is forgotten, to make room for a new one, only after this long
#: without a sample (s): the least recently seen goes, never one still sending
EVICT_SILENT_S = 1.0
#: how long a stop waits for the sample being handled (s): one blocked in a put is left behind
STOP_WAIT_S = 0.25


def state_key(device: str) -> str:
    """``vdamp/<device>/estimator/state``: the queryable of the estimator's state."""
    return wire.state_key(device)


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
    status_period : float
        Seconds between statuses.
    restart_gap : int
        See :class:`vdamp_dash.live.service.SeqTracker`.

    Use :meth:`run` in a thread of your own (it returns when ``stop`` is set), or
    :meth:`start` / :meth:`stop` (or ``with``) to run it in a background thread.

    Samples, configs and state queries are handled in Zenoh's own receiving thread, in the
    order they arrive, one at a time (a lock): no hand-over to another Python thread, whose
    wake-up and GIL hand-over would cost more than the estimate itself (a few tens of µs for a
    joint). A machine too slow for the sample rate slows the receiving thread down, and the
    samples Zenoh drops meanwhile are counted as ``missing``. Estimates are published with
    ``DROP`` congestion control: with ``BLOCK``, one subscriber that stopped reading made the
    router wait for room before it took the next estimate, the ``put`` in this thread waited on
    the router, and the state queries behind the samples went unanswered for as long (up to
    zenoh's ``wait_before_close``, 5 s; the recorder waits 0.5 s).
    """

    def __init__(
        self,
        session: zenoh.Session,
        params: EstimatorParams | None = None,
        *,
        device: str = "*",
        status_period: float = STATUS_PERIOD,
        restart_gap: int = RESTART_GAP,
    ) -> None:
        if device != "*":
            wire.check_device(device)
        self.session = session
        self.params = params if params is not None else EstimatorParams()
        self.device = device
        self.status_period = float(status_period)
        self.restart_gap = restart_gap
        self.devices: dict[str, DeviceEstimator] = {}
        self._lock = threading.Lock()
        self._closed = False
        self._publishers: dict[str, tuple[zenoh.Publisher, zenoh.Publisher]] = {}
        self._problems = RateLimitedLog(log)
        self._started = time.monotonic()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.error: BaseException | None = None

    # -- Zenoh callbacks: the work, one message at a time ---------------------------------------

    def _on_sample(self, sample: zenoh.Sample) -> None:
        now = time.monotonic_ns()
        if self._closed:  # (also before the lock: a flood must not keep a stop waiting for it)
            return
        with self._lock:
            if self._closed:
                return
            try:
                key, n = str(sample.key_expr), len(sample.payload)
                if n > wire.MAX_PAYLOAD_BYTES:  # (before copying it out)
                    self._too_large(key, n)
                    return
                self._handle_sample(key, sample.payload.to_bytes(), now)
            except Exception as exc:  # a bug: say so, keep estimating
                self._problems.warning("bug: sample not estimated", f"{type(exc).__name__}: {exc}")

    def _on_config(self, sample: zenoh.Sample) -> None:
        with self._lock:
            if self._closed:
                return
            try:
                key, n = str(sample.key_expr), len(sample.payload)
                if n > wire.MAX_PAYLOAD_BYTES:  # (before copying it out)
                    self._too_large(key, n)
                    return
                self._handle_config(key, sample.payload.to_bytes())
            except Exception as exc:  # a bug: say so, keep estimating
                self._problems.warning("bug: config not applied", f"{type(exc).__name__}: {exc}")

    def _too_large(self, key: str, n: int) -> None:
        why = f"{key}: a payload of {n:,} bytes, more than the limit of {wire.MAX_PAYLOAD_BYTES:,}"
        self._problems.warning("payload refused", why)
        name = key.split("/")[1] if key.count("/") >= 2 else ""
        dev = self.devices.get(name)
        if dev is not None:  # received and rejected, as on_sample counts a rejected sample
            dev.counts["received"] += 1
            dev.counts["rejected"] += 1
            dev.last_error = f"payload refused: {why}"

    def _on_query(self, query: zenoh.Query) -> None:
        with self._lock:
            if self._closed:
                query.reply_err(b"the estimator is stopping")
                query.drop()
                return
            self._answer(query)

    # -- the service -----------------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        """Estimate until ``stop`` is set; then publish final statuses and undeclare everything."""
        d = self.device
        s = self.session
        self._closed = False
        with (
            # Direct callbacks (on Zenoh's receiving thread): a config and the samples after it
            # are handled in the order they arrived.
            s.declare_subscriber(
                wire.key_pattern("sample", d),
                zenoh.handlers.Callback(self._on_sample, indirect=False),
            ),
            s.declare_subscriber(
                wire.key_pattern("config", d),
                zenoh.handlers.Callback(self._on_config, indirect=False),
            ),
            s.declare_queryable(
                wire.key_pattern("state", d),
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
                statuses = Periodic(self.status_period)
                while not stop.wait(min(0.05, self.status_period)):
                    # (not waiting long for a callback blocked in a put: a stop must be seen)
                    if statuses.due() and self._lock.acquire(timeout=STOP_WAIT_S):
                        try:
                            self._publish_statuses()
                        finally:
                            self._lock.release()
            finally:
                self._closed = True  # the callbacks return at once from now on
                # (a callback stuck in Zenoh still holds the lock: the stop does not wait for
                # it)
                if self._lock.acquire(timeout=STOP_WAIT_S):
                    try:
                        self._publish_statuses()
                        for pubs in self._publishers.values():
                            for p in pubs:
                                p.undeclare()
                        self._publishers.clear()
                    finally:
                        self._lock.release()
                else:
                    log.warning("an estimate is stuck on its way out: stopping without it")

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
        full = len(self.devices) >= MAX_DEVICES
        if full and not (suffix == "/sample" and self._evict()):
            self._problems.warning(
                "ignored device",
                f"{name}: {MAX_DEVICES} devices known, each sent a sample in the last "
                f"{EVICT_SILENT_S:g} s",
            )
            return None
        dev = DeviceEstimator(name, self.params, self.restart_gap, self._problems)
        self.devices[name] = dev
        pubs = (
            self.session.declare_publisher(
                wire.estimate_key(name),
                encoding=zenoh.Encoding.APPLICATION_JSON,
                # (not express: batched under back-pressure only, so that a burst of estimates
                # fills batches, not the queue, and DROP loses estimates only on a link that
                # does not drain)
                congestion_control=zenoh.CongestionControl.DROP,
            ),
            self.session.declare_publisher(
                wire.status_key(name), encoding=zenoh.Encoding.APPLICATION_JSON
            ),
        )
        self._publishers[name] = pubs
        # (in place of a forgotten one: its "forgot device" warning, rate-limited, says so)
        log.log(logging.DEBUG if full else logging.INFO, "new device %s", name)
        return dev

    def _evict(self) -> bool:
        """Make room for a device that publishes samples: forget a device that has never had a
        sample estimated (names anyone can make up, junk on them too): one known from configs
        only first, else the one whose last sample is the oldest (a device being debugged,
        whose samples are all rejected so far, keeps sending and stays). Else the device least
        recently seen, if silent for :data:`EVICT_SILENT_S` (fake devices with valid samples
        must not lock real ones out). False if every device has sent a sample since."""
        idle = [(name, dev) for name, dev in self.devices.items() if dev.last_seq is None]
        if idle:
            name, dev = min(
                idle, key=lambda nd: (nd[1].counts["received"] > 0, nd[1].last_received)
            )
            n = dev.counts["received"]
            what = f"{n} sample{'s' * (n != 1)}, none estimated" if n else "configs but no sample"
        else:
            name, dev = min(self.devices.items(), key=lambda nd: nd[1].last_received)
            silent = time.monotonic() - dev.last_received
            if silent < EVICT_SILENT_S:
                return False
            what = f"the least recently seen, silent for {silent:.1f} s"
        del self.devices[name]
        for p in self._publishers.pop(name, ()):
            p.undeclare()
        self._problems.warning("forgot device", f"{name}: {what}, {MAX_DEVICES} devices known")
        return True

    def _handle_sample(self, key: str, payload: bytes, received_ns: int) -> None:
        dev = self._device(key, "/sample")
        if dev is None:
            return
        out = dev.on_sample(payload)
        if out is not None:
            self._publishers[dev.device][0].put(out)
            dev.published(time.monotonic_ns() - received_ns)

    def _handle_config(self, key: str, payload: bytes) -> None:
        suffix = "/estimator/config"
        if key[len(wire.PREFIX) + 1 : len(key) - len(suffix)] not in self.devices:
            # a device not heard of: only a valid config makes it known (junk on made-up names
            # must not fill the table of devices)
            try:
                self.params.replace(**wire.decode_config(payload).params)
            except ValueError as exc:
                self._problems.warning("config refused", f"{key}: {exc}")
                return
        dev = self._device(key, suffix)
        if dev is not None:
            dev.on_config(payload)

    def _answer(self, query: zenoh.Query) -> None:
        try:
            wanted = query.key_expr
            for name, dev in self.devices.items():
                k = zenoh.KeyExpr(state_key(name))
                if dev.estimator is not None and wanted.intersects(k):
                    body = dev.state_payload()
                    query.reply(k, body, encoding=zenoh.Encoding.APPLICATION_JSON)
        except (ValueError, zenoh.ZError) as exc:
            log.warning("state query %s: %s", query.selector, exc)
            try:
                query.reply_err(str(exc).encode())
            except zenoh.ZError:
                pass
        finally:
            query.drop()

    def _publish_statuses(self) -> None:
        """A status per device (called with the lock held)."""
        for name, dev in self.devices.items():
            try:
                self._publishers[name][1].put(dev.status(self._started).to_json())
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
        "--log-level",
        default="info",
        choices=("debug", "info", "warning", "error"),
        help="least severe log messages shown, on stderr (default info)",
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
    # Before joining the network, so that the first sample is not late.
    compile_kernels("vdamp estimator", {"the estimator": compile_kernel})
    settle()
    stop = threading.Event()
    with open_session(args) as session, stop_on_signals(stop):
        EstimatorService(session, params, device=args.device).run(stop)
    return 0
