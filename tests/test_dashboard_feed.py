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


def test_a_round_that_gives_the_model_something_sets_fresh_and_an_empty_one_does_not():
    """Feed.fresh tells the dashboard's refresh thread that the model changed (it refreshes the
    charts then); rounds that find nothing leave it clear."""
    with zenoh.open(test_config(listen=free_tcp_endpoint())) as session:
        model = DashboardModel()
        with Feed(session, model) as feed:
            time.sleep(5 * feed.period_s)  # rounds with nothing on the wire
            assert not feed.fresh.is_set()
            pub = session.declare_publisher(wire.sample_key("rig1"))
            pub.put(b'{"v":1,"seq":0,"stamp_ns":1,"position":[0],"velocity":[0],"torque":[0]}')
            assert feed.fresh.wait(10), "no round said it gave the model a sample"
            assert model.device_names() == ["rig1"]
            feed.fresh.clear()
            time.sleep(5 * feed.period_s)
            assert not feed.fresh.is_set()


def test_an_ingest_period_beyond_the_longest_is_refused():
    with zenoh.open(test_config(listen=free_tcp_endpoint())) as session:
        for bad in (0.0, -1.0, 0.5):
            try:
                Feed(session, DashboardModel(), period_s=bad)
            except ValueError as e:
                assert f"period_s {bad}" in str(e)
            else:
                raise AssertionError(f"period_s={bad} was taken")
