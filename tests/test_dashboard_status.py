"""The status table ages out silent sources: the received rate (``DeviceData.rate_hz``) and the
services' statuses (``ServiceStatus.stale``), at clock times the tests give (sans-IO)."""

from __future__ import annotations

import pytest

from tests.test_dashboard_model import T0, _sample, _samples
from vdamp_dash import wire
from vdamp_dash.dashboard.app import _status_md
from vdamp_dash.dashboard.model import (
    RATE_WINDOW_S,
    STATUS_STALE_S,
    DeviceData,
    ServiceStatus,
)


def _receive(dev: DeviceData, start: float, seconds: float, k0: int = 0) -> float:
    """1003 samples a second, in batches of 40 ms (ingest rounds 40 ms apart); the last time."""
    batches = round(seconds / 0.04)
    per = 1003 * 0.04
    k = k0
    for i in range(batches):
        n = round((i + 1) * per) - round(i * per)
        dev.add_samples(_samples([_sample(j, 0.0) for j in range(k, k + n)]), start + i * 0.04, T0)
        k += n
    return start + (batches - 1) * 0.04


def test_the_rate_of_a_device_that_stopped_goes_to_zero_after_the_window():
    dev = DeviceData("sim", 1)
    last = _receive(dev, 100.0, 3.0)
    assert dev.rate_hz(last) == pytest.approx(1003, rel=0.01)
    assert dev.rate_hz(last + 0.5 * RATE_WINDOW_S) == pytest.approx(1003, rel=0.01)
    assert dev.rate_hz(last + RATE_WINDOW_S + 0.01) == 0.0
    assert dev.rate_hz(last + 15.0) == 0.0  # the walkthrough: "sim 1003 Hz" 15 s after
    again = _receive(dev, last + 15.0, 3.0, k0=dev.counts["samples"])  # it comes back
    assert dev.rate_hz(again) == pytest.approx(1003, rel=0.01)


def _status(rate: float = 1003.0) -> wire.Status:
    return wire.Status("sim", "rig1", T0, 1, rate, {"dropped": 2}, 1.0, latency_ms={"p50": 0.4})


def test_a_status_is_stale_a_few_seconds_after_the_last_one():
    entry = ServiceStatus(_status(), received=50.0)
    assert not entry.stale(50.0) and not entry.stale(50.0 + STATUS_STALE_S)
    assert entry.stale(50.0 + STATUS_STALE_S + 0.01)
    assert entry.age(65.0) == pytest.approx(15.0)


def _rows(text: str) -> dict[str, list[str]]:
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if line.startswith("| ") and cells[0] not in ("from",):
            rows[cells[0]] = cells[1:]
    return rows


def test_the_status_table_says_silent_instead_of_the_last_figures():
    dev = DeviceData("rig1", 1)
    last = _receive(dev, 100.0, 3.0)
    statuses = {"sim": ServiceStatus(_status(), received=last)}

    def table(now: float) -> dict[str, list[str]]:
        info = {
            "rate": dev.rate_hz(now),
            "latency": 1.5,
            "counts": dict(dev.counts),
            "sample_age": now - dev.last_sample_at,
        }
        return _rows(_status_md(info, statuses, 0, None, now))

    live = table(last + 0.1)
    assert live["dashboard"][:2] == ["1003", "1.5"]
    assert live["sim"][:2] == ["1003", "0.40/–"]
    later = table(last + 15.0)
    assert later["dashboard"][:2] == ["0 · *silent 15 s*", "–"]
    assert later["sim"][:2] == ["*silent 15 s*", "–"]
    assert later["sim"][2:] == ["2", "0"]  # the counters it last reported stay


def test_messages_the_feed_dropped_are_said_in_the_status():
    info = {"rate": 1000.0, "latency": 1.0, "counts": {"gaps": 0}, "sample_age": 0.1}
    assert "dropped unread" not in _status_md(info, {}, 0, None, 0.0)
    text = _status_md(info, {}, 0, None, 0.0, dropped=1234, feed_period_s=0.02)
    assert (
        "⚠ dashboard: 1,234 messages dropped unread (more than 16 MiB arrived within 20 ms)" in text
    )
    # the feed's own period by default
    assert "arrived within 40 ms" in _status_md(info, {}, 0, None, 0.0, dropped=1)
