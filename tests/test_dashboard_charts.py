"""Chart data reaches viser as the setter would send it (charts.set_data), on a real server;
chart data that uPlot can range whatever the floats (subnormals, near-overflow, inf)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import viser

from tests.test_dashboard_model import _fill
from vdamp_dash.dashboard import charts
from vdamp_dash.dashboard.model import DeviceData, Readouts, Window
from vdamp_dash.live.zenoh_conf import free_tcp_port


@pytest.fixture
def server():
    s = viser.ViserServer(host="127.0.0.1", port=free_tcp_port(), verbose=False)
    yield s
    s.stop()


def _queued(server: viser.ViserServer, handle, assign) -> list:
    """The GUI update messages queued for the page while ``assign`` runs (viser's own queue,
    called through)."""
    ws = handle._impl.gui_api._websock_interface
    seen = []
    queue = ws.queue_message

    def spy(message):
        seen.append(message)
        return queue(message)

    ws.queue_message = spy
    try:
        assign()
    finally:
        ws.queue_message = queue
    return [m for m in seen if type(m).__name__ == "GuiUpdateMessage"]


def test_set_data_stores_and_queues_what_the_setter_does_in_float32(server):
    spec = ({"label": "t"}, {"label": "a"}, {"label": "b"})
    by_setter = server.gui.add_uplot(data=(np.zeros(2),) * 3, series=spec)
    by_helper = server.gui.add_uplot(data=(np.zeros(2),) * 3, series=spec)
    t = np.linspace(0.0, 1.0, 50)
    arrays = (t, np.sin(t), np.arange(50, dtype=np.int64))  # an int array is cast too
    m1 = _queued(server, by_setter, lambda: setattr(by_setter, "data", arrays))
    m2 = _queued(server, by_helper, lambda: charts.set_data(by_helper, arrays))
    assert len(m1) == len(m2) == 1
    sent1, sent2 = m1[0].updates["data"], m2[0].updates["data"]
    for a, b, stored in zip(sent1, sent2, by_helper._impl.props.data, strict=True):
        assert a.dtype == np.float64  # (the setter's)
        assert b.dtype == np.float32 and stored.dtype == np.float32
        np.testing.assert_array_equal(a.astype(np.float32), b)
        np.testing.assert_allclose(b, a, rtol=1e-7)  # float32 keeps 7 significant digits
        np.testing.assert_array_equal(stored, b)
    t[:] = -1.0  # the caller reuses its buffer: neither the stored nor the queued data change
    assert sent2[0][0] == 0.0 and by_helper._impl.props.data[0][0] == 0.0


def test_set_data_on_a_removed_chart_fails_as_the_setter_does(server):
    handle = server.gui.add_uplot(data=(np.zeros(2),) * 2, series=({"label": "t"}, {"label": "a"}))
    handle.remove()
    with pytest.raises(RuntimeError, match="removed"):
        charts.set_data(handle, (np.zeros(3), np.ones(3)))


# ---------------------------------------------------------------- values uPlot can range

SUBNORMAL = 5e-324


def _window(velocity: np.ndarray, force: np.ndarray) -> Window:
    n = velocity.shape[0]
    t = np.linspace(0.0, 1.0, n)
    s_y = np.column_stack((np.zeros(n), velocity, force, np.zeros(n), np.full(n, 3.0)))
    e = np.zeros(0)
    return Window(t, s_y, e, np.zeros((0, 8)), e, np.zeros((0, 1)), Readouts(), 1.0)


def _rangeable(a: np.ndarray) -> bool:
    """Every finite value 0 or of a magnitude uPlot ranges (measured in Chromium: a series of
    subnormals gets a NaN y range, one near 1e308 an infinite one); no inf."""
    finite = a[np.isfinite(a)]
    m = np.abs(finite)
    return not np.isinf(a).any() and bool(
        np.all((m == 0) | ((m >= charts.TINY) & (m <= charts.HUGE)))
    )


@pytest.mark.parametrize(
    "velocity",
    [
        np.full(50, 6.4e-323),  # the simulator holding still, before its fix
        np.tile([1e-323, 6.4e-323], 25),
        np.tile([0.0, SUBNORMAL], 25),
        np.tile([1.7e308, -1.7e308], 25),
        np.tile([1.0, np.inf, -np.inf, 2.0], 12),
    ],
    ids=["constant subnormal", "two subnormals", "0 and subnormal", "near max", "inf"],
)
def test_chart_data_is_rangeable_for_any_float(velocity):
    data = charts.chart_data(_window(velocity, np.full(velocity.shape[0], SUBNORMAL)))
    for name in ("velocity", "force"):
        x, y = data[name]
        assert x.shape == y.shape == velocity.shape
        assert _rangeable(y), (name, y[:4])
        # and what the page gets (set_data's float32): no inf, no value flushed to 0
        sent = y.astype(charts.WIRE_DTYPE)
        assert not np.isinf(sent).any() and np.array_equal(sent == 0, y == 0), (name, sent[:4])


def test_plottable_keeps_ordinary_values_and_flushes_only_the_unrangeable():
    y = np.array([SUBNORMAL, -1e-310, 1e-31, 1e-30, -1e-20, 0.0, 3.0, np.nan, 2e300, -np.inf])
    out = charts.plottable(y)
    expected = [0.0, 0.0, 0.0, 1e-30, -1e-20, 0.0, 3.0, np.nan, 1e30, np.nan]
    np.testing.assert_array_equal(out, expected)
    assert y[0] == SUBNORMAL  # the caller's array is not changed
    ordinary = np.array([1.0, -2.5, np.nan])
    assert charts.plottable(ordinary) is ordinary  # nothing to do: no copy


@pytest.mark.browser
def test_subnormal_and_huge_data_keep_the_charts_y_range_finite_in_the_page(server, browser):
    """A normal force of 5e-324 (the walkthrough's fake device sent it, with a velocity of
    6.4e-323) and a velocity near the largest double, through chart_data and set_data
    (float32), into the page's uPlot: each y scale must be finite and not empty."""
    data = charts.chart_data(_window(np.tile([1.7e308, -1.7e308], 25), np.full(50, SUBNORMAL)))
    _assert_y_ranges_in_the_page(server, browser, data, ("velocity", "force"))


