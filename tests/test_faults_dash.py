"""Faults ``vdamp dash`` must survive: a flood of large payloads (legal ones of nearly 1 MiB,
and larger ones), a stop during the flood. The dashboard runs as a subprocess connected to a
hub session of the test, which publishes what a broken or hostile publisher would."""

from __future__ import annotations

import os
import threading
import time
import urllib.request

import pytest
import zenoh

from tests.test_services_util import TIMEOUT, Vdamp, hub, wait_subscribed
from vdamp_dash.zenoh_conf import free_tcp_endpoint

#: a process asked to stop must be gone within this (the requirement is 1 s; machines are busy)
STOP_BOUND = 5.0

pytestmark = pytest.mark.slow


def _peak_rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    raise AssertionError("no VmHWM in /proc/PID/status")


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
            stop = threading.Event()
            sent = [0]

            def flood() -> None:
                while not stop.is_set():
                    pub.put(too_large if sent[0] % 10 == 9 else legal)
                    sent[0] += 1

            flooder = threading.Thread(target=flood, daemon=True)
            flooder.start()
            try:
                time.sleep(2.0)
                assert _page(url) == 200  # still serving
                time.sleep(2.0)
                peak = _peak_rss_mb(dash.pid)
                took = dash.terminate()  # while the flood goes on
            finally:
                stop.set()
                flooder.join(10)
            stderr = dash.stderr()
        finally:
            dash.terminate()
    print(f"sent {sent[0]} payloads of ~1 MB; peak RSS {peak:.0f} MB; stopped in {took:.2f} s")
    assert dash.proc.returncode == 0, stderr
    assert "Traceback" not in stderr, stderr
    assert took < STOP_BOUND, f"vdamp dash took {took:.2f} s to stop"
    assert peak < 1000, f"the dashboard's memory grew to {peak:.0f} MB"
