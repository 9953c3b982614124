"""Faults ``vdamp dash`` must survive: a flood of large payloads (legal ones of nearly 1 MiB,
and larger ones), a stop during the flood. The dashboard runs as a subprocess connected to a
hub session of the test, which publishes what a broken or hostile publisher would."""

from __future__ import annotations

import os
import time
import urllib.request

import pytest
import zenoh

from tests.test_services_util import (
    TIMEOUT,
    Vdamp,
    assert_stopped_cleanly,
    flooding,
    hub,
    peak_rss_mb,
    wait_subscribed,
)
from vdamp_dash.zenoh_conf import free_tcp_endpoint

pytestmark = pytest.mark.slow


def _page(url: str) -> int:
    with urllib.request.urlopen(url, timeout=TIMEOUT) as r:
        r.read()
        return r.status


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="reads /proc (Linux)")
def test_a_flood_of_large_payloads_neither_fills_memory_nor_stops_the_page(tmp_path):
    # The feed's ring holds 8192 payloads whatever their size, and each ingest round copied up
    # to 32768 out of it: statuses of 900 kB (legal) grew the dashboard to 3 GB in 6 s here, and
    # at the stop the feed's subscriber was undeclared under the busy ingest thread, which died
    # with a traceback (RuntimeError: Already mutably borrowed) after 3 s.
    port = int(free_tcp_endpoint().rsplit(":", 1)[1])
    url = f"http://127.0.0.1:{port}/"
    with hub() as (h, ep):
        dash = Vdamp(ep, "dash", "--port", str(port), "--recordings", str(tmp_path))
        try:
            wait_subscribed(h, "vdamp/flt7/status")
            deadline = time.monotonic() + TIMEOUT
            while True:
                try:
                    assert _page(url) == 200
                    break
                except OSError:
                    assert time.monotonic() < deadline, dash.stderr()
                    time.sleep(0.2)
            legal = b'{"v":1,"pad":"' + b"x" * 900_000 + b'"}'
            too_large = b'{"v":1,"pad":"' + b"y" * 1_100_000 + b'"}'
            pub = h.declare_publisher(
                "vdamp/flt7/status", congestion_control=zenoh.CongestionControl.BLOCK
            )
            with flooding(lambda k: pub.put(too_large if k % 10 == 9 else legal)) as sent:
                time.sleep(2.0)
                assert _page(url) == 200  # still serving
                time.sleep(2.0)
                peak = peak_rss_mb(dash.pid)
                took = dash.terminate()  # while the flood goes on
            stderr = dash.stderr()
        finally:
            dash.terminate()
    print(f"sent {sent[0]} payloads of ~1 MB; peak RSS {peak:.0f} MB; stopped in {took:.2f} s")
    assert_stopped_cleanly("dash", dash.proc.returncode, stderr, took)
    assert peak < 1000, f"the dashboard's memory grew to {peak:.0f} MB"


def _junk_sample(stamp_ns: int) -> bytes:
    return b'{"v":1,"seq":0,"stamp_ns":%d,"position":[0],"velocity":[1],"torque":[1]}' % stamp_ns


def test_made_up_device_names_neither_fill_the_model_nor_lock_a_real_device_out():
    from vdamp_dash.dashboard.model import MAX_DEVICES, RATE_WINDOW_S, DashboardModel

    model = DashboardModel()
    t0 = 1000.0
    model.ingest([(f"vdamp/junk{i}/sample", _junk_sample(i + 1)) for i in range(3000)], now=t0)
    assert len(model.devices) == MAX_DEVICES
    assert model.rejected == 3000 - MAX_DEVICES
    assert model.last_error.startswith("vdamp/junk2999/sample: ignored: ")
    # a real device while the made-up ones are fresh: ignored too (nothing to forget yet) ...
    model.ingest([("vdamp/rig1/sample", _junk_sample(5))], now=t0 + 0.5)
    assert "rig1" not in model.devices
    # ... and taken once one of them has been silent for RATE_WINDOW_S
    model.ingest([("vdamp/rig1/sample", _junk_sample(6))], now=t0 + RATE_WINDOW_S + 0.1)
    assert "rig1" in model.devices and len(model.devices) == MAX_DEVICES
    # statuses of devices without samples are bounded as well
    status = b'{"v":1,"service":"sim","device":"s%d","stamp_ns":1,"pid":1,"rate_hz":0,"counts":{},"uptime_s":0}'
    model.ingest([(f"vdamp/s{i}/status", status % i) for i in range(3000)], now=t0 + 3)
    assert len(model.early_status) <= MAX_DEVICES
    assert len(model.device_names()) <= 2 * MAX_DEVICES


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="reads /proc (Linux)")
def test_a_flood_of_made_up_device_names_neither_fills_memory_nor_delays_the_stop(tmp_path):
    # Every device name heard got buffers of its own (and a place in the device menu): 3000
    # made-up names, one sample each, grew the dashboard to 2.2 GB, kept it at 93 % CPU, and
    # SIGTERM took 5.6 s.
    port = int(free_tcp_endpoint().rsplit(":", 1)[1])
    url = f"http://127.0.0.1:{port}/"
    with hub() as (h, ep):
        dash = Vdamp(ep, "dash", "--port", str(port), "--recordings", str(tmp_path))
        try:
            wait_subscribed(h, "vdamp/flt11/sample")
            time.sleep(1.0)
            for i in range(3000):
                h.put(f"vdamp/junk{i}/sample", _junk_sample(time.time_ns()))
                if i % 500 == 499:
                    time.sleep(0.05)
            time.sleep(4.0)
            assert _page(url) == 200
            peak = peak_rss_mb(dash.pid)
            took = dash.terminate()
            stderr = dash.stderr()
        finally:
            dash.terminate()
    print(f"peak RSS {peak:.0f} MB; stopped in {took:.2f} s")
    assert_stopped_cleanly("dash", dash.proc.returncode, stderr, took)
    assert peak < 1000, f"the dashboard's memory grew to {peak:.0f} MB"


