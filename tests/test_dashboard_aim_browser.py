"""The controller's aim on the damping chart, in a real headless Chromium (issue 22):
``vdamp sim --closed-loop`` with a wrong friction model, ``vdamp estimator`` and ``vdamp dash``
each in its own process over loopback Zenoh (multicast off, free ports).

The page's damping chart carries the series beside the estimate; it is the reference where the
force is free and, where the rig's force sits at 0, the ``C_p`` the controller's law uses: the
one it identified (the sim's status, ``extra.controller.law_params``), not the wrong nominal one.
"""

from __future__ import annotations

import math

import pytest

from tests.conftest import open_page, wait_until
from tests.test_dashboard_lease_browser import start_dash
from tests.test_services_util import Vdamp, Watch, hub
from vdamp_dash import wire
from vdamp_dash.dashboard import charts

pytestmark = pytest.mark.browser

DEVICE = "aim1"
#: the controller's C_p 50 % too large (the others exact): its nominal C_p is 1.5 times Table I's
MODEL_ERROR = 0.5
AIM = charts.AIM["label"]
AT_ZERO = charts.SATURATION_SERIES[0]["label"]

#: the damping chart's series by label, from viser's test registry of the page's uPlot charts
DAMPING = """(aim) => {
  for (const {chart} of Object.values((window.__viserTestpoints || {}).uplots || {})) {
    const labels = chart.series.map(s => s.label);
    if (labels.includes(aim)) {
      return Object.fromEntries(labels.map((l, i) => [l, Array.from(chart.data[i] ?? [])]));
    }
  }
  return null; }"""


def _law(m: wire.Status) -> list | None:
    if m.service != "sim":
        return None
    ctl = (m.extra or {}).get("controller") or {}
    return ctl.get("law_params") if ctl.get("status") == ["closed loop"] else None


def test_the_damping_chart_shows_the_controllers_aim_with_its_learned_parameters(browser):
    with hub() as (h, ep):
        statuses = Watch(h, wire.status_key(DEVICE))  # (before the sim: every status it sends)
        flags = ("--device", DEVICE, "--rate", "500", "--profile", "constant", "--value", "3",
                 "--closed-loop", "--model-error", f"C_p={MODEL_ERROR}", "--log-level", "warning")  # fmt: skip
        with Vdamp(ep, "sim", *flags) as sim, Vdamp(ep, "estimator", "--log-level", "warning"):
            first = statuses.wait_for(
                lambda m: isinstance(m, wire.Status) and _law(m) is not None,
                120,
                what="a sim status saying closed loop, with its law's parameters",
            )
            nominal_c_p = first.params["C_p"] * (1 + MODEL_ERROR)
            dash, url = start_dash(ep)
            try:
                page = open_page(browser, url)
                page.wait_for_function("document.querySelectorAll('.uplot canvas').length >= 6")

                def shown() -> dict | None:
                    d = page.evaluate(DAMPING, AIM)
                    if d is None:
                        return None
                    finite = {k: sum(math.isfinite(x) for x in v if x is not None)
                              for k, v in d.items()}  # fmt: skip
                    # (uPlot's data: JSON null for NaN)
                    ok = finite[AIM] > 100 and finite["estimate"] > 100 and finite[AT_ZERO] > 10
                    return d if ok else None

                d = wait_until(
                    shown, 120, interval=0.5, what="the aim, the estimate and force-0 markers"
                )
                page.close()
            finally:
                dash.kill()
                dash.wait(10)
            assert sim.running()
        laws = [_law(m) for m in statuses.messages if isinstance(m, wire.Status)]
        c_ps = [law[0][0] for law in laws if law]

    assert "rig cannot render the reference" in AT_ZERO
    nan = float("nan")
    aim, ref, low = ([nan if x is None else x for x in d[k]] for k in (AIM, "reference", AT_ZERO))
    high = [nan if x is None else x for x in d[charts.SATURATION_SERIES[1]["label"]]]
    # (point 0 may be the value another series lends for uPlot's y scale: charts._keep_scale)
    free = [i for i in range(1, len(aim)) if math.isnan(low[i]) and math.isnan(high[i])]
    at_zero = [i for i in range(1, len(aim)) if math.isfinite(low[i])]
    assert len(free) > 100 and len(at_zero) > 10
    assert all(aim[i] == ref[i] for i in free)  # where the force is free: the reference
    assert all(aim[i] == low[i] for i in at_zero)  # at the clamp: the marker's value
    # at F_n = 0 exactly it is the law's C_p: one of those the sim's status carried (the
    # identified one, as the charts send it: charts.WIRE_DTYPE), not the nominal C_p 50 % off
    c_p = min(aim[i] for i in at_zero)
    sent = [float(charts.WIRE_DTYPE(x)) for x in c_ps]
    assert c_p in sent, (c_p, sent[-5:])
    assert abs(c_p - nominal_c_p) > 0.2 * nominal_c_p, (c_p, nominal_c_p)