def _assert_y_ranges_in_the_page(server, browser, data, keys) -> None:
    """Put ``data[key]`` into a chart of each of ``keys`` on a page: every chart's uPlot y
    scale must be finite and not empty once the page has the data, which it holds as float32
    (``Float32Array``: :data:`charts.WIRE_DTYPE`)."""
    from tests.conftest import open_page

    handles = {k: charts.add_chart(server.gui, charts.SPEC_OF[k]) for k in keys}
    page = open_page(browser, f"http://127.0.0.1:{server.get_port()}")
    try:
        page.wait_for_function(
            f"Object.keys(window.__viserTestpoints?.uplots ?? {{}}).length >= {len(keys)}",
            timeout=60_000,
        )
        for key, handle in handles.items():
            charts.set_data(handle, data[key])
        scales = page.wait_for_function(
            """(n) => {
                const charts = Object.values(window.__viserTestpoints.uplots).map(u => u.chart);
                const ok = charts.every(c => n.includes(c.data[0].length));
                return ok && charts.map(c => [c.scales.y.min, c.scales.y.max,
                                              c.data.map(a => a.constructor.name)]);
            }""",
            arg=sorted({len(data[k][0]) for k in keys}),
            timeout=30_000,
        ).json_value()
    finally:
        page.close()
    assert len(scales) == len(keys)
    for lo, hi, kinds in scales:
        assert lo is not None and hi is not None and math.isfinite(lo) and math.isfinite(hi)
        assert lo < hi
        assert set(kinds) == {"Float32Array"}, kinds


# ---------------------------------------------------------------- sample-borne series


def test_merge_on_one_x_holds_each_series_between_its_points_and_ends_it_with_its_data():
    x, y = charts.merge_on_one_x(
        [
            (np.array([0.0, 1.0, 2.0, 3.0]), np.array([[10.0], [11.0], [12.0], [13.0]])),
            (np.array([0.5, 1.0, 1.5]), np.array([[1.0, -1.0], [2.0, -2.0], [3.0, -3.0]])),
        ]
    )
    nan = np.nan
    np.testing.assert_array_equal(x, [0.0, 0.5, 1.0, 1.0, 1.5, 2.0, 3.0])
    np.testing.assert_array_equal(y[:, 0], [10, 10, 11, 11, 11, 12, 13])
    # (at 1.0, both 1.0 points have the second group's value at 1.0)
    np.testing.assert_array_equal(y[:, 1], [nan, 1, 2, 2, 3, nan, nan])
    np.testing.assert_array_equal(y[:, 2], [nan, -1, -2, -2, -3, nan, nan])
    x, y = charts.merge_on_one_x(
        [(np.array([0.0, 1.0]), np.ones((2, 1))), (np.zeros(0), np.zeros((0, 2)))]
    )
    assert x.tolist() == [0.0, 1.0] and np.isnan(y[:, 1:]).all() and y[:, 0].tolist() == [1, 1]


