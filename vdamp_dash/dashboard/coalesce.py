"""Coalescing a control's changes into the sends they ask for (sans-IO: the caller gives the clock).

viser reports a slider's number box at every keystroke: typing ``50`` reports 5, then 50 (which
a 0-10 slider makes 10), and a slider drag reports every position the thumb passes. Sending
each of them would put the partial values on the wire. :class:`Coalescer` instead says when a
control's change is *due*: once the control has been still for ``quiet`` seconds (a number
typed with keystrokes less than ``quiet`` apart is sent once, finished), or ``max_wait``
seconds after the first change not sent yet (a long drag is still followed while it lasts).
What is sent is the control's value at that time: the latest one.

This is a trailing debounce with a maximum wait (lodash's ``debounce(fn, quiet, {maxWait})``).
"""

from __future__ import annotations

import math
from collections.abc import Hashable

#: a control still for this long (s) has its change sent
QUIET_S = 0.4
#: a change is sent at the latest this long (s) after the first one not sent yet
MAX_WAIT_S = 1.0


class Coalescer:
    """When the pending change of each key (a control, or what it sends) is due.

    Not thread-safe: the caller holds a lock.

    Parameters
    ----------
    quiet : float
        Seconds without a change after which a key's change is due (> 0).
    max_wait : float
        Seconds after a key's first pending change at which it is due however busy (>= quiet).
    """

    def __init__(self, quiet: float = QUIET_S, max_wait: float = MAX_WAIT_S) -> None:
        if not (math.isfinite(quiet) and quiet > 0):
            raise ValueError(f"quiet: must be a finite number > 0, got {quiet}")
        if not (math.isfinite(max_wait) and max_wait >= quiet):
            raise ValueError(
                f"max_wait: must be a finite number >= quiet ({quiet}), got {max_wait}"
            )
        self.quiet, self.max_wait = float(quiet), float(max_wait)
        #: key -> (time of its first pending change, time of its last one)
        self._pending: dict[Hashable, tuple[float, float]] = {}

    def change(self, key: Hashable, now: float) -> None:
        """Record a change of ``key`` at ``now``."""
        first, _ = self._pending.get(key, (now, now))
        self._pending[key] = (first, now)

    def cancel(self, key: Hashable) -> None:
        """Forget ``key``'s pending change (it was sent another way)."""
        self._pending.pop(key, None)

    def pending(self) -> list[Hashable]:
        return list(self._pending)

    def _due_at(self, key: Hashable) -> float:
        first, last = self._pending[key]
        return min(last + self.quiet, first + self.max_wait)

    def next_due(self) -> float | None:
        """The earliest time a pending change is due (None: nothing pending)."""
        return min((self._due_at(k) for k in self._pending), default=None)

    def due(self, now: float) -> list[Hashable]:
        """The keys whose change is due at ``now``, in the order they were first changed; they
        are no longer pending."""
        keys = [k for k in self._pending if self._due_at(k) <= now]
        for k in keys:
            del self._pending[k]
        return keys
