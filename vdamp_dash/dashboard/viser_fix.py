"""A fix for a thread race in viser's message buffer, installed before the dashboard's server.

viser's ``AsyncMessageBuffer.push`` (viser 1.1) wakes the tabs' senders with
``message_event.set()``, an ``asyncio.Event``, called directly on the thread that pushes: for
this dashboard the refresh thread, the scene thread and viser's own callback threads. It then
calls it again through ``loop.call_soon_threadsafe``, which is the safe way. The direct call is
not safe: ``asyncio.Event.set`` walks the event's waiters while the event loop's thread adds and
removes them (every tab's sender waits on the same event of the broadcast buffer). Seen once in a
long session with two tabs open::

    RuntimeError: deque mutated during iteration      (asyncio/locks.py, Event.set)

raised into the dashboard's refresh, which lost that refresh. Worse, ``set`` marks the event set
before it walks the waiters, so a waiter that the error skipped stays parked while every later
``set`` is a no-op: that tab's sender waits until another sender happens to clear the event (in
the same session a control change once took 16 s to reach the wire, which this would explain;
not reproduced).

:func:`install` makes every buffer viser creates from then on (the server's broadcast buffer,
each tab's own) use a :class:`LoopEvent`, whose ``set`` called from another thread is handed to
the event loop, where asyncio expects it. Nothing in viser reads the event on the pushing thread,
so only the wake-up's thread changes. If viser's layout is not the one this fix knows, nothing is
changed (and a debug line says so).
"""

from __future__ import annotations

import asyncio
import logging
from typing import Any

log = logging.getLogger("vdamp.dash")


class LoopEvent(asyncio.Event):
    """An ``asyncio.Event`` of the event loop ``loop`` whose :meth:`set` may be called from any
    thread: on another thread than the loop's, it is scheduled on the loop
    (``call_soon_threadsafe``) instead of walking the waiters there."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        super().__init__()
        self._home = loop

    def set(self) -> None:
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is self._home:
            super().set()
            return
        try:
            self._home.call_soon_threadsafe(super().set)
        except RuntimeError:  # the loop is closed: nobody is left to wake
            pass


_installed = False


def install() -> bool:
    """Make viser's message buffers use :class:`LoopEvent` (once per process); whether it is
    in place."""
    global _installed
    if _installed:
        return True
    try:
        from viser.infra import _infra
        from viser.infra._async_message_buffer import AsyncMessageBuffer
    except ImportError:
        log.debug("viser's message buffer not found: the thread-race fix is not installed")
        return False
    fields = getattr(AsyncMessageBuffer, "__dataclass_fields__", {})
    if getattr(_infra, "AsyncMessageBuffer", None) is not AsyncMessageBuffer or not {
        "event_loop",
        "message_event",
    } <= set(fields):
        log.debug(
            "viser's message buffer is not the one known: the thread-race fix is not installed"
        )
        return False

    class _Buffer(AsyncMessageBuffer):  # type: ignore[misc, valid-type]
        __doc__ = f"viser's AsyncMessageBuffer, its message_event a LoopEvent ({__name__})."

        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self.message_event = LoopEvent(self.event_loop)

    _infra.AsyncMessageBuffer = _Buffer
    _installed = True
    return True