def _device(seconds_with_estimates: float, seconds: float) -> DeviceData:
    dev = DeviceData("rig1", 1)
    n_est = round(seconds_with_estimates * 1000)
    _fill(dev, n_est)
    _fill(dev, round(seconds * 1000) - n_est, start=n_est, estimates=False)
    return dev


def _finite(a: np.ndarray) -> np.ndarray:
    return a[np.isfinite(a)]


#: the newest sample's time of _device's 30 s: the charts' x is the time before it (charts.scales)
NEWEST = 29.999


def test_without_an_estimator_torque_and_damping_charts_draw_the_samples():
    dev = _device(0.0, 30.0)  # samples only, 30 s at 1 kHz
    win = dev.window(0, 10.0, 1000)
    data = charts.chart_data(win)
    x, measured, estimated = data["torque"]
    assert x[0] == pytest.approx(20.0 - NEWEST, abs=0.01) and x[-1] == pytest.approx(0.0)
    tau = 3.0 * np.sin(np.arange(20_000, 30_000) / 200)  # the samples' torque (_sample)
    assert measured.max() == pytest.approx(tau.max()) and measured.min() == pytest.approx(tau.min())
    assert np.isfinite(measured).all()
    # the estimate is absent: one point (no line) so that uPlot keeps the y scale
    assert _finite(estimated).shape[0] == 1
    x, reference, *estimate, aim, sat_low, sat_high = data["damping"]
    assert x[-1] == pytest.approx(0.0) and np.all(reference == 3.0)
    assert all(_finite(s).shape[0] == 1 for s in estimate)
    # the controller's aim comes from the samples too: the reference (the force, 100-106 N, is
    # free), no saturation marker but the one point that keeps the y scale
    assert np.all(aim == 3.0)
    assert _finite(sat_low).shape[0] == _finite(sat_high).shape[0] == 1
    for name in ("forgetting", "weights"):  # estimates only: no line, but the window's x
        x, *series = data[name]
        assert x[0] == pytest.approx(20.0 - NEWEST, abs=0.01) and x[-1] == pytest.approx(0.0)
        assert all(_finite(s).shape[0] == 1 for s in series)


def test_when_the_estimator_stops_the_charts_follow_the_samples():
    dev = _device(25.0, 30.0)  # estimates for the first 25 s only
    data = charts.chart_data(dev.window(0, 10.0, 1000))
    for name in ("torque", "damping", "forgetting", "weights"):
        assert data[name][0][-1] == pytest.approx(0.0), name  # not 24.999 - NEWEST
    x, measured, estimated = data["torque"]
    assert np.isfinite(measured).all()
    assert x[np.isfinite(estimated)].max() <= 25.0 - NEWEST  # the estimate ends where it stopped
    assert x[np.isfinite(estimated)].min() == pytest.approx(20.0 - NEWEST, abs=0.01)
    tau_est = 2.9 * np.sin(np.arange(20_000, 25_000) / 200)
    assert _finite(estimated).max() == pytest.approx(tau_est.max())
    x, reference, estimate, lo, hi, *_saturation = data["damping"]
    assert np.all(reference == 3.0) and x[np.isfinite(estimate)].max() <= 25.0 - NEWEST


# ---------------------------------------------------------------- first points (uPlot's y range)


def _started_late() -> DeviceData:
    """30 s of samples; the estimator answers from 25 s on (started mid-window)."""
    dev = DeviceData("rig1", 1)
    _fill(dev, 25_000, estimates=False)
    _fill(dev, 5_000, start=25_000)
    return dev


