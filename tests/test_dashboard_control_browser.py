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


def test_saturation_markers_show_what_the_rig_renders_where_the_force_is_clamped():
    s_y = np.zeros((5, 5))
    s_y[:, 4] = 3.0
    s_y[:, 2] = [0.0, 0.5, 120.0, 249.5, 250.0]
    cols = charts.saturation_columns(s_y, 250.0, 0.1, 0.004)
    np.testing.assert_allclose(cols[:, 0], [0.1, 0.102, np.nan, np.nan, np.nan])
    np.testing.assert_allclose(cols[:, 1], [np.nan, np.nan, np.nan, 1.098, 1.1])
    assert [s["label"] for s in charts.damping_series(False)][-2:] == [
        "F_n at 0: rig cannot render the reference (eq. 27), renders C_p",
        "F_n at F_max: rig cannot render the reference, renders C_p + C_a F_max",
    ]


def test_the_charts_take_f_max_and_the_controllers_model_from_the_sims_status():
    from types import SimpleNamespace

    from vdamp_dash.dashboard.app import _controller_model_of

    def entry(params):
        return {"sim": SimpleNamespace(status=SimpleNamespace(params=params))}

    p = {"F_max": 200.0, "C_p": 0.1, "C_a": 0.004, "model_error_C_p": 0.5, "model_error_C_a": -0.25}
    f_max, (c_p, c_a) = _controller_model_of(entry(p))
    assert f_max == 200.0 and c_p == pytest.approx(0.15) and c_a == pytest.approx(0.003)
    for junk in [None, {}, {"F_max": "x", "C_p": float("nan"), "model_error_C_a": -2}]:
        f_max, (c_p, c_a) = _controller_model_of(entry(junk))
        assert (f_max, c_p, c_a) == (charts.F_MAX_DEFAULT, charts.C_P_DEFAULT, charts.C_A_DEFAULT)
    assert _controller_model_of({})[0] == charts.F_MAX_DEFAULT