def test_made_up_service_names_do_not_grow_a_devices_status_table():
    # A device's statuses were kept per service name, any string of 1 to 64 characters: 100,000
    # made-up names on one device grew its table (and the status panel the page rebuilds at
    # every refresh) without bound: 44 % CPU for the dashboard at rest afterwards.
    import json

    from vdamp_dash.dashboard.model import MAX_SERVICES, DashboardModel

    def status(service: str, stamp: int) -> bytes:
        return json.dumps(
            {
                "v": 1,
                "service": service,
                "device": "rig1",
                "stamp_ns": stamp,
                "pid": 1,
                "rate_hz": 0,
                "counts": {},
                "uptime_s": 0,
            }
        ).encode()

    model = DashboardModel()
    model.ingest([("vdamp/rig1/sample", _junk_sample(1))], now=0.0)
    model.ingest([("vdamp/rig1/status", status("estimator", 1))], now=0.5)
    model.ingest([("vdamp/rig1/status", status("sim", 1))], now=0.6)
    for k in range(100):
        batch = [("vdamp/rig1/status", status(f"junk{k}-{i}", 2)) for i in range(100)]
        model.ingest(batch, now=1.0 + k * 0.01)
        model.ingest([("vdamp/rig1/status", status("estimator", 3 + k))], now=1.0 + k * 0.01)
    table = model.status_of("rig1")
    assert len(table) <= MAX_SERVICES
    assert "estimator" in table  # heard from all along: kept
    # the same bound before the device's first sample
    model.ingest([("vdamp/new1/status", status(f"s{i}", 1)) for i in range(1000)], now=3.0)
    assert len(model.status_of("new1")) <= MAX_SERVICES


def test_a_field_name_that_is_not_valid_unicode_leaves_an_error_the_page_can_show():
    # One config naming a field "\ud800" (a lone surrogate once decoded) put the surrogate in
    # the model's last_error, which the page's status panel shows: viser could no longer encode
    # any message to the browser (UnicodeEncodeError in every websocket, the page dead).
    from vdamp_dash.dashboard.model import DashboardModel

    model = DashboardModel()
    model.ingest([("vdamp/rig1/estimator/config", b'{"\\ud800": 1}')], now=0.0)
    assert model.rejected == 1
    model.last_error.encode("utf-8")
    assert model.last_error.startswith("vdamp/rig1/estimator/config: \\ud800: ")


def test_a_stop_is_seen_between_the_pieces_of_a_long_ingest_round():
    # A round of the feed (up to BATCH_BYTES of payloads) went to the model in one call: 16 MiB
    # of samples of 256 joints took 0.35-1 s to decode, which a stop waited for (vdamp dash took
    # 1.4 s to stop during such a flood). Now the model gets them CHUNK_BYTES at a time, and the
    # feed's thread sees a stop in between.
    import numpy as np

    from vdamp_dash import wire
    from vdamp_dash.dashboard.feed import Feed
    from vdamp_dash.dashboard.model import DashboardModel
    from vdamp_dash.zenoh_conf import test_config

    J, n = 256, 4000
    payloads = [
        wire.Sample(
            seq=k,
            stamp_ns=1_700_000_000_000_000_000 + k * 1_000_000,
            position=np.zeros(J),
            velocity=np.full(J, 1.0),
            torque=np.full(J, 3.0),
        ).to_json()
        for k in range(n)
    ]
    with zenoh.open(test_config(listen=free_tcp_endpoint())) as session:
        model = DashboardModel()
        feed = Feed(session, model)  # subscribed, not started: the ring fills
        seen = []
        counter = session.declare_subscriber("vdamp/big1/sample", lambda s: seen.append(1))
        pub = session.declare_publisher(
            "vdamp/big1/sample", congestion_control=zenoh.CongestionControl.BLOCK
        )
        for p in payloads:
            pub.put(p)
        deadline = time.monotonic() + TIMEOUT
        while len(seen) < n:
            assert time.monotonic() < deadline, f"{len(seen)} of {n} samples arrived"
            time.sleep(0.01)
        counter.undeclare()
        feed.start()  # one round takes them all
        while True:
            with model.lock:
                dev = model.devices.get("big1")
                got = 0 if dev is None else dev.counts["samples"]
            if got:
                break
            assert time.monotonic() < deadline, "nothing ingested"
            time.sleep(0.001)
        feed.close()
        with model.lock:
            kept = model.devices["big1"].counts["samples"]
    print(f"{feed.received} taken in the round, {kept} ingested when the stop came")
    assert feed.received == n
    assert kept < n
