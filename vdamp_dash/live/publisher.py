"""The device side of the wire: what a real actuator's driver calls once per sample.

A driver (or ``vdamp play-csv``, or the simulator) opens a Zenoh session and a
:class:`DevicePublisher`, calls :meth:`~DevicePublisher.publish` once per sample, and obeys the
damping references it is given through :meth:`~DevicePublisher.on_reference`::

    import zenoh
    from vdamp_dash.live.publisher import DevicePublisher
    from vdamp_dash.live.zenoh_conf import make_config

    with zenoh.open(make_config()) as session, DevicePublisher(session, "rig1", joints=2) as pub:
        pub.on_reference(lambda ref: None)             # start following references
        while running:
            d_ref = pub.damping_reference()            # (2,): profile, limits, slew, leases
            controller.set_damping(d_ref)
            phi, phidot, tau = read_sensors()          # arrays of 2 joints
            pub.publish(phi, phidot, tau, normal_force=fn, damping_ref=d_ref)

The publisher counts ``seq`` itself, stamps each sample (``time.time_ns()`` unless given), adds
a ``boot`` id that changes every time the driver starts (so the estimator recognises a restart)
and publishes a status on ``vdamp/D/status`` once a second. Drivers in other languages write the
same JSON (``docs/wire.md``).

Every reference goes through the device's safety envelope (:mod:`vdamp_dash.live.safety`,
``docs/safety.md``) before a callback sees it: the device's damping range, a lease (required by
default), one owner at a time, a rate limit; the damping followed
(:meth:`~DevicePublisher.damping_reference`) moves no faster than the slew limit and returns to
the start profile when a lease runs out.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import numpy.typing as npt
import zenoh

from sim import profiles as sim_profiles
from vdamp_dash import wire
from vdamp_dash.live.safety import (
    ReferenceFollower,
    ReferenceGate,
    SafetyLimits,
    start_profiles,
)
from vdamp_dash.live.service import (
    STATUS_PERIOD,
    RateLimitedLog,
    RateMeter,
    change_log,
    make_status,
    new_boot_id,
)

log = logging.getLogger("vdamp.publisher")

FloatArray = npt.NDArray[np.float64]
ArrayLike = npt.ArrayLike

#: the float array fields of a sample, in wire order, with their ranges (``wire.SAMPLE_BOUNDS``)
VECTOR_FIELDS: tuple[tuple[str, float, float], ...] = tuple(
    (name, lo, hi) for name, (lo, hi) in wire.SAMPLE_BOUNDS.items()
)
_OPTIONAL_FIELDS = frozenset(name for name, _, _ in VECTOR_FIELDS[3:]) | {"saturated"}
_SAMPLE_FIELDS = frozenset(name for name, _, _ in VECTOR_FIELDS) | {"saturated", "seq", "stamp_ns"}


_VECTOR_NAMES = tuple(name for name, _, _ in VECTOR_FIELDS)
_LIMITS = {name: (lo, hi) for name, lo, hi in VECTOR_FIELDS}


_NUMBERS = frozenset({float, int})


def _numbers(value: Any, joints: int) -> list[Any] | None:
    """``value`` as a list of ``joints`` Python numbers, or None if it is not plainly that."""
    t = type(value)
    if t is np.ndarray:
        if value.dtype.kind not in "fiu" or value.shape != (joints,):
            return None
        return value.tolist()
    if t is list:
        if len(value) != joints or not set(map(type, value)) <= _NUMBERS:
            return None
        return value
    if joints == 1 and (t is float or t is int):
        return [value]
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError):
        return None
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.dtype.kind not in "fiu" or arr.shape != (joints,):
        return None
    return arr.tolist()


class SampleEncoder:
    """The fast path of :meth:`DevicePublisher.publish`: plainly valid arrays straight to JSON.

    The values are checked with C-level ``min`` and ``max`` per field and the payload written
    by msgspec (:func:`vdamp_dash.wire.sample_payload`: floats shortest-exact, so the
    estimator sees exactly the numbers the driver had), several times faster than building a
    :class:`vdamp_dash.wire.Sample`. Anything unusual (a list holding booleans, a wrong length,
    NaN, a value out of range, a non-numeric type) returns None, and the caller falls back on the
    wire module, which names the offending field. The output decodes with
    :func:`vdamp_dash.wire.decode_sample`.
    """

    def __init__(self, joints: int, boot: str | None = None) -> None:
        self.joints = joints
        self.boot = boot

    def encode(self, seq: int, stamp_ns: int, given: Mapping[str, Any]) -> bytes | None:
        """The payload, or None if a value needs the wire module's full validation."""
        if type(seq) is not int or type(stamp_ns) is not int or not 0 <= seq <= wire.INT64_MAX:
            return None
        if not 0 <= stamp_ns <= wire.INT64_MAX:
            return None
        J = self.joints
        obj: dict[str, Any] = {"v": wire.WIRE_VERSION, "seq": seq, "stamp_ns": stamp_ns}
        for i, n in enumerate(_VECTOR_NAMES):
            value = given.get(n)
            if value is None:
                if i < 3:  # position, velocity, torque are required: the wire module says so
                    return None
                continue
            values = _numbers(value, J)
            if values is None:
                return None
            lo, hi = _LIMITS[n]
            # infinities fail the bounds; NaN may not (min and max skip it in some orders), but
            # it is written as null, caught below
            if not (min(values) >= lo and max(values) <= hi):
                return None
            obj[n] = values
        sat = given.get("saturated")
        if sat is not None:
            if type(sat) is not np.ndarray:
                sat = np.asarray(sat)
            if sat.dtype != np.bool_ or sat.shape != (J,):
                return None
            obj["saturated"] = sat.tolist()
        if self.boot is not None:
            obj["boot"] = self.boot
        payload = wire.sample_payload(obj)
        # no field of a plain sample can hold null; a boot id "...null..." just takes the slow path
        return None if b"null" in payload else payload


