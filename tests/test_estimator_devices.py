"""The estimator's table of devices under fake ones (vdamp_dash.estimator_service): a flood of
fake devices that send valid samples (so each is estimated) does not lock a real device out,
nor push out a real device that is sending; a payload over the wire's limit is refused by its
size. Real Zenoh on 127.0.0.1, multicast off."""

from __future__ import annotations

import time

import zenoh

from tests.conftest import wait_until
from tests.test_services_inprocess import _sample
from tests.test_services_util import TIMEOUT, Watch, hub, peer
from vdamp_dash import wire
from vdamp_dash.estimator_service import EVICT_SILENT_S, MAX_DEVICES, EstimatorService

BLOCK = zenoh.CongestionControl.BLOCK


def test_fake_devices_with_valid_samples_do_not_lock_a_real_one_out(caplog):
    with hub() as (h, ep), peer(ep) as s:
        est = EstimatorService(s, status_period=0.2)
        real = Watch(h, "vdamp/realdev/estimate")
        with caplog.at_level("WARNING", logger="vdamp.estimator"), est:
            time.sleep(0.5)
            for i in range(MAX_DEVICES + 50):  # every one estimated: none is "idle"
                h.put(wire.sample_key(f"fake{i}"), _sample(0))

            def full() -> bool:
                devices = list(est.devices.values())
                return len(devices) == MAX_DEVICES and all(d.last_seq is not None for d in devices)

            wait_until(full, TIMEOUT, what="a full table of estimated devices")
            # the real device comes: once the fakes have been silent, it takes one's place
            k = 0
            deadline = time.monotonic() + TIMEOUT
            while "realdev" not in est.devices and time.monotonic() < deadline:
                h.put(wire.sample_key("realdev"), _sample(k))
                k += 1
                time.sleep(0.01)
            real.wait_for(lambda m: m.seq >= 0, what="the real device's first estimate")
            mine = est.devices["realdev"]
            assert len(est.devices) == MAX_DEVICES
            # a second flood while it sends: it is never the one forgotten
            for i in range(MAX_DEVICES + 50):
                h.put(wire.sample_key(f"fresh{i}"), _sample(0))
                if i % 10 == 0:
                    h.put(wire.sample_key("realdev"), _sample(k))
                    k += 1
            last = k - 1
            h.put(wire.sample_key("realdev"), _sample(k))
            real.wait_for(lambda m: m.seq == k, what="the real device's estimates on")
            assert est.devices.get("realdev") is mine  # the same estimator, never forgotten
            assert mine.counts["restarts"] == 0 and last < k
        assert est.error is None
        assert "the least recently seen, silent for" in caplog.text
        assert EVICT_SILENT_S <= 2.0


def test_a_payload_over_the_limit_is_refused_before_it_is_copied(caplog):
    with hub() as (h, ep), peer(ep) as s:
        est = EstimatorService(s, status_period=0.2)
        real = Watch(h, "vdamp/big/estimate")
        with caplog.at_level("WARNING", logger="vdamp.estimator"), est:
            time.sleep(0.5)
            h.put(wire.sample_key("big"), _sample(0))
            real.wait_for(lambda m: m.seq == 0, what="the first estimate")
            # BLOCK: a put's default (DROP) may drop a megabyte's fragments on a loaded machine
            h.put(
                wire.sample_key("big"),
                b" " * (wire.MAX_PAYLOAD_BYTES + 1),
                congestion_control=BLOCK,
            )
            h.put(wire.sample_key("big"), _sample(1), congestion_control=BLOCK)
            real.wait_for(lambda m: m.seq == 1, what="the estimate after it")
            dev = est.devices["big"]
            # received and rejected, like any other rejected sample (not copied, not decoded)
            assert dev.counts["rejected"] == 1 and dev.counts["received"] == 3
            assert f"{wire.MAX_PAYLOAD_BYTES + 1:,} bytes, more than the limit" in (
                dev.last_error or ""
            )
        assert "vdamp/big/sample: a payload of" in caplog.text