@pytest.mark.parametrize(
    "make",
    [
        _started_late,
        lambda: _device(25.0, 30.0),
        lambda: _device(30.0, 30.0),
        lambda: _device(0.0, 30.0),
    ],
    ids=["estimator started late", "estimator stopped", "both", "no estimator"],
)
def test_every_series_of_every_chart_has_a_value_at_its_first_point(make):
    # a series without a finite first value takes the whole y range of its chart in uPlot (NaN:
    # the torque and damping charts were blank for whole sessions, found by a walkthrough)
    for window_s in (10.0, 3.0, 60.0):
        data = charts.chart_data(make().window(0, window_s, 1000), reestimate=True)
        for name, (x, *ys) in data.items():
            assert x.shape[0] >= 2
            for i, y in enumerate(ys):
                assert np.isfinite(y[0]), (name, i, window_s)


def test_a_late_series_starts_flat_at_its_first_value_and_keeps_its_own_points():
    win = _started_late().window(0, 10.0, 1000)
    x, measured, estimated = charts.chart_data(win)["torque"]
    own = np.isfinite(estimated[1:])
    first = 1 + int(np.argmax(own))
    assert estimated[0] == estimated[first]  # its first value, at the window's first point
    assert x[first] == pytest.approx(25.0 - NEWEST, abs=0.02)  # where the estimates start
    assert not np.isfinite(estimated[1:first]).any()  # nothing made up in between
    assert np.isfinite(measured).all()


@pytest.mark.browser
def test_a_late_estimate_keeps_the_charts_y_range_in_the_page(server, browser):
    data = charts.chart_data(_started_late().window(0, 10.0, 1000))
    _assert_y_ranges_in_the_page(server, browser, data, ("torque", "damping"))


def test_an_empty_chart_has_two_points_at_the_end_of_its_axis():
    """uPlot needs two points: a chart with nothing to draw (or one point) gets a flat line
    from x = -1 to 0, the end of its fixed x axis (charts.scales)."""
    for x, *ys in (charts._empty(3), charts._data(np.array([5.0]), np.zeros((1, 2)))):
        assert list(x) == [-1.0, 0.0] and all(list(y) == [0.0, 0.0] for y in ys)


def test_the_x_axis_is_fixed_to_the_window_and_the_data_end_at_its_end():
    """x is seconds before the newest sample, on an x scale fixed to [-window, 0] (a range of
    numbers: viser's uPlot component then leaves the x scale alone as data come; see
    charts.scales); every chart of a 30 s device ends at 0 and starts a window before it."""
    for window_s in (3.0, 10.0, 60.0):
        assert charts.scales(window_s)["x"]["range"] == (-window_s, 0.0)
        for name, (x, *_) in charts.chart_data(
            _device(30.0, 30.0).window(0, window_s, 1000)
        ).items():
            assert x[-1] == pytest.approx(0.0), name
            assert x[0] == pytest.approx(-min(window_s, 30.0) + 0.001, abs=0.02), name


# ---------------------------------------------------------------- the controller's aim (issue 22)


def _samples(force: np.ndarray, reference: np.ndarray, velocity: np.ndarray | None = None):
    """Sample columns (position, velocity, normal_force, torque, damping_ref) of a window."""
    s_y = np.zeros((force.shape[0], 5))
    s_y[:, 1] = 1.0 if velocity is None else velocity
    s_y[:, 2], s_y[:, 4] = force, reference
    return s_y


def test_the_aim_is_the_reference_where_the_force_is_free_and_the_clamps_value_where_not():
    s_y = _samples(np.array([0.0, 0.5, 120.0, 249.5, 250.0, np.nan]), np.full(6, 3.0))
    aim = charts.aim_column(s_y, 250.0, 0.1, 0.004)
    np.testing.assert_allclose(aim, [0.1, 0.102, 3.0, 1.098, 1.1, np.nan])
    sat = charts.saturation_columns(s_y, 250.0, 0.1, 0.004)
    marked = np.isfinite(sat).any(axis=1)
    np.testing.assert_array_equal(aim[marked], np.nanmax(sat[marked], axis=1))


