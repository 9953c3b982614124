"""``vdamp sim``'s damping controller over real Zenoh: --closed-loop and the live switch."""

from __future__ import annotations

import math

import pytest

from tests.test_services_util import Watch, hub, peer, status_of
from vdamp_dash import wire
from vdamp_dash.sim_service import SimService, controller_key, decode_controller


def test_the_controller_switch_over_zenoh_changes_the_rigs_mode_and_status():
    with hub() as (h, ep), peer(ep) as s:
        statuses = Watch(h, "vdamp/ctl1/status")
        sim = SimService(s, "ctl1", joints=2, rate=500.0, seed=3, status_period=0.2)
        with sim:
            first = statuses.wait_for(status_of("sim"))
            assert first.extra["controller"]["closed_loop"] is None
            assert first.extra["controller"]["status"] == ["open loop (eq. 25)"] * 2
            assert "law_params" not in first.extra["controller"]  # eq. 25's, from its params
            h.put(controller_key("ctl1"), b'{"closed_loop": true}')
            on = statuses.wait_for(
                lambda m: (
                    isinstance(m, wire.Status)
                    and (m.extra or {}).get("controller", {}).get("closed_loop") is True
                ),
                what="closed_loop true in the status",
            )
            assert len(on.extra["controller"]["status"]) == 2
            assert all(
                x == "closed loop" or x.startswith("fall-back to open loop")
                for x in on.extra["controller"]["status"]
            )
            assert sim.rig.closed_loop is True
            law = on.extra["controller"]["law_params"]  # eq. 25's parameters, per joint
            assert len(law) == 2 and all(len(row) == 4 for row in law)
            assert all(math.isfinite(x) and x > 0 for row in law for x in row)
            h.put(controller_key("ctl1"), b'{"closed_loop": "yes"}')  # refused, logged
            h.put(controller_key("ctl1"), b'{"closed_loop": false}')
            statuses.wait_for(
                lambda m: (
                    isinstance(m, wire.Status)
                    and (m.extra or {}).get("controller", {}).get("status") == ["open loop"] * 2
                ),
                what="open loop again",
            )
            assert sim.rig.closed_loop is False


def test_started_closed_loop():
    with hub() as (h, ep), peer(ep) as s:
        statuses = Watch(h, "vdamp/ctl2/status")
        with SimService(s, "ctl2", rate=500.0, status_period=0.2, closed_loop=True):
            st = statuses.wait_for(status_of("sim"))
            assert st.extra["controller"]["closed_loop"] is True


@pytest.mark.parametrize(
    "payload, msg",
    [
        (b"[1]", "must be a JSON object"),
        (b'{"closed_loop": 1}', "closed_loop: must be true or false, got 1"),
        (b"{}", "closed_loop: must be true or false, got null"),
        (b'{"closed_loop": true, "gain": 2}', "gain: not a controller field"),
        (b'{"v": 2, "closed_loop": true}', "v: unsupported version"),
    ],
)
def test_controller_payloads_are_refused_with_the_reason(payload, msg):
    with pytest.raises(ValueError, match=msg):
        decode_controller(payload)
    assert decode_controller(b'{"v": 1, "closed_loop": false}') is False


@pytest.mark.slow
def test_vdamp_sim_closed_loop_as_a_process_renders_with_a_wrong_model():
    """``vdamp sim --closed-loop --model-error ...`` as a subprocess: its status says closed
    loop once it has learned, and it stops cleanly."""
    from tests.test_services_util import Vdamp

    with hub() as (h, ep):
        statuses = Watch(h, "vdamp/ctl3/status")
        args = ("sim", "--device", "ctl3", "--rate", "500", "--closed-loop",
                "--model-error", "C_p=0.2,mu_a=-0.25", "--log-level", "warning")  # fmt: skip
        with Vdamp(ep, *args) as proc:
            st = statuses.wait_for(
                lambda m: (
                    isinstance(m, wire.Status)
                    and (m.extra or {}).get("controller", {}).get("status") == ["closed loop"]
                ),
                what="closed loop in the status",
            )
            assert st.extra["controller"]["closed_loop"] is True
            assert st.params["model_error_mu_a"] == -0.25
            proc.terminate()
            assert "Traceback" not in proc.stderr(), proc.stderr()
