"""The dashboard's two ends on Zenoh: what it hears (:class:`Feed`), what it says (:class:`Outbox`).

:class:`Feed` subscribes to ``vdamp/**`` with a bounded :class:`zenoh.handlers.RingChannel`
(zenoh fills it from its own threads without running any Python; when the dashboard falls
behind, the oldest payloads are dropped, never the session's), and one ingest thread drains it
every :data:`INGEST_PERIOD_S` at most (batches amortise numpy's per-call cost), decoding with
:mod:`vdamp_dash.dashboard.decode` (the wire module's rules, batched) into the
:class:`~vdamp_dash.dashboard.model.DashboardModel`. After each round that gave the model
something it sets :attr:`Feed.fresh`: the dashboard's refresh thread draws the charts then, so
the two threads keep one clock between them (two clocks of about the same rate would beat:
some refreshes would find nothing new and the next one twice as much).

:class:`Outbox` publishes what the controls ask for. GUI callbacks put already-encoded
payloads in a latest-value slot per key expression; one sender thread publishes them, so a
slider dragged across its range sends a handful of messages, the last one being where it
stopped.
"""

from __future__ import annotations

import threading
import time

import zenoh

from vdamp_dash import wire
from vdamp_dash.dashboard.model import DashboardModel

#: payloads the ring channel holds (4 s of one 1 kHz device's samples and estimates)
RING_CAPACITY = 8192
#: the ingest thread's longest period, s (the dashboard asks for a shorter one when it refreshes
#: its charts more often)
INGEST_PERIOD_S = 0.04
#: payload bytes one ingest round decodes at most: the ring holds a number of payloads, not of
#: bytes, so a flood of large ones (1 MiB is a legal payload) would otherwise fill memory with
#: thousands of them; beyond this, the round's further payloads are taken off the ring and
#: dropped (:attr:`Feed.dropped`) without being copied
BATCH_BYTES = 16 << 20
#: payload bytes given to the model at a time (a stop is seen in between)
CHUNK_BYTES = 1 << 20
#: the least time between two messages on one key expression, s
SEND_PERIOD_S = 0.04


class Feed:
    """Subscribe to ``vdamp/**`` and keep ``model`` filled, from a thread of its own.

    Parameters
    ----------
    session : zenoh.Session
        An open session (the caller closes it after :meth:`close`).
    model : DashboardModel
        Where decoded messages go.
    key_expr : str
        What to subscribe to.
    period_s : float
        The time from one ingest round to the next, s: :data:`INGEST_PERIOD_S` at most.
    """

    def __init__(
        self,
        session: zenoh.Session,
        model: DashboardModel,
        key_expr: str = wire.ALL,
        capacity: int = RING_CAPACITY,
        period_s: float = INGEST_PERIOD_S,
    ) -> None:
        if not 0.0 < period_s <= INGEST_PERIOD_S:
            raise ValueError(f"period_s {period_s}: must be in (0, {INGEST_PERIOD_S:.4f}] s")
        self.model = model
        self.period_s = float(period_s)
        self._sub = session.declare_subscriber(key_expr, zenoh.handlers.RingChannel(capacity))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="vdamp-dash-ingest", daemon=True)
        #: payloads taken from the channel
        self.received = 0
        #: payloads dropped because an ingest round had taken :data:`BATCH_BYTES` already
        self.dropped = 0
        #: set after each round that gave the model something (whoever waits on it clears it)
        self.fresh = threading.Event()

    def start(self) -> Feed:
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        try:
            self._sub.undeclare()
        except zenoh.ZError:
            pass

    def __enter__(self) -> Feed:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _run(self) -> None:
        sub = self._sub
        limit = wire.MAX_PAYLOAD_BYTES
        stop = self._stop
        while not stop.is_set():
            t0 = time.monotonic()
            batch: list[tuple[str, bytes]] = []
            too_large: list[str] = []
            size = dropped = 0
            for _ in range(4 * RING_CAPACITY):
                try:
                    sample = sub.try_recv()
                except (zenoh.ZError, RuntimeError):  # the subscriber (or its session) closed
                    return  # under us (RuntimeError: "Already mutably borrowed"): stopping
                if sample is None:
                    break
                payload = sample.payload
                n = len(payload)  # (before copying it out of Zenoh)
                if n > limit:  # rejected by the wire anyway: never copied
                    too_large.append(
                        f"{sample.key_expr}: payload: {n} bytes, more than the limit of {limit}"
                    )
                elif size + n > BATCH_BYTES:
                    dropped += 1
                else:
                    size += n
                    batch.append((str(sample.key_expr), payload.to_bytes()))
            self.dropped += dropped
            if (batch or too_large) and not stop.is_set():
                self.received += len(batch) + len(too_large)
                # in pieces of about CHUNK_BYTES, seeing a stop in between (a round of large
                # payloads takes a while to decode); the model is read each time: the dashboard
                # may swap models
                start = used = 0
                for i, (_, data) in enumerate(batch):
                    used += len(data)
                    if used >= CHUNK_BYTES:
                        self.model.ingest(batch[start : i + 1], rejected=too_large)
                        start, used, too_large = i + 1, 0, []
                        if stop.is_set():
                            return
                if start < len(batch) or too_large:
                    self.model.ingest(batch[start:], rejected=too_large)
                self.fresh.set()
            stop.wait(max(0.0, self.period_s - (time.monotonic() - t0)))


class Outbox:
    """Publish the latest payload asked for in each slot, from a thread of its own.

    A slot is a key expression by default: a newer reference replaces one not sent yet. Messages
    that are not replacements of each other (configs of different estimator parameters) go in
    slots of their own, so none of them is lost.

    Parameters
    ----------
    session : zenoh.Session
        An open session.
    """

    def __init__(self, session: zenoh.Session) -> None:
        self._session = session
        self._pending: dict[object, tuple[str, bytes]] = {}
        self._cond = threading.Condition()
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="vdamp-dash-send", daemon=True)
        #: messages published, per key expression
        self.sent: dict[str, int] = {}

    def start(self) -> Outbox:
        self._thread.start()
        return self

    def put(self, key_expr: str, payload: bytes, slot: object = None) -> None:
        """Publish ``payload`` on ``key_expr`` soon, replacing one not sent yet in ``slot``
        (default: the key expression)."""
        with self._cond:
            self._pending[key_expr if slot is None else slot] = (key_expr, payload)
            self._cond.notify()

    def flush(self, timeout: float = 2.0) -> bool:
        """Wait until everything put has been published; False on timeout."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._pending and time.monotonic() < deadline:
                self._cond.wait(0.01)
            return not self._pending

    def close(self) -> None:
        self.flush(timeout=1.0)
        with self._cond:
            self._stop = True
            self._cond.notify()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._pending and not self._stop:
                    self._cond.wait()
                if self._stop and not self._pending:
                    return
                items = list(self._pending.items())
            for slot, item in items:
                key_expr, payload = item
                try:
                    self._session.put(key_expr, payload, encoding=zenoh.Encoding.APPLICATION_JSON)
                except zenoh.ZError:
                    continue
                finally:
                    with self._cond:
                        if self._pending.get(slot) is item:
                            del self._pending[slot]
                        self._cond.notify_all()
                self.sent[key_expr] = self.sent.get(key_expr, 0) + 1
            time.sleep(SEND_PERIOD_S)
