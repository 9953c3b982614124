"""Faults ``vdamp record`` must survive: floods of large payloads, signals during a flood.

The recorder runs as a ``vdamp record`` subprocess connected to a hub session of the test, which
publishes what a broken or hostile publisher would."""

from __future__ import annotations

import os
import signal
import time

import pytest
import zenoh

from tests.test_services_util import (
    STOP_BOUND,
    Vdamp,
    flooding,
    hub,
    peak_rss_mb,
    wait_subscribed,
)
from vdamp_dash import mcap_io

pytestmark = pytest.mark.slow


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="reads /proc (Linux)")
def test_a_flood_of_large_payloads_neither_fills_memory_nor_delays_the_stop(tmp_path):
    # Payloads of 1 MiB (the wire's limit; the recorder keeps bad ones too) published as fast
    # as Zenoh takes them: the writer (zstd, fsync) falls behind. The queue held up to 200,000
    # messages whatever their size: 1.4 GB after 3 s here, and SIGTERM then waited 5 s for the
    # writer to drain it.
    out = tmp_path / "flood.mcap"
    with hub() as (h, ep):
        rec = Vdamp(ep, "record", "-o", str(out), "--quiet", "--state-timeout", "0")
        try:
            wait_subscribed(h, "vdamp/flt4/sample")
            assert out.exists()
            time.sleep(0.5)
            payload = os.urandom(1 << 19).hex().encode()  # 1 MiB (hex: compressible as JSON is)
            pub = h.declare_publisher(
                "vdamp/flt4/sample", congestion_control=zenoh.CongestionControl.BLOCK
            )
            with flooding(lambda k: pub.put(payload)) as sent:
                time.sleep(3.0)
                peak = peak_rss_mb(rec.pid)
                took = rec.terminate()  # while the flood goes on
            stderr = rec.stderr()
        finally:
            rec.terminate(signal.SIGKILL)
    print(f"sent {sent[0]} payloads of 1 MiB; peak RSS {peak:.0f} MB; stopped in {took:.2f} s")
    print(stderr)
    assert rec.proc.returncode == 0, stderr
    assert took < STOP_BOUND, f"vdamp record took {took:.2f} s to stop"
    assert peak < 600, f"the recorder's memory grew to {peak:.0f} MB"
    with mcap_io.open_recording(out) as back:
        assert back.problem is None, back.problem  # finished properly: summary written
        assert back.counts.get("vdamp/flt4/sample", 0) > 0
    assert "dropped" in stderr
