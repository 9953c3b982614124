"""The dashboard's subscriber thread (dashboard.feed.Feed) on a real Zenoh session."""

from __future__ import annotations

import threading
import time

import zenoh

from tests.conftest import wait_until
from vdamp_dash import wire
from vdamp_dash.dashboard.feed import Feed
from vdamp_dash.dashboard.model import DashboardModel
from vdamp_dash.zenoh_conf import free_tcp_endpoint, test_config


def test_the_ingest_thread_ends_quietly_when_its_subscriber_goes_away(monkeypatch):
    """At a stop under load the subscriber can be undeclared (or the session closed) while the
    thread still polls it: zenoh then raises 'The ringbuffer has been deleted'. The thread
    ends without a traceback."""
    raised: list[BaseException] = []
    monkeypatch.setattr(threading, "excepthook", lambda args: raised.append(args.exc_value))
    with zenoh.open(test_config(listen=free_tcp_endpoint())) as session:
        model = DashboardModel()
        feed = Feed(session, model).start()
        pub = session.declare_publisher(wire.sample_key("rig1"))
        pub.put(b'{"v":1,"seq":0,"stamp_ns":1,"position":[0],"velocity":[0],"torque":[0]}')
        wait_until(lambda: feed.received >= 1, timeout=10, what="the sample taken in")
        feed._sub.undeclare()  # gone under the running thread
        wait_until(lambda: not feed._thread.is_alive(), timeout=10, what="the thread ended")
        time.sleep(0.1)
        feed.close()
    assert raised == []
