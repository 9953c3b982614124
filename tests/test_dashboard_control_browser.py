"""The damping controller's switch and saturation markers, in a real headless Chromium on
``vdamp demo`` (its sim over real Zenoh): the page's switch reaches the simulator."""

from __future__ import annotations

import threading
from collections.abc import Iterator

import numpy as np
import pytest
import zenoh

from tests.conftest import Demo, wait_until
from vdamp_dash import wire
from vdamp_dash.dashboard import charts
from vdamp_dash.zenoh_conf import test_config

pytestmark = pytest.mark.browser


class SimStatus:
    def __init__(self, session: zenoh.Session, device: str) -> None:
        self.lock = threading.Lock()
        self.controller: dict | None = None
        self._sub = session.declare_subscriber(wire.status_key(device), self._on_status)

    def _on_status(self, s: zenoh.Sample) -> None:
        msg = wire.decode_status(s.payload.to_bytes())
        if msg.service == "sim":
            with self.lock:
                self.controller = (msg.extra or {}).get("controller")

    def closed_loop(self):
        with self.lock:
            return None if self.controller is None else self.controller.get("closed_loop")


@pytest.fixture(scope="module")
def sim_status(demo: Demo) -> Iterator[SimStatus]:
    with zenoh.open(test_config(connect=demo.endpoint)) as session:
        w = SimStatus(session, "rig1")
        wait_until(lambda: w.controller is not None, 60, what="a sim status from the demo")
        yield w


def _checkbox(page, label: str):
    xpath = (
        f"xpath=//label[normalize-space(.)='{label}']"
        "/ancestor::div[contains(@class,'mantine-Flex-root')][1]//input[@type='checkbox']"
    )
    return page.locator(xpath).first


def test_the_closed_loop_switch_reaches_the_sim_and_back(page, sim_status):
    assert sim_status.closed_loop() is None  # the demo's sim starts open loop, learning nothing
    box = _checkbox(page, "closed loop")
    box.wait_for(state="visible", timeout=60_000)
    box.click(force=True)
    wait_until(lambda: sim_status.closed_loop() is True, 60, what="closed_loop true in the status")
    page.get_by_text("damping controller:").first.wait_for(timeout=60_000)
    box.click(force=True)
    wait_until(lambda: sim_status.closed_loop() is False, 60, what="closed_loop false again")
    wait_until(lambda: not box.is_checked(), 60, what="the switch to show open loop")


def test_saturation_markers_sit_on_the_reference_where_the_force_is_clamped():
    s_y = np.zeros((5, 5))
    s_y[:, 4] = 3.0
    s_y[:, 2] = [0.0, 0.5, 120.0, 249.5, 250.0]
    cols = charts.saturation_columns(s_y, 250.0)
    np.testing.assert_array_equal(cols[:, 0], [3.0, 3.0, np.nan, np.nan, np.nan])
    np.testing.assert_array_equal(cols[:, 1], [np.nan, np.nan, np.nan, 3.0, 3.0])
    assert [s["label"] for s in charts.damping_series(False)][-2:] == [
        "F_n at 0: cannot render (eq. 27)",
        "F_n at F_max: cannot render",
    ]
