"""The fix for viser's message-buffer thread race (vdamp_dash.dashboard.viser_fix): a wake-up
set from another thread is done on the event loop's thread, on a real viser server too."""

from __future__ import annotations

import asyncio
import threading

import viser

from vdamp_dash.dashboard import viser_fix
from vdamp_dash.live.zenoh_conf import free_tcp_port


def _loop_in_a_thread() -> tuple[asyncio.AbstractEventLoop, threading.Thread]:
    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, daemon=True)
    thread.start()
    return loop, thread


def test_set_from_another_thread_is_done_by_the_loop_and_wakes_the_waiter():
    loop, thread = _loop_in_a_thread()
    try:
        event = viser_fix.LoopEvent(loop)
        woke_on: list[int] = []

        async def waiter() -> None:
            await event.wait()
            woke_on.append(threading.get_ident())

        waiting = asyncio.run_coroutine_threadsafe(waiter(), loop)
        hold, holding = threading.Event(), threading.Event()
        loop.call_soon_threadsafe(lambda: (holding.set(), hold.wait(10)))
        assert holding.wait(10)  # the loop's thread is busy: nothing of the loop runs now
        event.set()  # from this thread, which is not the loop's
        # a plain asyncio.Event would be set here, its waiters walked on this thread
        assert not event.is_set()
        hold.set()
        waiting.result(10)
        assert event.is_set() and woke_on == [thread.ident]
    finally:
        loop.call_soon_threadsafe(loop.stop)
        thread.join(10)
        loop.close()


def test_set_on_the_loops_own_thread_is_immediate():
    loop, thread = _loop_in_a_thread()
    try:
        event = viser_fix.LoopEvent(loop)

        async def set_and_look() -> bool:
            event.set()
            return event.is_set()

        assert asyncio.run_coroutine_threadsafe(set_and_look(), loop).result(10)
    finally:
        loop.call_soon_threadsafe(loop.stop)
        thread.join(10)
        loop.close()


def test_a_closed_loop_is_no_error():
    loop = asyncio.new_event_loop()
    loop.close()
    viser_fix.LoopEvent(loop).set()


def test_a_server_made_after_install_wakes_its_tabs_with_loop_events():
    assert viser_fix.install() and viser_fix.install()  # once, and again is harmless
    server = viser.ViserServer(host="127.0.0.1", port=free_tcp_port(), verbose=False)
    try:
        buffer = server._websock_server._broadcast_buffer
        assert isinstance(buffer.message_event, viser_fix.LoopEvent)
        # and a push from this thread, as the dashboard's threads do, still reaches the buffer
        before = buffer.message_counter
        server.gui.add_markdown("pushed from a thread that is not the loop's")
        assert buffer.message_counter > before
    finally:
        server.stop()
