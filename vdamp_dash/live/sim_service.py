"""``vdamp sim``: the simulated VPDA rig (:mod:`sim`) as a device on Zenoh.

Publishes one sample per period on ``vdamp/D/sample`` in real time, on absolute deadlines
(sample ``k`` is due at ``start + k / rate``, so there is no drift over hours), and a status on
``vdamp/D/status`` once a second (``"service": "sim"``, with the current ``excitation`` and
``reference``). It obeys

- ``vdamp/D/reference`` (wire :class:`~vdamp_dash.wire.Reference`): the new damping profile is
  applied from the next sample on, through the device's safety envelope (``docs/safety.md``:
  ``--damping-range``, ``--max-slew``, ``--max-reference-rate``, leases and one owner at a
  time); a refused one is counted (reason in the status' ``last_error``) and the current one
  kept; when a lease runs out the rig returns to its ``--profile``;
- ``vdamp/D/sim/excitation`` (an extension of the wire for the dashboard): a JSON object of
  :class:`sim.Excitation` fields (``Excitation.to_dict()``); fields left out keep their current
  values, so ``{"amplitude": 0.3}`` changes the amplitude only.

Timing: a sample published more than half a period after its deadline counts as ``late``; when
the loop is more than :data:`MAX_BEHIND` behind (the machine was suspended, or overloaded) it
skips the samples it missed (counted as ``dropped``; the estimator sees a gap in ``seq``) rather
than publishing a burst. ``stamp_ns`` is the wall-clock time of the sample's deadline.

:class:`SimService` is the same thing for use inside another program (``vdamp demo``)::

    with zenoh.open(conf) as session, SimService(session, "sim1", joints=2) as sim:
        ...  # publishing in a background thread until the block ends
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import queue
import sys
import threading
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import fields
from typing import Any

import zenoh

import sim
from sim.control import controller_report
from sim.rig import ExcitationBusy
from vdamp_dash import wire
from vdamp_dash.errors import CliError
from vdamp_dash.live.publisher import DevicePublisher, json_compact
from vdamp_dash.live.safety import SafetyLimits
from vdamp_dash.live.service import (
    STATUS_PERIOD,
    BackgroundService,
    RateLimitedLog,
    change_log,
    new_boot_id,
    settle,
    setup_logging,
    stop_on_signals,
)
from vdamp_dash.live.zenoh_conf import add_zenoh_arguments, open_session

HELP = "run the simulated actuator rig and publish its samples on Zenoh in real time"

log = logging.getLogger("vdamp.sim")

#: when the loop is this far behind its deadlines (s), it skips ahead instead of bursting. A
#: scheduling hiccup of a loaded machine (tens to hundreds of ms) is caught up by publishing the
#: missed samples at once, so nothing is lost; only a real stall (a suspended machine) skips.
MAX_BEHIND = 1.0
#: a sample published later than this fraction of a period after its deadline is ``late``
LATE_FRACTION = 0.5
#: longest single sleep (s), so that a stop request is seen quickly at low rates
_MAX_SLEEP = 0.05
#: samples computed and encoded at a time, ahead of their deadlines
LOOKAHEAD = 50
#: samples kept computed ahead at least (s of them: AHEAD_MIN / rate): enough to cover a block
#: of the rig (3-4 ms at J = 100 on the build machine) and a scheduling hiccup. With the chunk
#: being computed, the samples not yet published stay within the rig's last two blocks, which
#: is as far back as it can rewind for a live change
AHEAD_MIN = 60
assert AHEAD_MIN + LOOKAHEAD <= sim.rig.BLOCK
#: the interpreter's thread switch interval at most (s) while a simulator runs: how long the
#: publishing thread, woken at a deadline, may wait for the GIL held by the computing one
#: (Python's default is 5 ms, five sample periods at 1 kHz)
SWITCH_INTERVAL_S = 2e-4
#: samples skipped (computed, not published) at a time when the loop is badly behind
SKIP_PIECE = 1000
#: ``vdamp sim``'s safety envelope with no flags, and ``vdamp demo``'s: a bench actuator's
#: (:class:`SafetyLimits`' defaults), references without a lease accepted (so that one-shot
#: references from scripts work; ``--require-lease`` refuses them)
SIM_LIMITS = SafetyLimits(require_lease=False)
#: congestion control of ``vdamp sim``'s and ``vdamp demo``'s samples: the device loop never
#: waits for a subscriber that stopped reading (docs/safety.md)
SIM_CONGESTION_CONTROL = zenoh.CongestionControl.DROP
#: how long ``vdamp sim`` waits for its loop to finish at a stop (s); a loop blocked in a put
#: is left to the process's exit
STOP_WAIT_S = 0.25
#: excitation changes waiting to be applied at most (a flood merges the oldest)
MAX_PENDING_EXCITATIONS = 64
#: excitation changes are applied at most this often (s of samples): those arriving meanwhile
#: wait, merged, and are applied together (each change costs a new hand motion, ~1 ms); also the
#: delay before trying again when the rig is busy blending in earlier ones (ExcitationBusy)
EXCITATION_RETRY_S = 0.02


def _sleep_until(deadline_ns: int, stop: threading.Event) -> bool:
    """Sleep until ``time.monotonic_ns()`` reaches ``deadline_ns``; False if ``stop`` was set."""
    while True:
        wait = (deadline_ns - time.monotonic_ns()) / 1e9
        if wait <= 0:
            return True
        if wait > _MAX_SLEEP:
            if stop.wait(_MAX_SLEEP):
                return False
        else:
            time.sleep(wait)
            return True


def excitation_key(device: str) -> str:
    """``vdamp/<device>/sim/excitation``: where the simulator takes excitation changes."""
    return wire.excitation_key(device)


def controller_key(device: str) -> str:
    """``vdamp/<device>/sim/controller``: where the simulator takes ``{"closed_loop": bool}``,
    the damping controller's mode (:meth:`sim.Rig.set_closed_loop`)."""
    return wire.key_pattern("controller", wire.check_device(device))


