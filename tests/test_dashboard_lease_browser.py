"""The dashboard's leased references in a real headless Chromium: ``vdamp sim`` and ``vdamp dash``
each in its own process over loopback Zenoh (multicast off, free ports), the test's hub session
watching the wire.

A reference set from the page is leased and renewed while the tab is open; the page shows who
controls the device; another controller taking over is shown, and "Take control" (confirmed)
takes it back; ``vdamp dash`` killed with SIGKILL leaves the device on its start profile within
the lease.
"""

from __future__ import annotations

import dataclasses
import signal
import subprocess
import threading
import time

import pytest

from tests.conftest import open_page, wait_until
from tests.test_dashboard_browser import type_number
from tests.test_services_util import Vdamp, Watch, hub, status_of
from vdamp_dash import wire
from vdamp_dash.bench.dash import start_dashboard_process
from vdamp_dash.dashboard.control import LEASE_S
from vdamp_dash.live.zenoh_conf import free_tcp_port

pytestmark = pytest.mark.browser

DEVICE = "lz1"
START = 2.0


def start_dash(endpoint: str) -> tuple[subprocess.Popen, str]:
    args = ["--port", str(free_tcp_port()), "--connect", endpoint, "--no-multicast"]
    proc, url, _ = start_dashboard_process("dash", args)
    return proc, url


def test_a_killed_dashboard_leaves_the_device_on_its_start_profile(browser):
    with hub() as (h, ep):
        samples = Watch(h, wire.sample_key(DEVICE))
        statuses = Watch(h, wire.status_key(DEVICE))
        flags = ("--device", DEVICE, "--rate", "500", "--profile", "constant", "--value", "2")
        with Vdamp(ep, "sim", *flags, "--log-level", "warning") as sim:
            samples.wait_for(lambda m: True, what="a first sample")
            dash, url = start_dash(ep)
            try:
                page = open_page(browser, url)
                page.get_by_text("control: nobody").first.wait_for(timeout=60_000)
                type_number(page, "D_d (N m s/rad)", 6.0)
                samples.wait_for(lambda m: m.damping_ref[0] == 6.0, 60, what="the page's 6")
                st = statuses.wait_for(
                    lambda m: (
                        status_of("sim")(m) and (m.extra.get("owner") or "").startswith("dash-")
                    ),
                    what="the dashboard holding control",
                )
                me = st.extra["owner"]
                page.get_by_text("control: this dashboard").first.wait_for()
                # the lease is renewed while the tab is open: after several leases it holds
                seen = len(statuses.messages)

                def later() -> list[wire.Status]:
                    return [m for m in statuses.messages[seen:] if status_of("sim")(m)]

                wait_until(lambda: len(later()) >= 4, 60, what="4 more statuses (> 2 leases)")
                later = later()
                assert later and all(m.extra["owner"] == me for m in later)
                assert later[-1].counts.get("leases_expired", 0) == 0
                # another controller takes over (and renews, as a controller does): the page
                # says so and offers to take it back
                bench = wire.Reference("constant", {"value": 4.0}, lease_s=2.0, owner="bench")
                h.put(wire.reference_key(DEVICE), dataclasses.replace(bench, take=True).to_json())
                stop_bench = threading.Event()

                def renew_bench() -> None:
                    while not stop_bench.wait(0.5):
                        h.put(wire.reference_key(DEVICE), bench.to_json())

                renewer = threading.Thread(target=renew_bench, daemon=True)
                renewer.start()
                samples.wait_for(lambda m: m.damping_ref[0] == 4.0, 60, what="bench's 4")
                page.get_by_text("control taken by bench").first.wait_for()
                take = page.locator("button:visible", has_text="Take control").first
                take.wait_for()
                take.click(force=True)
                modal = page.get_by_role("dialog")
                modal.wait_for()
                modal.locator("button", has_text="Take control").click(force=True)
                st = statuses.wait_for(
                    lambda m: status_of("sim", controls_taken=2)(m) and m.extra.get("owner") == me,
                    60,
                    what="control taken back by the page",
                )
                samples.wait_for(lambda m: m.damping_ref[0] == 6.0, 60, what="the page's 6 again")
                stop_bench.set()
                renewer.join()
                assert st.extra["owner"] == me
                # killed outright: no goodbye, the renewals stop
                killed_ns = time.time_ns()
                dash.send_signal(signal.SIGKILL)
                dash.wait(10)
                back = samples.wait_for(
                    lambda m: m.stamp_ns > killed_ns and m.damping_ref[0] == START,
                    60,
                    what="the start profile after the kill",
                )
                st = statuses.wait_for(status_of("sim", leases_expired=1), what="the lease's end")
                page.close()
            finally:
                if dash.poll() is None:
                    dash.kill()
                    dash.wait(10)
            assert sim.running()
    assert st.extra["control"] == "lease ran out: back to the start profile"
    assert st.extra["owner"] is None
    # within the lease (the last renewal came before the kill), the ramp from 6 to 2 at the
    # default slew (20/s: 0.2 s) and a margin for a loaded machine, in the samples' own stamps
    took = (back.stamp_ns - killed_ns) / 1e9
    print(f"back on the start profile {took:.2f} s after the kill (lease {LEASE_S} s)")
    assert took <= LEASE_S + 0.2 + 1.0
