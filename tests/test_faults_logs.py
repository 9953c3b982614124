"""The live changes a service applies are logged, but a flood of them is summarised: ``vdamp
estimator`` (configs) and ``vdamp sim`` (references, excitations) as subprocesses, at their
default log level (info), flooded by a hub session of the test."""

from __future__ import annotations

import pytest

from tests.test_services_util import Vdamp, Watch, hub, status_of, wait_subscribed
from vdamp_dash import wire
from vdamp_dash.service import CHANGES_LOGGED

pytestmark = pytest.mark.slow

#: lines a service may write for a flood of changes: its own start-up lines, the first changes
#: of each kind (CHANGES_LOGGED of them; the simulator has three kinds: references as the device
#: and as the rig, excitations), the warnings of the flood itself
MAX_LINES = 3 * CHANGES_LOGGED + 10


def test_a_flood_of_valid_configs_is_logged_without_flooding():
    # Every applied config was logged on a line of its own: 5,000 configs, 5,000 lines.
    with hub() as (h, ep):
        est = Vdamp(ep, "estimator")
        try:
            wait_subscribed(h, wire.config_key("flt12"))
            statuses = Watch(h, wire.status_key("flt12"))
            n = 5000
            for i in range(n):
                h.put(wire.config_key("flt12"), b'{"lambda_min":%.5f}' % (0.9 + 1e-5 * i))
            st = statuses.wait_for(status_of("estimator", configs=n), what="every config applied")
            assert st.params["lambda_min"] == pytest.approx(0.9 + 1e-5 * (n - 1))
        finally:
            est.terminate()
        lines = est.stderr().splitlines()
    print(len(lines), "lines:", *lines, sep="\n")
    # the start-up lines (the kernel compiled or loaded, with the note of a slow start on a
    # loaded machine; where it listens and whom it talks to) come first, then the service's own
    at = next(i for i, x in enumerate(lines) if x.startswith("vdamp: zenoh peer: "))
    startup = ("vdamp.startup: ", "vdamp estimator: getting the estimator ready: ")
    assert all(x.startswith(startup) for x in lines[:at]), lines[:at]
    assert "flt12: config: rev 1: " in lines[at + 3]
    assert len(lines) <= MAX_LINES


def test_a_flood_of_valid_references_and_excitations_is_logged_without_flooding():
    with hub() as (h, ep):
        sim = Vdamp(ep, "sim", "--device", "flt13", "--rate", "200")
        try:
            wait_subscribed(h, wire.reference_key("flt13"))
            wait_subscribed(h, "vdamp/flt13/sim/excitation")
            statuses = Watch(h, wire.status_key("flt13"))
            n = 2000
            for i in range(n):
                value = 2.0 + (i % 7)
                h.put(wire.reference_key("flt13"), b'{"profile":"constant","value":%g}' % value)
                h.put("vdamp/flt13/sim/excitation", b'{"amplitude":%.4f}' % (0.2 + 1e-4 * i))
            statuses.wait_for(
                lambda m: (
                    status_of("sim")(m)
                    and m.extra["excitation"]["amplitude"] == round(0.2 + 1e-4 * (n - 1), 4)
                    and m.counts["references"] + m.counts["references_rejected"] >= 1
                ),
                what="the last excitation applied",
            )
        finally:
            sim.terminate()
        lines = sim.stderr().splitlines()
    print(len(lines), "lines:", *lines, sep="\n")
    assert any("reference" in line for line in lines)
    assert any("excitation" in line for line in lines)
    assert len(lines) <= MAX_LINES