def decode_controller(payload: Any) -> bool:
    """The ``closed_loop`` of a controller payload ``{"closed_loop": true|false}``.

    Raises
    ------
    ValueError
        Not a JSON object, an unknown field, or ``closed_loop`` missing or not a boolean.
    """
    obj = wire.parse_payload(payload)
    if not isinstance(obj, Mapping):
        raise wire.WireError("payload: a controller setting must be a JSON object")
    obj = dict(obj)
    if obj.pop("v", 1) != 1:
        raise wire.WireError("v: unsupported version")
    unknown = set(obj) - {"closed_loop"}
    if unknown:
        raise wire.WireError(f"{sorted(unknown)[0]}: not a controller field (closed_loop)")
    if not isinstance(obj.get("closed_loop"), bool):
        raise wire.WireError(
            f"closed_loop: must be true or false, got {json.dumps(obj.get('closed_loop'))}"
        )
    return obj["closed_loop"]


def decode_excitation(payload: Any, current: sim.Excitation) -> sim.Excitation:
    """An :class:`sim.Excitation` from a payload of (some of) its fields over ``current``.

    Raises
    ------
    ValueError
        Not a JSON object, an unknown field, or an invalid value (named).
    """
    obj = wire.parse_payload(payload)
    if not isinstance(obj, Mapping):
        raise wire.WireError("payload: an excitation must be a JSON object")
    obj = dict(obj)
    if obj.pop("v", 1) != 1:
        raise wire.WireError("v: unsupported version")
    return sim.Excitation.from_dict({**current.to_dict(), **obj})


class _Ahead:
    """What the computing thread of :meth:`SimService._loop` has ready, and what it is asked.

    ``items`` holds the next samples to publish, in order from the publisher's next ``seq``:
    payloads (bytes) or, for the per-sample path, :class:`sim.RigSample`. Only the publishing
    thread takes from it; the computing thread appends to it and, serving a request, empties
    it while the publishing thread waits (so the publisher's ``seq`` holds still meanwhile).
    """

    def __init__(self) -> None:
        self.cv = threading.Condition()
        self.items: deque[bytes | sim.RigSample] = deque()
        self.request: str | None = None  # "change" or "skip", from the publishing thread
        self.request_at = 0  # time.monotonic_ns() when it asked
        self.served = 0  # requests served so far
        self.closed = False
        self.error: BaseException | None = None

    # -- the publishing thread
    def ask(self, request: str, stop: threading.Event, now: int = 0) -> bool:
        """Ask for ``request`` and wait until it is served; False on a stop."""
        with self.cv:
            self.request, self.request_at = request, now
            served = self.served
            self.cv.notify_all()
            while self.served == served:
                self._raise()
                if stop.is_set():
                    return False
                self.cv.wait(0.05)
        return True

    def first(self, stop: threading.Event) -> bytes | sim.RigSample | None:
        """The next item (left in place: :meth:`pop` takes it), waiting for it; None on a stop."""
        with self.cv:
            while not self.items:
                self._raise()
                if stop.is_set():
                    return None
                self.cv.wait(0.05)
            return self.items[0]

    def pop(self) -> None:
        with self.cv:
            self.items.popleft()
            if len(self.items) < AHEAD_MIN:
                self.cv.notify_all()

    def close(self) -> None:
        with self.cv:
            self.closed = True
            self.cv.notify_all()

    def _raise(self) -> None:
        if self.error is not None:
            raise self.error

    # -- the computing thread
    def wait_for_work(self, stop: threading.Event) -> tuple[str | None, int]:
        """``(request or None, time asked)`` once there is something to do; a request empties
        ``items`` first (the publishing thread waits for it meanwhile). ``"stop"`` at a stop."""
        with self.cv:
            while self.request is None and len(self.items) >= AHEAD_MIN:
                if self.closed or stop.is_set():
                    return "stop", 0
                self.cv.wait(0.05)
            if self.closed or stop.is_set():
                return "stop", 0
            if self.request is not None:
                self.items.clear()
            return self.request, self.request_at

    def add(self, items: list[bytes | sim.RigSample], served: bool) -> None:
        """Append what was computed; a request that came meanwhile drops it (its samples are
        computed again after the rewind). ``served``: these answer the request taken."""
        with self.cv:
            if served:
                self.request = None
                self.served += 1
            elif self.request is not None:
                return
            self.items.extend(items)
            self.cv.notify_all()

    def fail(self, exc: BaseException) -> None:
        with self.cv:
            self.error = exc
            self.cv.notify_all()


