"""The replay player: :class:`ReplayController` republishes a recording on Zenoh.

A replay publishes every recorded message on its key expression (the MCAP topic), payload bytes
unchanged and in the recorded order, encoding ``application/json``, with the recorded timing
(``log_time`` deltas divided by the speed; speed 0 is as fast as possible). The dashboard then
shows it as it would a live session. It publishes only keys under ``vdamp/**``, and no control
messages (references, estimator configs, the simulator's excitation and controller mode:
:data:`CONTROL_SUFFIXES`) unless asked (``--with-control``), so that a recording never drives a
live device.

Re-estimation: the controller can also run the estimator on the replayed samples
(:class:`vdamp_dash.recording.reestimate.Reestimator`) and publish its estimates on
``vdamp/D/reestimate`` (same payload as ``vdamp/D/estimate``), so the dashboard can draw them
beside the recorded ones. With the recorded parameters, state and configs it reproduces the
recorded estimates; with other parameters it shows what they would have given.

Seeking in a replay with re-estimation continues the recursion from a checkpoint taken while
playing (every :data:`CHECKPOINT_EVERY` chunks) and runs it, without publishing, up to the new
position, so the re-estimates after a seek are the same as without it.
"""

from __future__ import annotations

import contextlib
import json
import os
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from estimator import EstimatorParams
from vdamp_dash import wire
from vdamp_dash.recording.format import (
    ChannelInfo,
    ChunkInfo,
    RecordedMessage,
    topic_kind,
)
from vdamp_dash.recording.reader import Recording, open_recording
from vdamp_dash.recording.reestimate import Reestimator, gc_paused
from vdamp_dash.recording.session import recorded_params

#: key of the re-estimates of device D: ``vdamp/D/reestimate``
REESTIMATE_SUFFIX = wire.REESTIMATE_SUFFIX
#: a checkpoint of the re-estimation every this many chunks (0.5 s each): seeks replay <= 10 s
CHECKPOINT_EVERY = 20


def reestimate_key(device: str) -> str:
    """``vdamp/<device>/reestimate``: where a replay publishes its re-estimates."""
    return wire.reestimate_key(device)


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
    channel: ChannelInfo, remap: Mapping[str, str], with_control: bool = False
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
        self._rec: Recording | None = None
        self._old: list[Recording] = []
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
    def recording(self) -> Recording | None:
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
    def load(self, path: str | os.PathLike[str]) -> Recording:
        """Open a recording (paused at its start); returns it.

        Raises
        ------
        ValueError
            (:class:`vdamp_dash.recording.format.RecordingError`) if it cannot be read.
        """
        rec = open_recording(path)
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
            device, kind = topic_kind(topic)
            if topic.endswith("/" + REESTIMATE_SUFFIX):
                kind = "reestimate"
            ok = (self._kinds is None or kind in self._kinds) and (
                self._devices is None or device in self._devices
            )
            cache[topic] = ok
        return ok

    def _new_reestimator(self, rec: Recording) -> Reestimator | None:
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
        self, rec: Recording, chunks: list[ChunkInfo], c: int, gen: int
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

    def _play_from(self, rec: Recording, gen: int, start_rel: int) -> None:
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
        rec: Recording,
        chunk: ChunkInfo,
        reest: Reestimator | None,
        wanted: dict[str, bool],
        target: int | None,
    ) -> tuple[list[RecordedMessage], dict[int, list[tuple[str, bytes]]]]:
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
        rec: Recording,
        msgs: list[RecordedMessage],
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