def test_the_aim_is_the_slope_of_the_controllers_model_along_the_force_it_commands():
    """Against an independent computation: the controller (sim.control, open loop with a model
    15-30 % off Table I) commands eq. 25 clamped over a sweep of velocities; its model's torque,
    eq. 23 with those parameters at that force, differentiated numerically, is the damping its
    model renders (eq. 1). The aim from the samples (velocity, force, reference) must be it,
    except within the markers' margin of a clamp where the force is still free (0 < F_n <=
    0.5 % F_max: the chart marks it, the slope there is still D_d) and at the clamps' kinks."""
    from sim.control import ControllerParams, DampingController

    model = ControllerParams(C_p=0.12, C_a=0.0028, mu_p=0.33, mu_a=0.018, F_max=200.0)
    ctrl = DampingController(model)
    d_ref = 2.5
    v = np.geomspace(0.05, 20.0, 4000)
    force = ctrl.law(d_ref, v)

    def tau(vel: np.ndarray) -> np.ndarray:
        f = ctrl.law(d_ref, vel)
        return (model.C_p + model.C_a * f) * vel + (model.mu_p + model.mu_a * f) * np.sign(vel)

    h = 1e-6 * v
    slope = (tau(v + h) - tau(v - h)) / (2 * h)
    aim = charts.aim_column(
        _samples(force, np.full(v.shape, d_ref), v), 200.0, model.C_p, model.C_a
    )
    margin = charts.SATURATION_MARGIN * model.F_max

    def clamp(vel: np.ndarray) -> np.ndarray:  # 0: at 0, 1: free, 2: at F_max
        f = ctrl.law(d_ref, vel)
        return np.where(f == 0, 0, np.where(f == model.F_max, 2, 1))

    kink = clamp(v + h) != clamp(v - h)
    free_in_margin = ((force > 0) & (force <= margin)) | (
        (force < model.F_max) & (force >= model.F_max - margin)
    )
    check = ~kink & ~free_in_margin
    assert (force[check] == 0).sum() > 100 and (force[check] == model.F_max).sum() > 100
    assert ((force[check] > 0) & (force[check] < model.F_max)).sum() > 100
    np.testing.assert_allclose(aim[check], slope[check], rtol=1e-6)


def test_the_damping_charts_columns_line_up_with_its_series():
    dev = DeviceData("rig1", 1)
    _fill(dev, 3000)
    win = dev.window(0, 10.0, 1000)
    win.s_y[::3, 2] = 0.0  # a third of the samples with the force at 0
    for reestimate in (False, True):
        labels = [s["label"] for s in charts.damping_series(reestimate)]
        data = charts.chart_data(win, reestimate, 250.0, (0.1, 0.004))["damping"]
        assert len(data) == 1 + len(labels)
        by = dict(zip(labels, data[1:], strict=True))
        aim = by["controller's aim (its model)"]
        low = by["F_n at 0: rig cannot render the reference (eq. 27), renders C_p"]
        at0 = np.isfinite(low)
        assert at0[1:].any() and (~at0[1:]).any()
        np.testing.assert_array_equal(aim[at0], 0.1)
        np.testing.assert_array_equal(aim[~at0][1:], by["reference"][~at0][1:])
        assert "rig cannot render the reference" in labels[-1]
        assert ("re-estimate" in labels) is reestimate


def test_the_aim_takes_the_laws_parameters_from_the_sims_status():
    from types import SimpleNamespace

    from vdamp_dash.dashboard.app import _controller_model_of

    def entry(params, extra):
        return {"sim": SimpleNamespace(status=SimpleNamespace(params=params, extra=extra))}

    p = {"F_max": 200.0, "C_p": 0.1, "C_a": 0.004, "model_error_C_p": 0.5}
    law = {"controller": {"law_params": [[0.11, 0.0041, 0.4, 0.014], [0.09, 0.0039, 0.4, 0.014]]}}
    assert _controller_model_of(entry(p, law), 1) == (200.0, (0.09, 0.0039))
    assert _controller_model_of(entry(p, law), 0) == (200.0, (0.11, 0.0041))
    # no law_params (open loop, learning nothing), or junk: eq. 25's nominal parameters
    for junk in [{}, {"controller": {"law_params": [[float("nan"), 1, 1, 1]]}},
                 {"controller": {"law_params": [[0.1, -1, 1, 1]]}},
                 {"controller": {"law_params": "x"}}, {"controller": {"law_params": [[1, True]]}},
                 {"controller": {"law_params": [[0.1, 0.004, 0.4, 0.01]]}}]:  # fmt: skip
        f_max, (c_p, c_a) = _controller_model_of(entry(p, junk), 1)
        assert f_max == 200.0 and c_p == pytest.approx(0.15) and c_a == pytest.approx(0.004)