class DevicePublisher:
    """Publish one device's samples on ``vdamp/D/sample``; obey ``vdamp/D/reference``.

    Parameters
    ----------
    session : zenoh.Session
        An open session (the caller owns it and closes it after this publisher).
    device : str
        The device name ``D`` (1 to 64 characters from ``[A-Za-z0-9_.-]``).
    joints : int
        ``J``: every array given to :meth:`publish` has this length (a scalar is fine for J = 1).
    service : str
        The ``service`` of the status (``"device"`` for a driver; ``"sim"``, ``"play-csv"``).
    status_period : float or None
        Seconds between statuses on ``vdamp/D/status`` (None: the owner publishes them).
    status_fields : callable, optional
        Called at each status; returns a mapping with any of ``counts``, ``extra``, ``params``,
        ``last_error`` merged into the publisher's own (the simulator adds its counts).
    boot : str, optional
        The ``boot`` field of every sample; default: a fresh random id.
    seq : int
        The ``seq`` of the first sample.
    congestion_control : zenoh.CongestionControl
        ``DROP`` (default): when Zenoh's transmission queue is full (the machine or the link
        is overloaded, a subscriber stopped reading) :meth:`publish` never waits and the sample
        may be lost (the estimator counts the gap in ``seq`` as ``missing``); ``BLOCK``: it
        waits, up to Zenoh's 5 s, rather than lose it (a file player, not a device loop).
    limits : SafetyLimits, optional
        The device's envelope (``docs/safety.md``); default :class:`SafetyLimits()`, a bench
        actuator's, which requires leases.
    start_profile : wire.Reference, dict or sequence of them, optional
        The profile the device starts with and returns to when a lease runs out (one for every
        joint, or one per joint with ``joint``); default constant 3 N m s/rad. It must lie
        within ``limits.damping_range``.
    strict : bool
        If True, :meth:`publish` raises :class:`vdamp_dash.wire.WireError` for a sample that
        breaks the contract; if False (default) it counts and logs it and returns None, so a
        sensor glitch never stops a control loop.

    Attributes
    ----------
    source : str or None
        Where the next sample comes from, named in the message of its rejection (``vdamp
        play-csv`` sets ``"log.csv line 12"`` before each row); None names none.

    Notes
    -----
    :meth:`publish` is meant to be called from one thread (the driver's loop). Reference
    callbacks run in the publisher's own thread, never in a Zenoh callback, and may block briefly.
    """

    def __init__(
        self,
        session: zenoh.Session,
        device: str,
        joints: int,
        *,
        service: str = "device",
        status_period: float | None = STATUS_PERIOD,
        status_fields: Callable[[], Mapping[str, Any]] | None = None,
        boot: str | None = None,
        strict: bool = False,
        seq: int = 0,
        congestion_control: zenoh.CongestionControl = zenoh.CongestionControl.DROP,
        limits: SafetyLimits | None = None,
        start_profile: Any = None,
    ) -> None:
        wire.check_device(device)
        if isinstance(joints, bool) or not isinstance(joints, int) or not 0 < joints:
            raise ValueError(f"joints: must be an integer >= 1, got {joints!r}")
        if joints > wire.MAX_JOINTS:
            raise ValueError(f"joints: at most {wire.MAX_JOINTS}, got {joints}")
        self.session = session
        self.device = device
        self.joints = joints
        self.service = service
        self.boot = boot if boot is not None else new_boot_id()
        self.strict = strict
        self.status_fields = status_fields
        self._encoder = SampleEncoder(joints, self.boot)
        self._seq = int(seq)
        self.limits = limits if limits is not None else SafetyLimits()
        self.start_profile = start_profiles(start_profile, joints, self.limits)
        self.counts: dict[str, int] = {
            "published": 0,
            "rejected": 0,
            "references": 0,
            "references_rejected": 0,
            "leases_expired": 0,
            "controls_taken": 0,
        }
        now = time.monotonic()
        self._gate = ReferenceGate(self.limits, joints, now)
        self._follower = ReferenceFollower(joints, self.start_profile, self.limits.max_slew, now)
        #: the last change of control ("control taken by ...", "lease of ... ran out"), or None
        self.control: str | None = None
        self.last_error: str | None = None
        self.source: str | None = None
        self.reference: dict[str, Any] | None = None
        self._rate = RateMeter()
        self._log = RateLimitedLog(log)
        self._changes = change_log(log)
        self._started = time.monotonic()
        self._closed = False
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._pub = session.declare_publisher(
            wire.sample_key(device),
            encoding=zenoh.Encoding.APPLICATION_JSON,
            express=True,
            congestion_control=congestion_control,
        )
        self._status_pub = session.declare_publisher(
            wire.status_key(device), encoding=zenoh.Encoding.APPLICATION_JSON
        )
        self._ref_sub: zenoh.Subscriber | None = None
        #: accepted references not delivered yet, the newest per joint (None: every joint)
        self._ref_pending: dict[int | None, wire.Reference] = {}
        self._ref_cv = threading.Condition()
        self._ref_callbacks: list[Callable[[wire.Reference], object]] = []
        self._threads: list[threading.Thread] = []
        self._status_period = status_period
        if status_period is not None:
            self._start_thread(self._status_loop, float(status_period), name="status")

    # -- the driver's side ---------------------------------------------------------------------

    def wait_for_subscriber(self, timeout: float, stop: threading.Event | None = None) -> bool:
        """Wait up to ``timeout`` s until something subscribes to the samples (an estimator, a
        dashboard, a recorder: Zenoh's matching status); True if one does. For a source that
        starts at once (``vdamp play-csv``), whose first samples would otherwise go out
        before the routes to the subscribers already there are set up."""
        deadline = time.monotonic() + timeout
        while not self._pub.matching_status.matching:
            left = deadline - time.monotonic()
            if left <= 0 or (stop is not None and stop.is_set()):
                return False
            time.sleep(min(0.01, left))
        return True

    @property
    def seq(self) -> int:
        """The ``seq`` the next sample gets."""
        return self._seq

    def skip(self, n: int = 1) -> None:
        """Account for ``n`` samples the device lost: the next ``seq`` jumps by ``n``."""
        if n < 0:
            raise ValueError(f"n: must be >= 0, got {n}")
        self._seq += int(n)

    def publish(
        self,
        position: ArrayLike,
        velocity: ArrayLike,
        torque: ArrayLike,
        normal_force: ArrayLike | None = None,
        damping_ref: ArrayLike | None = None,
        stamp_ns: int | None = None,
        **extra: Any,
    ) -> int | None:
        """Publish one sample of every joint; returns its ``seq``, or None if it was rejected.

        Parameters
        ----------
        position, velocity, torque : array_like, shape (J,)
            Joint angle (rad), velocity (rad/s) and dissipation torque (N m).
        normal_force, damping_ref : array_like, shape (J,), optional
            Normal force of the damper (N) and the damping being tracked (N m s/rad, [0, 100]).
        stamp_ns : int, optional
            Time of the sample, ns since the Unix epoch; default ``time.time_ns()`` now.
        **extra
            ``true_velocity``, ``true_torque``, ``true_damping``, ``saturated`` (simulators), or
            any further JSON field, carried through to the estimator and the recorder.

        A rejected sample (NaN, wrong length, out of range: ``docs/wire.md``) still uses up its
        ``seq``, so the estimator sees the gap; it is counted as ``rejected`` in the status.
        """
        seq = self._seq
        self._seq = seq + 1
        if stamp_ns is None:
            stamp_ns = time.time_ns()
        try:
            payload = self._encode(
                seq, stamp_ns, position, velocity, torque, normal_force, damping_ref, extra
            )
        except wire.WireError as exc:
            self.counts["rejected"] += 1
            where = f" ({self.source})" if self.source else ""
            self.last_error = f"sample {seq}{where}: {exc}"
            self._log.warning("rejected sample", f"{self.source}: {exc}" if where else str(exc))
            if self.strict:
                raise
            return None
        self._pub.put(payload)
        self.counts["published"] += 1
        self._rate.tick()
        return seq

    def encode_block(
        self, stamps_ns: list[int], fields: Mapping[str, np.ndarray], seq0: int | None = None
    ) -> list[bytes] | None:
        """The payloads of the next ``n`` samples, from ``seq`` on (or from ``seq0``, for a
        loop that computes further ahead than it has published), without publishing them.

        For a loop that computes its samples ahead (the simulator): ``fields`` maps sample
        fields (``position``, ``velocity``, ``torque`` and any of ``normal_force``,
        ``damping_ref``, ``true_velocity``, ``true_torque``, ``true_damping``, ``saturated``) to
        arrays of shape (n, J), checked once for the whole block. Publish the payloads in order
        with :meth:`put_encoded`; payloads not published (a live change made them stale) are
        simply dropped and encoded again. None if a value needs :meth:`publish`'s per-sample
        path (which names the offending field).
        """
        J, n = self.joints, len(stamps_ns)
        names = [name for name in _VECTOR_NAMES if fields.get(name) is not None]
        if not {"position", "velocity", "torque"} <= set(names):
            return None
        arrays: dict[str, np.ndarray] = {}
        for name in names:
            a = fields[name]
            if type(a) is not np.ndarray or a.shape != (n, J) or a.dtype.kind != "f":
                return None
            lo, hi = _LIMITS[name]
            if n and not (a.min() >= lo and a.max() <= hi):  # NaN fails both
                return None
            arrays[name] = a
        sat = fields.get("saturated")
        if sat is not None:
            if type(sat) is not np.ndarray or sat.shape != (n, J) or sat.dtype != np.bool_:
                return None
            arrays["saturated"] = sat
        seq0 = self._seq if seq0 is None else seq0
        if seq0 + n > wire.INT64_MAX or any(not 0 <= t <= wire.INT64_MAX for t in stamps_ns):
            return None
        return wire.sample_payloads(seq0, stamps_ns, arrays, self.boot)

    def put_encoded(self, payload: bytes) -> int:
        """Publish the next payload of :meth:`encode_block`; returns its ``seq``."""
        seq = self._seq
        self._seq = seq + 1
        self._pub.put(payload)
        self.counts["published"] += 1
        self._rate.tick()
        return seq

    def _encode(self, seq, stamp_ns, position, velocity, torque, normal_force, damping_ref, extra):
        J = self.joints
        given = {"position": position, "velocity": velocity, "torque": torque}
        if normal_force is not None:
            given["normal_force"] = normal_force
        if damping_ref is not None:
            given["damping_ref"] = damping_ref
        others = {}
        for name, value in extra.items():
            if name in _OPTIONAL_FIELDS:
                if value is not None:
                    given[name] = value
            else:
                others[name] = value
        if not others:
            payload = self._encoder.encode(seq, stamp_ns, given)
            if payload is not None:
                return payload
        # Slow path: the wire module validates everything and names the offending field.
        if J == 1:  # scalars are fine for one joint
            given = {k: [v] if _scalar(v) else v for k, v in given.items()}
        if "boot" not in others:
            others["boot"] = self.boot
        clash = sorted(set(others) & _SAMPLE_FIELDS)
        if clash:
            raise wire.WireError(f"{clash[0]}: is a field of the sample, not an extra field")
        sample = wire.Sample(seq=seq, stamp_ns=stamp_ns, **given, extra=others)
        if sample.joints != J:
            raise wire.WireError(
                f"position: must have {J} entries (one per joint), got {sample.joints}"
            )
        return sample.to_json()

    # -- references ------------------------------------------------------------------------------

    def on_reference(self, callback: Callable[[wire.Reference], object]) -> None:
        """Follow ``vdamp/D/reference``; call ``callback(reference)`` for each one accepted.

        Each reference goes through the safety envelope first (:class:`ReferenceGate`, in the
        Zenoh callback: nothing is queued, so a refused flood never delays the next accepted
        one); the accepted ones wait, the newest per joint, for the publisher's reference
        thread, which calls the callbacks and sets :meth:`damping_reference`'s profile. When a
        lease runs out, the callbacks get the start profile (one reference per start profile).

        ``reference`` is a :class:`vdamp_dash.wire.Reference`: ``reference.profile_dict()`` is
        the profile (``{"profile": "constant", "value": 3.0}``), ``reference.joint`` the joint
        it is for (None: every joint). If the callback raises :class:`ValueError` the reference
        is counted as refused, with the message as the status' ``last_error``.
        """
        with self._lock:
            self._ref_callbacks.append(callback)
            if self._ref_sub is None:
                self._start_thread(self._reference_loop, name="reference")
                self._ref_sub = self.session.declare_subscriber(
                    wire.reference_key(self.device),
                    zenoh.handlers.Callback(self._on_reference_sample, indirect=False),
                )

    def damping_reference(self, now: float | None = None) -> npt.NDArray[np.float64]:
        """The damping to follow now, (J,) N m s/rad: each joint's accepted profile (or the
        start profile) evaluated since it was set and slew-limited (``limits.max_slew``).
        Call it once per control step; ``now`` is ``time.monotonic()`` unless given."""
        with self._ref_cv:
            return self._follower.value(time.monotonic() if now is None else now)

    @property
    def owner(self) -> str | None:
        """Who holds control (a running lease), None if nobody."""
        return self._gate.owner

    def lease_left(self) -> float | None:
        """Seconds left of the running lease, None if none runs."""
        return self._gate.lease_left(time.monotonic())

    def _refuse(self, reason: str) -> None:
        self.counts["references_rejected"] += 1
        self.last_error = f"reference refused: {reason}"
        self._log.warning("reference refused", reason)

    def _on_reference_sample(self, sample: zenoh.Sample) -> None:
        # a Zenoh thread: decode and decide (tens of microseconds), never queue what is refused
        now = time.monotonic()
        try:
            ref = wire.decode_reference(sample.payload.to_bytes())
        except wire.WireError as exc:
            with self._ref_cv:
                self._refuse(str(exc))
            return
        with self._ref_cv:
            verdict = self._gate.decide(now, ref)
            if not verdict.accepted:
                self._refuse(verdict.reason or "refused")
                return
            if verdict.taken_from is not None:
                self.counts["controls_taken"] += 1
                self.control = f"control taken by {ref.owner!r} from {verdict.taken_from}"
                log.warning("%s", self.control)
            if ref.joint is None:
                self._ref_pending.clear()
            self._ref_pending[ref.joint] = ref
            self._ref_cv.notify()

    def _reference_loop(self) -> None:
        cv = self._ref_cv
        while True:
            with cv:
                while not self._closed:
                    now = time.monotonic()
                    expired = self._gate.expire(now)
                    if expired or self._ref_pending:
                        break
                    cv.wait(self._gate.lease_left(now))  # None: until notified
                if self._closed:
                    return
                refs = list(self._ref_pending.values())
                self._ref_pending.clear()
                if expired:
                    self.counts["leases_expired"] += 1
                    self.control = "lease ran out: back to the start profile"
                    log.warning("%s", self.control)
            if expired:
                for profile in self.start_profile:
                    self._apply_reference(wire.Reference.from_dict(profile.to_dict()), start=True)
                self._publish_status_now()
            for ref in refs:
                self._apply_reference(ref)

    def _apply_reference(self, ref: wire.Reference, start: bool = False) -> None:
        try:
            for callback in list(self._ref_callbacks):
                callback(ref)
        except ValueError as exc:  # WireError is a ValueError
            with self._ref_cv:
                self._refuse(str(exc))
            return
        except Exception as exc:  # a bug in the driver's callback must not kill the thread
            with self._ref_cv:
                self.counts["references_rejected"] += 1
                self.last_error = f"reference callback failed: {type(exc).__name__}: {exc}"
            log.exception("reference callback failed")
            return
        d = ref.profile_dict()
        if ref.joint is not None:
            d["joint"] = ref.joint
        profile = sim_profiles.profile_from_dict(d)
        with self._ref_cv:
            self._follower.set(time.monotonic(), profile)
            if not start:
                self.counts["references"] += 1
            self.reference = d
        self._changes.report("reference", json_compact(d))

    def _publish_status_now(self) -> None:
        if self._status_period is None or self._closed:
            return
        try:
            self.publish_status()
        except zenoh.ZError as exc:
            self._log.warning("status not published", str(exc))

    # -- status ------------------------------------------------------------------------------------

    def status(self) -> wire.Status:
        """The status this publisher would publish now (also resets the rate measurement)."""
        more = dict(self.status_fields()) if self.status_fields is not None else {}
        counts = {**self.counts, **more.get("counts", {})}
        extra = {
            "joints": self.joints,
            "boot": self.boot,
            "seq": self._seq,
            "reference": self.reference,
            **more.get("extra", {}),
            "owner": self._gate.owner,
            "lease_left_s": self.lease_left(),
            "control": self.control,
            "limits": self.limits.to_dict(),
        }
        self._log.flush()
        self._changes.flush()
        return make_status(
            self.service,
            self.device,
            self._started,
            counts,
            self._rate.rate(),
            params=more.get("params"),
            last_error=more.get("last_error", self.last_error),
            extra=extra,
        )

    def publish_status(self) -> None:
        """Publish :meth:`status` on ``vdamp/D/status`` now."""
        try:
            self._status_pub.put(self.status().to_json())
        except wire.WireError as exc:  # a bug: say so, do not stop the device
            log.error("status not published: %s", exc)

    def _status_loop(self, period: float) -> None:
        while not self._stop.wait(period):
            try:
                self.publish_status()
            except zenoh.ZError as exc:
                if self._stop.is_set() or "closed" in str(exc):
                    return  # (stopping: the session may close before this publisher does)
                self._log.warning("status not published", str(exc))

    # -- life cycle ----------------------------------------------------------------------------------

    def _start_thread(self, target: Callable[..., None], *args: Any, name: str) -> None:
        t = threading.Thread(
            target=target, args=args, name=f"vdamp-{self.device}-{name}", daemon=True
        )
        t.start()
        self._threads.append(t)

    def close(self) -> None:
        """Stop the threads and undeclare (the session stays open). Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._ref_sub is not None:
            self._ref_sub.undeclare()
        with self._ref_cv:
            self._ref_cv.notify_all()
        for t in self._threads:
            t.join(timeout=2.0)
        self._pub.undeclare()
        self._status_pub.undeclare()

    def __enter__(self) -> DevicePublisher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _scalar(x: Any) -> bool:
    return isinstance(x, int | float | np.number | np.bool_) or (
        isinstance(x, np.ndarray) and x.ndim == 0
    )


def json_compact(obj: Any) -> str:
    """Compact JSON for log lines."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=True)