class SimService(BackgroundService):
    """The simulated rig publishing on Zenoh as device ``device``.

    Parameters
    ----------
    session : zenoh.Session
        An open session (owned by the caller).
    device : str
        Device name ``D``.
    joints : int
        Number of joints J.
    rate : float
        Sample rate, Hz.
    seed : int
        Seed of the rig's random streams.
    excitation : sim.Excitation or dict, optional
        Initial hand motion (default: manual).
    reference : sim profile or dict, optional
        Initial damping reference (default: constant 3 N m s/rad).
    params : sim.RigParams, optional
        Physics and sensors of the rig.
    truth : bool
        Publish the ground truth (``true_velocity``, ``true_torque``, ``true_damping``,
        ``saturated``) with each sample.
    status_period : float
        Seconds between statuses.
    limits : SafetyLimits, optional
        The device's safety envelope; default :meth:`SafetyLimits.wire_only` (no limits beyond
        the wire's; ``vdamp sim`` passes its flags', :data:`SIM_LIMITS` by default, and
        ``vdamp demo`` :data:`SIM_LIMITS`). The rig's
        damping reference follows ``limits.max_slew``; a lease that runs out returns it to
        ``reference``.
    congestion_control : zenoh.CongestionControl
        Of the samples: ``BLOCK`` (default in-process, so that a test sees every sample) or
        :data:`SIM_CONGESTION_CONTROL` (``DROP``, ``vdamp sim`` and ``vdamp demo``: the device
        loop never waits for a subscriber that stopped reading).
    closed_loop : bool, optional
        The damping controller's mode (:class:`sim.Rig`'s ``closed_loop``); changed live on
        :func:`controller_key`.

    Use :meth:`run` in a thread of your own (it returns when ``stop`` is set), or
    :meth:`start` / :meth:`stop` (or ``with``) to run it in a background thread.
    """

    def __init__(
        self,
        session: zenoh.Session,
        device: str,
        joints: int = 1,
        rate: float = 1000.0,
        seed: int = 0,
        excitation: sim.Excitation | Mapping[str, Any] | None = None,
        reference: sim.Profile | Mapping[str, Any] | None = None,
        *,
        params: sim.RigParams | None = None,
        truth: bool = True,
        status_period: float = STATUS_PERIOD,
        limits: SafetyLimits | None = None,
        congestion_control: zenoh.CongestionControl = zenoh.CongestionControl.BLOCK,
        closed_loop: bool | None = None,
    ) -> None:
        wire.check_device(device)
        self.congestion_control = congestion_control
        self.session = session
        self.device = device
        self.limits = limits if limits is not None else SafetyLimits.wire_only()
        self.rig = sim.Rig(
            params,
            joints,
            seed,
            rate,
            excitation,
            reference,
            None,
            closed_loop,
            max_slew=self.limits.max_slew,
        )
        #: the profiles the rig starts with, which a lease that runs out returns it to
        self.start_profile = [p.to_dict() for p in self._distinct(self.rig.references)]
        self.joints, self.rate, self.seed = self.rig.joints, self.rig.rate, self.rig.seed
        self.truth = truth
        self.status_period = status_period
        self.boot = new_boot_id()
        self.counts = {
            "late": 0,
            "dropped": 0,
            "excitations": 0,
            "excitations_rejected": 0,
            "excitations_merged": 0,
            "excitations_dropped": 0,
        }
        self._pending: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        #: excitation payloads not applied yet (at most MAX_PENDING_EXCITATIONS: a flood merges
        #: the oldest, :meth:`_merge_oldest`), and the lock of it and of its counts
        self._excitations: deque[bytes] = deque()
        self._exc_lock = threading.Lock()
        #: the waiting excitation changes are not tried before this sample (the rig was busy)
        self._exc_retry_seq = 0
        self._flood_log = RateLimitedLog(log)
        self._changes = change_log(log)
        self._snapshot()
        self._pub: DevicePublisher | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.error: BaseException | None = None

    # -- live changes (called from Zenoh and publisher threads: only validate and enqueue) ---

    def _on_reference(self, ref: wire.Reference) -> None:
        d = ref.profile_dict()
        if ref.joint is not None:
            d["joint"] = ref.joint
        profile = sim.profile_from_dict(d)  # ValueError: refused, reason in the status
        self._pending.put(("reference", profile))

    @staticmethod
    def _distinct(profiles: tuple[sim.Profile, ...]) -> list[sim.Profile]:
        """One profile for every joint if they all follow the same, else one per joint."""
        plain = [p.to_dict() for p in profiles]
        for d in plain:
            d.pop("joint", None)
        if all(d == plain[0] for d in plain):
            return [sim.profile_from_dict(plain[0])]
        return [sim.profile_from_dict({**d, "joint": j}) for j, d in enumerate(plain)]

    def _on_controller(self, sample: zenoh.Sample) -> None:
        try:
            on = decode_controller(sample.payload.to_bytes())
        except ValueError as exc:
            log.warning("controller setting refused: %s", exc)
            return
        self._pending.put(("controller", on))

    def _on_excitation(self, sample: zenoh.Sample) -> None:
        data = sample.payload.to_bytes()
        with self._exc_lock:
            if len(self._excitations) >= MAX_PENDING_EXCITATIONS:
                self._merge_oldest()
            self._excitations.append(data)

    def _merge_oldest(self) -> None:
        """Make the two oldest waiting excitation changes one (the newer one's fields win), so
        a flood loses none of its fields: the state after the merged change is the state after
        the two. One that is not a JSON object (it would be refused) is dropped instead."""
        q = self._excitations
        older, newer = q.popleft(), q.popleft()
        objs = []
        for data in (older, newer):
            try:
                obj = wire.parse_payload(data)
            except wire.WireError:
                obj = None
            objs.append(obj if isinstance(obj, Mapping) else None)
        if objs[0] is None or objs[1] is None:
            q.appendleft(newer if objs[0] is None else older)
            self.counts["excitations_dropped"] += 1
            why = "not a JSON object"
        else:
            q.appendleft(json.dumps({**objs[0], **objs[1]}).encode())
            self.counts["excitations_merged"] += 1
            why = "the two oldest merged into one"
        self._flood_log.warning(
            "excitation flood", f"more than {MAX_PENDING_EXCITATIONS} changes waiting: {why}"
        )

    def _excitations_due(self) -> bool:
        return bool(self._excitations) and (
            self._pub is None or self._pub.seq >= self._exc_retry_seq
        )

    def _has_pending(self) -> bool:
        return not self._pending.empty() or self._excitations_due()

    def _apply_pending(self, pub: DevicePublisher) -> None:
        """Apply the changes waiting now, references first, in the order they came; those that
        arrive meanwhile wait for the next sample (changes arriving as fast as they are applied
        must not keep the loop from publishing, nor from seeing a stop).

        The waiting excitation changes are checked one by one, in order (each is refused or
        taken on its own), and the rig is given the result once: what it would make of them
        one after the other at this sample, at the cost of one change (a new hand motion).
        Further changes wait at least :data:`EXCITATION_RETRY_S` (merged, see
        :meth:`_merge_oldest`), and longer while the rig is busy blending in earlier ones."""
        refs = []
        for _ in range(self._pending.qsize()):
            try:
                refs.append(self._pending.get_nowait()[1])
            except queue.Empty:
                break
        excitations: list[bytes] = []
        with self._exc_lock:
            if self._excitations_due():
                excitations = list(self._excitations)
                self._excitations.clear()
        loops = [x for x in refs if isinstance(x, bool)]
        refs = [x for x in refs if not isinstance(x, bool)]
        for on in loops:
            self.rig.set_closed_loop(on)
            self._changes.report("controller", f"from sample {self.rig.seq}: closed_loop={on}")
        for profile in refs:
            try:
                self.rig.set_reference(profile)
            except ValueError as exc:
                self._refused(pub, "reference", exc)
                continue
            self._changes.report(
                "reference", f"from sample {self.rig.seq}: {json_compact(profile.to_dict())}"
            )
        if excitations:
            self._apply_excitations(pub, excitations)
        if refs or excitations or loops:
            self._snapshot()

    def _apply_excitations(self, pub: DevicePublisher, payloads: list[bytes]) -> None:
        exc, taken = self.rig.excitation, 0
        for data in payloads:
            try:
                exc = decode_excitation(data, exc)
            except ValueError as error:  # WireError included
                self._refused(pub, "excitation", error)
                continue
            taken += 1
        if not taken:
            return
        retry = max(1, round(EXCITATION_RETRY_S * self.rate))
        self._exc_retry_seq = pub.seq + retry
        try:
            self.rig.set_excitation(exc)
        except ExcitationBusy as busy:
            # they wait as one change (the oldest of those waiting): applied once the oldest
            # blends are over
            with self._exc_lock:
                self._excitations.appendleft(json.dumps(exc.to_dict()).encode())
            self.counts["excitations_merged"] += taken - 1
            self._flood_log.warning("excitation deferred", str(busy))
            return
        self.counts["excitations"] += taken
        self._changes.report(
            "excitation", f"from sample {self.rig.seq}: {json_compact(exc.to_dict())}"
        )

    def _refused(self, pub: DevicePublisher, kind: str, exc: ValueError) -> None:
        if kind == "excitation":
            self.counts["excitations_rejected"] += 1
        else:
            pub.counts["references_rejected"] = pub.counts.get("references_rejected", 0) + 1
            pub.counts["references"] -= 1
        pub.last_error = f"{kind} refused: {exc}"
        self._flood_log.warning(f"{kind} refused", str(exc))  # (a flood: one line/10 s)

    def _snapshot(self) -> None:
        """Copies of the live settings for the status (read from the status thread)."""
        refs = [p.to_dict() for p in self.rig.references]
        for d in refs:
            d.pop("joint", None)
        self._references = refs
        self._reference = refs[0] if all(d == refs[0] for d in refs) else None
        self._excitation = self.rig.excitation.to_dict()
        self._controller = controller_report(self.rig)

    def _status_fields(self) -> dict[str, Any]:
        self._flood_log.flush()  # (about once a second: the summaries of repeated warnings)
        self._changes.flush()
        return {
            "counts": dict(self.counts),
            "params": self.rig.params.to_dict(),
            "extra": {
                "excitation": self._excitation,
                "reference": self._reference,
                "references": self._references,
                "rate": self.rate,
                "seed": self.seed,
                "truth": self.truth,
                "controller": self._controller,
            },
        }

    # -- the loop ------------------------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        """Publish samples in real time until ``stop`` is set; then undeclare everything.

        Lowers the interpreter's thread switch interval to :data:`SWITCH_INTERVAL_S` (for the
        whole process) if it is longer."""
        if sys.getswitchinterval() > SWITCH_INTERVAL_S:
            sys.setswitchinterval(SWITCH_INTERVAL_S)
        with (
            DevicePublisher(
                self.session,
                self.device,
                self.joints,
                service="sim",
                status_period=self.status_period,
                status_fields=self._status_fields,
                boot=self.boot,
                seq=self.rig.seq,
                limits=self.limits,
                start_profile=self.start_profile,
                congestion_control=self.congestion_control,
            ) as pub,
            self.session.declare_subscriber(
                excitation_key(self.device),
                zenoh.handlers.Callback(self._on_excitation, indirect=False),
            ),
            self.session.declare_subscriber(
                controller_key(self.device),
                zenoh.handlers.Callback(self._on_controller, indirect=False),
            ),
        ):
            pub.on_reference(self._on_reference)
            self._pub = pub
            log.info(
                "device %s: %d joint(s) at %g Hz on %s (boot %s)",
                self.device,
                self.joints,
                self.rate,
                wire.sample_key(self.device),
                self.boot,
            )
            self._loop(pub, stop)
            pub.publish_status()

    def _loop(self, pub: DevicePublisher, stop: threading.Event) -> None:
        """Publish on absolute deadlines what a second thread computes ahead.

        The computing thread (:meth:`_compute_loop`) keeps at least :data:`AHEAD_MIN` samples
        computed and encoded, up to :data:`LOOKAHEAD` at a time (one numpy pass and one bounds
        check per block instead of per sample); this thread sleeps to each deadline and
        publishes. A block of the rig takes milliseconds with many joints (3-4 ms at J = 100),
        which, computed here, made the samples due meanwhile late, then sent at once. A live
        change, or a skip when badly behind, is asked of the computing thread, which drops
        what it has ahead, rewinds the rig to the first sample not yet published (within the
        rig's last two blocks: ``AHEAD_MIN + LOOKAHEAD <= sim.rig.BLOCK``) and goes on from
        there, so a change still applies from the next sample.
        """
        rate = self.rate
        period_ns = 1e9 / rate
        late_ns = LATE_FRACTION * period_ns
        behind_ns = MAX_BEHIND * 1e9
        t0 = time.monotonic_ns()
        wall0 = time.time_ns()
        k0 = self.rig.seq
        ahead = _Ahead()
        worker = threading.Thread(
            target=self._compute_loop,
            args=(pub, ahead, stop, (t0, wall0, k0, period_ns)),
            name=f"vdamp-sim-compute-{self.device}",
            daemon=True,
        )
        worker.start()
        try:
            while not stop.is_set():
                if self._has_pending() and not ahead.ask("change", stop):
                    return
                item = ahead.first(stop)
                if item is None:
                    return
                seq = pub.seq
                offset = round((seq - k0) * period_ns)
                deadline = t0 + offset
                now = time.monotonic_ns()
                if now < deadline:
                    if not _sleep_until(deadline, stop):
                        return
                    if self._has_pending():
                        continue  # apply it to this sample
                    now = time.monotonic_ns()
                elif now - deadline > behind_ns:
                    # Badly behind: skip the samples whose time has passed (the estimator sees
                    # a gap); the computing thread works out how many from ``now``
                    if not ahead.ask("skip", stop, now):
                        return
                    continue
                elif now - deadline > late_ns:
                    self.counts["late"] += 1
                ahead.pop()
                if type(item) is bytes:
                    pub.put_encoded(item)
                else:  # a value the fast path leaves to publish(), which names it
                    self._publish_sample(pub, item, wall0 + offset)
        finally:
            ahead.close()
            worker.join(timeout=STOP_WAIT_S)

    def _compute_loop(
        self,
        pub: DevicePublisher,
        ahead: _Ahead,
        stop: threading.Event,
        clock: tuple[int, int, int, float],
    ) -> None:
        """The computing thread of :meth:`_loop`: fill ``ahead``, serve its requests."""
        t0, wall0, k0, period_ns = clock
        rig = self.rig
        try:
            while True:
                request, now = ahead.wait_for_work(stop)
                if request == "stop":
                    return
                seq = pub.seq  # (a request holds the publishing thread: seq holds still)
                if request == "change":
                    rig.rewind(seq)
                    self._apply_pending(pub)
                elif request == "skip":
                    skip = math.ceil((now - t0) / period_ns) - (seq - k0)
                    rig.rewind(seq)
                    # the rig computes the samples it skips (its state must follow them):
                    # seconds of work at a high rate and many joints, so in pieces, seeing a
                    # stop in between
                    for done in range(0, skip, SKIP_PIECE):
                        if stop.is_set() or ahead.closed:
                            return
                        rig.run(min(SKIP_PIECE, skip - done))
                    pub.skip(skip)
                    self.counts["dropped"] += skip
                    deadline = t0 + round((seq - k0) * period_ns)
                    log.warning("%.0f ms behind: skipped %d samples", (now - deadline) / 1e6, skip)
                items = self._compute_ahead(pub, wall0, k0, period_ns)
                if rig.controller is not None:  # its status, for the status thread
                    self._controller = controller_report(rig)
                ahead.add(items, served=request is not None)
        except BaseException as exc:  # the publishing thread raises it
            ahead.fail(exc)

    def _compute_ahead(
        self, pub: DevicePublisher, wall0: int, k0: int, period_ns: float
    ) -> list[bytes | sim.RigSample]:
        """The payloads of the next samples, up to :data:`LOOKAHEAD` and within one rig block;
        or, when a value needs :meth:`DevicePublisher.publish`'s per-sample path (which names
        the offending field), that one sample as a :class:`sim.RigSample`."""
        rig = self.rig
        n = min(LOOKAHEAD, rig.computed_ahead() or LOOKAHEAD)
        seq0 = rig.seq
        r = rig.run(n)
        stamps = [wall0 + round((k - k0) * period_ns) for k in range(seq0, seq0 + n)]
        fields = {
            "position": r.position,
            "velocity": r.velocity,
            "torque": r.torque,
            "normal_force": r.normal_force,
            "damping_ref": r.damping_ref,
        }
        if self.truth:
            fields.update(
                true_velocity=r.true_velocity,
                true_torque=r.true_torque,
                true_damping=r.true_damping,
                saturated=r.saturated,
            )
        payloads = pub.encode_block(stamps, fields, seq0=seq0)
        if payloads is None:
            rig.rewind(seq0)
            return [rig.step()]
        return payloads

    def _publish_sample(self, pub: DevicePublisher, s: sim.RigSample, stamp: int) -> None:
        """One sample through :meth:`DevicePublisher.publish`, which names a bad value."""
        if self.truth:
            pub.publish(
                s.position,
                s.velocity,
                s.torque,
                s.normal_force,
                s.damping_ref,
                stamp,
                true_velocity=s.true_velocity,
                true_torque=s.true_torque,
                true_damping=s.true_damping,
                saturated=s.saturated,
            )
        else:
            pub.publish(s.position, s.velocity, s.torque, s.normal_force, s.damping_ref, stamp)

    # -- in-process use ----------------------------------------------------------------------------

    def _thread_name(self) -> str:
        return f"vdamp-sim-{self.device}"


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------

#: (profile, key) -> flag, for the profile keys whose plain name another flag already uses
_PROFILE_FLAG_RENAMES = {
    ("sine", "amplitude"): "--sine-amplitude",
    ("sine", "frequency"): "--sine-frequency",
    ("ramp", "duration"): "--ramp-duration",
}
_EXCITATION_FLAG_RENAMES = {"kind": "--excitation", "hold_duration": "--hold"}
_PROFILE_HELP = {
    "--value": "constant: the damping, N m s/rad (default 3)",
    "--a0": "eq31: D = a0 + a1 sin^2(f1 pi t) + a2 sin^2(f2 pi t); a0 in N m s/rad, default 1",
    "--a1": "eq31: amplitude of the f1 term, N m s/rad; default 1.4",
    "--f1": "eq31: frequency of the a1 term, Hz; default 0.05",
    "--a2": "eq31: amplitude of the f2 term, N m s/rad; default 1.7",
    "--f2": "eq31: frequency of the a2 term, Hz; default 0.1",
    "--values": "steps: dampings held in turn, N m s/rad, e.g. 2,4,3",
    "--period": "steps: seconds each value is held",
    "--mean": "sine: mean + amplitude sin(2 pi frequency t), N m s/rad",
    "--sine-amplitude": "sine: amplitude of the damping, N m s/rad",
    "--sine-frequency": "sine: frequency of the damping, Hz",
    "--start": "ramp: from start to end over the duration, then end; N m s/rad",
    "--end": "ramp: final damping, N m s/rad",
    "--ramp-duration": "ramp: seconds from start to end",
}
_EXCITATION_UNITS = {
    "amplitude": "rad, amplitude of the strokes (manual) or of the sine or chirp; ",
    "frequency": "Hz, frequency of the sine; ",
    "f_min": "Hz, lowest stroke frequency (manual) or start of the sweep (chirp); ",
    "f_max": "Hz, highest stroke frequency (manual) or end of the sweep (chirp); ",
    "sweep": "s, chirp: time to sweep from --f-min to --f-max; ",
    "v_max": "rad/s, peak stroke speed (manual); ",
    "pause_probability": "manual: probability of a 0.1-0.5 s pause after a stroke, 0 to 1; ",
    "offset": "rad, centre of the motion; ",
    "hold_duration": "s held still in every --hold-every (0: no holds); ",
    "hold_every": "s, period of the holds of --hold; ",
    "blend": "s of smooth transition (live changes, stops, restarts); ",
}


def _profile_flag(profile: str, key: str) -> str:
    return _PROFILE_FLAG_RENAMES.get((profile, key), "--" + key.replace("_", "-"))


def _dest(flag: str) -> str:
    return "ref_" + flag[2:].replace("-", "_")


def _profile_flags() -> dict[str, list[str]]:
    """flag -> profiles that take it."""
    out: dict[str, list[str]] = {}
    for name, cls in sim.PROFILES.items():
        for key in cls.keys:
            out.setdefault(_profile_flag(name, key), []).append(name)
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--device",
        default=wire.DEFAULT_DEVICE,
        help=f"device name D (default {wire.DEFAULT_DEVICE})",
    )
    parser.add_argument("--joints", type=int, default=1, help="number of joints J (default 1)")
    parser.add_argument("--rate", type=float, default=1000.0, help="sample rate, Hz (default 1000)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument(
        "--ideal", action="store_true", help="the ideal rig of eq. 23 (no noise, lag, stiction)"
    )
    parser.add_argument(
        "--no-truth", action="store_true", help="do not publish the ground truth with the samples"
    )
    parser.add_argument(
        "--model-error",
        default=None,
        metavar="E|NAME=E,...",
        help="the damping controller's friction model wrong by a relative E: on all of C_p, C_a, "
        "mu_p, mu_a (0.2 = +20 %%) or on those named (C_p=0.2,mu_a=-0.15); default exact",
    )
    parser.add_argument(
        "--closed-loop",
        action="store_true",
        help="closed-loop damping control: eq. 25 with the friction parameters identified "
        "online (docs/control.md); switched live on vdamp/D/sim/controller",
    )
    ref = parser.add_argument_group(
        "damping reference (changed live on vdamp/D/reference)",
        "e.g. --profile constant --value 3; --profile eq31; --profile steps --values 2,4,3 "
        "--period 5; --profile sine --mean 3 --sine-amplitude 1 --sine-frequency 0.1; "
        "--profile ramp --start 1 --end 5 --ramp-duration 30",
    )
    ref.add_argument(
        "--profile",
        choices=sorted(sim.PROFILES),
        default="constant",
        help="shape of the damping reference over time, with the flags below; default constant",
    )
    for flag, profiles in _profile_flags().items():
        if flag == "--values":
            ref.add_argument(flag, dest=_dest(flag), metavar="D1,D2,...", help=_PROFILE_HELP[flag])
        else:
            help_ = _PROFILE_HELP.get(flag, ", ".join(profiles))
            ref.add_argument(flag, dest=_dest(flag), type=float, metavar="X", help=help_)
    ref.add_argument("--joint", type=int, default=None, help="apply the profile to this joint only")
    exc = parser.add_argument_group(
        "excitation: the hand moving the link (changed live on vdamp/D/sim/excitation)",
        "e.g. --excitation manual --amplitude 0.6 --hold 2 --hold-every 10; "
        "--excitation sine --amplitude 0.5 --frequency 0.5",
    )
    defaults = sim.Excitation()
    for f in fields(sim.Excitation):
        flag = _EXCITATION_FLAG_RENAMES.get(f.name, "--" + f.name.replace("_", "-"))
        default = getattr(defaults, f.name)
        if f.name == "kind":
            exc.add_argument(
                flag,
                dest="exc_kind",
                choices=sim.KINDS,
                default=None,
                help=f"how the hand moves the link (the flags below); default {default}",
            )
        else:
            unit = _EXCITATION_UNITS.get(f.name, "")
            exc.add_argument(
                flag,
                dest="exc_" + f.name,
                type=float,
                default=None,
                metavar="X",
                help=f"{unit}default {default:g}",
            )
    safety = parser.add_argument_group(
        "safety envelope (docs/safety.md)",
        "what the device does with any reference, from anyone, at any rate",
    )
    lim = SIM_LIMITS
    safety.add_argument(
        "--damping-range",
        nargs=2,
        type=float,
        metavar=("LO", "HI"),
        default=list(lim.damping_range),
        help="dampings a reference may ask for, N m s/rad: a profile that leaves [LO, HI] "
        f"anywhere is refused whole (default {lim.damping_range[0]:g} {lim.damping_range[1]:g})",
    )
    safety.add_argument(
        "--max-slew",
        type=float,
        default=lim.max_slew,
        metavar="X",
        help="fastest change of the damping reference followed, N m s/rad per second (a step "
        f"becomes a ramp; inf: none; default {lim.max_slew:g})",
    )
    safety.add_argument(
        "--max-reference-rate",
        type=float,
        default=lim.max_reference_rate,
        metavar="HZ",
        help="references accepted per second from each sender (owner), the excess refused and "
        f"counted (inf: no limit; default {lim.max_reference_rate:g})",
    )
    safety.add_argument(
        "--max-lease",
        type=float,
        default=lim.max_lease,
        metavar="S",
        help=f"longest lease_s a reference may carry, s (default {lim.max_lease:g})",
    )
    safety.add_argument(
        "--require-lease",
        action="store_true",
        help="refuse references without lease_s (default: accept them; they hold until the next)",
    )
    parser.add_argument(
        "--log-level",
        default="info",
        choices=("debug", "info", "warning", "error"),
        help="least severe log messages shown, on stderr (default info)",
    )
    add_zenoh_arguments(parser)


def reference_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """The profile dict of the reference flags; :class:`CliError` names a bad flag."""
    profile = args.profile
    d: dict[str, Any] = {"profile": profile}
    for flag, profiles in _profile_flags().items():
        value = getattr(args, _dest(flag), None)
        if value is None:
            continue
        if profile not in profiles:
            raise CliError(
                f"{flag}: not a parameter of --profile {profile} (it is for {', '.join(profiles)})"
            )
        key = next(k for k in sim.PROFILES[profile].keys if _profile_flag(profile, k) == flag)
        if flag == "--values":
            try:
                value = [float(v) for v in str(value).split(",")]
            except ValueError:
                raise CliError(
                    f"--values {value!r}: expected numbers separated by commas"
                ) from None
        d[key] = value
    if profile == "constant" and "value" not in d:
        d["value"] = 3.0
    if args.joint is not None:
        if not 0 <= args.joint < args.joints:
            raise CliError(f"--joint {args.joint}: must be in [0, {args.joints - 1}]")
        d["joint"] = args.joint
    try:
        sim.profile_from_dict(d)
        wire.Reference.from_dict(d)  # and within the wire's bounds, like one from the wire
    except ValueError as exc:  # WireError included
        key, _, reason = str(exc).partition(":")
        key = key.split("[")[0]
        flag = _profile_flag(profile, key) if key in sim.PROFILES[profile].keys else "--profile"
        raise CliError(f"{flag}: {reason.strip() or exc}") from None
    return d


_LIMIT_FLAGS = {
    "damping_range": "--damping-range",
    "max_slew": "--max-slew",
    "max_reference_rate": "--max-reference-rate",
    "max_lease": "--max-lease",
}


def limits_from_args(args: argparse.Namespace, reference: Mapping[str, Any]) -> SafetyLimits:
    """The safety flags as :class:`SafetyLimits`, with the ``--profile`` within them;
    :class:`CliError` names a bad flag."""
    try:
        limits = SafetyLimits(
            tuple(args.damping_range),
            args.max_slew,
            args.max_reference_rate,
            args.max_lease,
            args.require_lease,
        )
    except ValueError as exc:
        key, _, reason = str(exc).partition(":")
        raise CliError(f"{_LIMIT_FLAGS.get(key, key)}: {reason.strip()}") from None
    try:
        limits.check_profile(sim.profile_from_dict(reference))
    except ValueError as exc:
        raise CliError(f"--profile: {str(exc).partition(':')[2].strip()}") from None
    return limits


def excitation_from_args(args: argparse.Namespace) -> sim.Excitation:
    d: dict[str, Any] = {}
    for f in fields(sim.Excitation):
        value = getattr(args, "exc_" + f.name, None)
        if value is not None:
            d[f.name] = value
    try:
        return sim.Excitation.from_dict(d)
    except ValueError as exc:
        key, _, reason = str(exc).partition(":")
        flag = _EXCITATION_FLAG_RENAMES.get(key, "--" + key.replace("_", "-"))
        for name in ("hold_duration", "hold_every", "blend"):  # the flags, not the fields
            reason = reason.replace(
                name, _EXCITATION_FLAG_RENAMES.get(name, "--" + name.replace("_", "-"))
            )
        raise CliError(f"{flag}: {reason.strip()}") from None


def run(args: argparse.Namespace) -> int:
    setup_logging(args.log_level)
    try:
        wire.check_device(args.device)
    except wire.WireError as exc:
        raise CliError(f"--device {args.device!r}: {str(exc).partition(':')[2].strip()}") from None
    if not 1 <= args.joints <= wire.MAX_JOINTS:
        raise CliError(f"--joints {args.joints}: must be in [1, {wire.MAX_JOINTS}]")
    if not (math.isfinite(args.rate) and 0 < args.rate <= 100_000):
        raise CliError(f"--rate {args.rate}: must be in (0, 100000] Hz")
    if args.seed < 0:
        raise CliError(f"--seed {args.seed}: must be >= 0")
    reference = reference_from_args(args)
    limits = limits_from_args(args, reference)
    excitation = excitation_from_args(args)
    params = sim.RigParams.ideal() if args.ideal else None
    if getattr(args, "model_error", None) is not None:
        from sim.control import parse_model_error

        try:
            changes = parse_model_error(args.model_error)
        except ValueError as exc:
            raise CliError(f"--model-error {args.model_error}: {exc}") from None
        params = (params or sim.RigParams()).replace(**changes)
    settle()
    stop = threading.Event()
    with open_session(args) as session, stop_on_signals(stop):
        service = SimService(
            session,
            args.device,
            args.joints,
            args.rate,
            args.seed,
            excitation,
            reference,
            params=params,
            truth=not args.no_truth,
            limits=limits,
            congestion_control=SIM_CONGESTION_CONTROL,
            closed_loop=True if getattr(args, "closed_loop", False) else None,
        )
        # The loop runs in a thread of its own, so that a stop never waits for a put (with
        # DROP none blocks; a put of BLOCK congestion control, in-process, can wait for a
        # subscriber that does not read up to Zenoh's wait_before_close, 5 s).
        service.start()
        while service.running and not stop.wait(0.05):
            pass
        service.stop(timeout=STOP_WAIT_S)
        if service.error is not None:
            raise service.error
    return 0
