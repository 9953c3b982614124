"""The dashboard's sans-viser parts: ring buffers, min/max decimation, windows, the model."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from vdamp_dash import wire
from vdamp_dash.dashboard.decode import (
    EstimateBlock,
    SampleBlock,
    decode_estimates,
    decode_samples,
)
from vdamp_dash.dashboard.model import (
    WINDOW_MAX_S,
    WINDOW_MIN_S,
    BucketCache,
    DashboardModel,
    DeviceData,
    RingBuffer,
    bucket_size,
    clamp_window,
    damping_error_percent,
    minmax_decimate,
    nrmse_percent,
)

T0 = 1_700_000_000_000_000_000


# ----------------------------------------------------------------------------- ring buffer
def test_ring_buffer_keeps_the_newest_rows_in_order_across_wraps():
    buf = RingBuffer(5, 2)
    written = []
    for k in range(13):
        row = [k, 10 * k]
        buf.extend([row])
        written.append(row)
        assert np.array_equal(buf.latest(), np.array(written[-5:], dtype=float))
    assert len(buf) == 5 and buf.total == 13
    assert np.array_equal(buf.latest(2), [[11, 110], [12, 120]])
    assert np.array_equal(buf.last(), [12, 120])


def test_ring_buffer_block_larger_than_capacity_and_split_writes():
    buf = RingBuffer(4, 1)
    buf.extend(np.arange(3.0)[:, None])
    buf.extend(np.arange(3.0, 10.0)[:, None])  # more than the capacity at once
    assert buf.total == 10
    assert buf.latest()[:, 0].tolist() == [6, 7, 8, 9]
    buf.extend(np.array([[10.0], [11.0], [12.0]]))  # wraps inside one write
    assert buf.latest()[:, 0].tolist() == [9, 10, 11, 12]


def test_ring_buffer_since_is_a_window_with_its_absolute_index():
    buf = RingBuffer(100, 2)
    t = np.arange(150) * 0.1
    buf.extend(np.column_stack((t, t * 2)))
    rows, first = buf.since(12.0)
    assert rows[0, 0] == pytest.approx(12.0) and rows[-1, 0] == pytest.approx(14.9)
    assert first == 120
    rows, first = buf.since(-1.0)  # older than what is kept: what is kept
    assert rows.shape[0] == 100 and first == 50


def test_ring_buffer_clear_and_shape_checks():
    buf = RingBuffer(3, 2)
    buf.extend([[1, 2]])
    gen = buf.generation
    buf.clear()
    assert len(buf) == 0 and buf.last() is None and buf.generation == gen + 1
    with pytest.raises(ValueError, match="shape"):
        buf.extend([[1, 2, 3]])
    with pytest.raises(ValueError):
        RingBuffer(0, 1)


# ----------------------------------------------------------------------------- decimation
def test_decimation_keeps_a_one_sample_spike_and_the_point_budget():
    n = 60_000
    x = np.arange(n) / 1000.0
    y = np.column_stack((np.sin(x), np.zeros(n)))
    y[31_337, 1] = 5.0  # a spike in one series
    y[47_000, 1] = -3.0
    xo, yo = minmax_decimate(x, y, 2000)
    assert xo.shape[0] <= 2000 and yo.shape == (xo.shape[0], 2)
    assert yo[:, 1].max() == 5.0 and yo[:, 1].min() == -3.0
    assert yo[:, 0].max() == y[:, 0].max() and yo[:, 0].min() == y[:, 0].min()
    assert np.all(np.diff(xo) >= 0)
    # the spike is drawn at its bucket, within one bucket of where it happened
    b = bucket_size(n, 2000)
    assert abs(xo[np.argmax(yo[:, 1])] - x[31_337]) <= b / 1000.0


def test_decimation_orders_min_and_max_as_they_occurred():
    x = np.arange(8.0)
    y = np.array([0, 5, 1, 1, 2, -5, 3, 2], dtype=float)
    xo, yo = minmax_decimate(x, y, 6)  # two buckets of four
    assert xo.tolist() == [0, 3, 4, 7]
    assert yo[:, 0].tolist() == [0, 5, -5, 3]  # min 0 then max 5; then min -5 before max 3


def test_decimation_passes_small_windows_through():
    x = np.arange(10.0)
    y = np.random.default_rng(0).standard_normal((10, 3))
    xo, yo = minmax_decimate(x, y, 2000)
    assert np.array_equal(xo, x) and np.array_equal(yo, y)


def test_decimation_buckets_stay_put_as_the_window_slides():
    rng = np.random.default_rng(1)
    data = rng.standard_normal(20_000)
    x = np.arange(20_000.0)
    b = bucket_size(10_000, 1000)
    a_x, a_y = minmax_decimate(x[0:10_000], data[0:10_000], 1000, first_index=0)
    c_x, c_y = minmax_decimate(x[b : 10_000 + b], data[b : 10_000 + b], 1000, first_index=b)
    # shifting by one bucket drops the first bucket and adds one: the others are identical
    assert np.array_equal(a_x[2:-2], c_x[: a_x.shape[0] - 4])
    assert np.array_equal(a_y[2:-2], c_y[: a_y.shape[0] - 4])


def test_decimation_ignores_nan_and_bucket_size_is_a_power_of_two():
    x = np.arange(5000.0)
    y = np.sin(x / 100)
    y[100:300] = np.nan
    xo, yo = minmax_decimate(x, y, 500)
    assert np.nanmax(yo) == np.nanmax(y) and np.nanmin(yo) == np.nanmin(y)
    for n in (2001, 4000, 65_536, 10**6):
        b = bucket_size(n, 2000)
        assert b & (b - 1) == 0 and (n + 2 * b - 2) // b <= 1000
        assert b == 1 or (n + b - 2) // (b // 2) > 1000  # the smallest such power of two
    with pytest.raises(ValueError):
        minmax_decimate(x, y, 3)


@settings(max_examples=60, deadline=None)
@given(
    y=hnp.arrays(np.float64, st.integers(1, 3000), elements=st.floats(-1e6, 1e6)),
    max_points=st.integers(4, 600),
    first=st.integers(0, 10_000),
)
def test_decimation_property_extremes_and_budget(y, max_points, first):
    x = np.arange(y.shape[0], dtype=float)
    xo, yo = minmax_decimate(x, y, max_points, first_index=first)
    assert xo.shape[0] <= max(max_points, 0) or xo.shape[0] == y.shape[0] <= max_points
    assert yo.max() == y.max() and yo.min() == y.min()
    assert xo[0] == x[0] and xo[-1] == x[-1]


def _buckets_by_hand(rows: np.ndarray, b: int) -> tuple[list[float], list[list[float]]]:
    """Min/max per bucket of ``b`` rows, in order of occurrence: a plain loop."""
    xs, ys = [], []
    for i in range(0, rows.shape[0], b):
        block = rows[i : i + b]
        xs += [block[0, 0], block[-1, 0]]
        pair = []
        for c in range(1, rows.shape[1]):
            col = list(block[:, c])
            lo, hi = min(col), max(col)
            i_lo, i_hi = col.index(lo), col.index(hi)
            pair.append((lo, hi) if i_lo <= i_hi else (hi, lo))
        ys += [[p[0] for p in pair], [p[1] for p in pair]]
    return xs, ys


def test_bucket_cache_matches_a_direct_reduction_while_rows_arrive():
    rng = np.random.default_rng(2)
    buf = RingBuffer(5000, 3)  # wraps several times
    cache = BucketCache(buf, lambda rows: (rows[:, 0], rows[:, 1:]), 2, 16)
    t = 0
    for step in range(400):
        n = int(rng.integers(1, 60))
        buf.extend(np.column_stack((t + np.arange(n), rng.standard_normal((n, 2)))))
        t += n
        if step % 9:
            continue
        t0 = t - 3000.5
        x, y = cache.window(t0)
        _, first = buf.since(t0)
        start = -(-first // 16) * 16  # the first whole bucket in the window
        xr, yr = _buckets_by_hand(buf.latest(buf.total - start), 16)
        assert x.tolist() == xr and y.tolist() == yr


# ----------------------------------------------------------------------------- windows
def test_window_is_clamped_to_2_60_s():
    assert clamp_window(0.5) == WINDOW_MIN_S == 2.0
    assert clamp_window(600) == WINDOW_MAX_S == 60.0
    assert clamp_window(12.5) == 12.5
    assert clamp_window(math.nan) == WINDOW_MAX_S


def _sample(k: int, v: float, **extra) -> wire.Sample:
    return wire.Sample(
        seq=k,
        stamp_ns=T0 + k * 1_000_000,
        position=[0.1 * v],
        velocity=[v],
        torque=[3.0 * v],
        normal_force=[100.0 + k % 7],
        damping_ref=[3.0],
        **extra,
    )


def _estimate(k: int, v: float, damping: float = 3.0, order: int = 2) -> wire.Estimate:
    return wire.Estimate(
        seq=k,
        stamp_ns=T0 + k * 1_000_000,
        damping=[damping],
        torque_est=[2.9 * v],
        forgetting=[0.95],
        weights=[[3.0, 0.1, 0.01][:order]],
        damping_std=[0.1],
        updated=[True],
        config_rev=0,
    )


def _samples(items: list[wire.Sample]) -> SampleBlock:
    (block,), errors = decode_samples([s.to_json() for s in items])
    assert not errors
    return block


def _estimates(items: list[wire.Estimate]) -> EstimateBlock:
    (block,), errors = decode_estimates([e.to_json() for e in items])
    assert not errors
    return block


@functools.cache
def _filler_blocks(k0: int, k1: int) -> tuple[SampleBlock, EstimateBlock]:
    """The samples and estimates ``k0 .. k1 - 1`` of :func:`_fill`, through the wire's JSON and
    decoders, made once per process (tens of thousands of messages are most of a chart test's
    time otherwise); the devices only read them."""
    ks = range(k0, k1)
    samples = _samples([_sample(k, math.sin(k / 200)) for k in ks])
    estimates = _estimates([_estimate(k, math.sin(k / 200)) for k in ks])
    arrays = [samples.seq, samples.stamp_ns, *samples.fields.values()]
    arrays += [estimates.seq, estimates.stamp_ns, estimates.config_rev, estimates.weights]
    for a in [*arrays, *estimates.fields.values()]:
        a.flags.writeable = False  # shared by every test of the process: a write fails
    return samples, estimates


def _fill(dev: DeviceData, n: int, start: int = 0, estimates: bool = True) -> None:
    for k0 in range(start, start + n, 50):
        samples, estimate_block = _filler_blocks(k0, min(k0 + 50, start + n))
        dev.add_samples(samples, 0.0, T0)
        if estimates:
            dev.add_estimates(estimate_block, 0.0)


def test_device_window_selects_the_last_seconds_and_decimates():
    dev = DeviceData("rig1", 1)
    _fill(dev, 30_000)  # 30 s at 1 kHz
    win = dev.window(0, 10.0, 2000)
    assert win.t_end == pytest.approx(29.999)
    for t in (win.s_t, win.e_t, win.w_t):
        assert t[0] >= win.t_end - 10.0 - 1e-9 and t[-1] == pytest.approx(win.t_end)
        assert t.shape[0] <= 2000
    assert win.s_y.shape == (win.s_t.shape[0], 5) and win.e_y.shape == (win.e_t.shape[0], 8)
    assert win.w_y.shape[1] == 2
    # velocity min/max over the window survive decimation
    v = np.sin(np.arange(20_000, 30_000) / 200)
    assert win.s_y[:, 1].max() == pytest.approx(v.max()) and win.s_y[:, 1].min() == pytest.approx(
        v.min()
    )
    short = dev.window(0, 2.0, 5000)  # 2001 rows, within the budget: every one
    assert short.s_t.shape[0] == 2001 and np.all(np.diff(short.s_t) > 0)


def test_estimates_are_joined_with_their_samples():
    dev = DeviceData("rig1", 1)
    _fill(dev, 1000)
    win = dev.window(0, 2.0, 5000)
    tau, tau_est, ref, d, lo, hi, lam, re_d = win.e_y.T
    v = np.sin(np.arange(1000) / 200)
    assert np.allclose(tau, 3.0 * v) and np.allclose(tau_est, 2.9 * v)
    assert np.all(ref == 3.0) and np.all(d == 3.0) and np.allclose(hi - lo, 0.2)
    # an estimate of a sample never seen is not drawn, and counted
    dev.add_estimates(_estimates([_estimate(5000, 0.0)]), 0.0)
    assert dev.counts["unmatched"] == 1


def test_a_jump_back_starts_a_new_session_and_gaps_are_counted():
    dev = DeviceData("rig1", 1)
    _fill(dev, 500)
    dev.add_samples(_samples([_sample(k, 0.0) for k in (600, 601)]), 0.0, T0)  # 500..599 lost
    assert dev.counts["gaps"] == 100
    dev.add_samples(_samples([_sample(0, 0.0)]), 0.0, T0)  # restarted publisher
    assert dev.counts["sessions"] == 1 and len(dev.samples) == 1


def test_readouts_nrmse_and_damping_error():
    dev = DeviceData("rig1", 1)
    _fill(dev, 5000)
    r = dev.readouts(0, 5.0)
    tau = 3.0 * np.sin(np.arange(5000) / 200)
    expected = 100 * np.sqrt(np.mean((tau - tau * 2.9 / 3.0) ** 2)) / np.ptp(tau)
    assert r.nrmse == pytest.approx(expected)
    assert r.damping_err_mean == pytest.approx(0.0) and r.damping == 3.0
    assert r.weights == (3.0, 0.1)


def test_nrmse_and_damping_error_against_hand_computation():
    m = np.array([0.0, 1.0, 2.0, 3.0])
    e = np.array([0.1, 0.9, 2.2, 2.8])
    rms = math.sqrt((0.01 + 0.01 + 0.04 + 0.04) / 4)
    assert nrmse_percent(m, e) == pytest.approx(100 * rms / 3.0)
    assert math.isnan(nrmse_percent(np.ones(4), e))
    mean, worst = damping_error_percent(np.array([3.3, 2.7, 1.0]), np.array([3.0, 3.0, 0.0]))
    assert mean == pytest.approx(10.0) and worst == pytest.approx(10.0)


def test_the_damping_error_leaves_out_a_reference_near_zero():
    """eq. 31 with a0 = 0 (typed on the page) crosses D_d = 0: a relative error against a
    D_d of 1e-20 read 1e25 %, swamping the window's mean; such samples are not counted."""
    ref = np.array([3.0, 3.0, 1e-20, 0.01, 0.5])
    est = np.array([3.3, 2.7, 1.0, 1.0, 0.55])
    mean, worst = damping_error_percent(est, ref)
    assert mean == pytest.approx(10.0) and worst == pytest.approx(10.0)
    assert all(math.isnan(x) for x in damping_error_percent(np.ones(3), np.full(3, 1e-9)))


def test_order_change_restarts_the_coefficient_chart():
    dev = DeviceData("rig1", 1)
    _fill(dev, 2000)
    dev.add_samples(_samples([_sample(k, 0.5) for k in range(2000, 2100)]), 0.0, T0)
    dev.add_estimates(_estimates([_estimate(k, 0.5, order=3) for k in range(2000, 2100)]), 0.0)
    win = dev.window(0, 10.0, 5000)
    assert win.w_y.shape[1] == 3
    assert win.w_t[0] == pytest.approx(2.0)  # only the rows of the current order


# ----------------------------------------------------------------------------- model
def test_model_ingest_files_decoded_messages_and_rejects_bad_payloads():
    model = DashboardModel()
    status = wire.Status("sim", "rig1", T0, 1, 1000.0, {"dropped": 0}, 1.0)
    batch = [
        ("vdamp/rig1/status", status.to_json()),
        *((wire.sample_key("rig1"), _sample(k, 0.1).to_json()) for k in range(10)),
        *((wire.estimate_key("rig1"), _estimate(k, 0.1).to_json()) for k in range(10)),
        (
            "vdamp/rig1/sample",
            b'{"seq": 10, "stamp_ns": 1, "position": [true], "velocity": [0], "torque": [0]}',
        ),
        ("vdamp/rig1/sim/excitation", b'{"amplitude": 0.3}'),  # not drawn, not an error
        ("vdamp/rig1/reference", wire.Reference("constant", {"value": 4.0}).to_json()),
    ]
    model.ingest(batch)
    dev = model.devices["rig1"]
    assert dev.counts["samples"] == 10 and dev.counts["estimates"] == 10
    assert len(dev.estimates) == 10
    assert model.rejected == 1 and "position[0]" in model.last_error
    assert "sim" in model.status_of("rig1")
    assert model.references["rig1"].message.params["value"] == 4.0
    assert model.device_names() == ["rig1"]


def test_model_status_before_samples_and_a_change_of_joints():
    model = DashboardModel()
    status = wire.Status("estimator", "arm", T0, 1, 0.0, {}, 1.0)
    model.ingest([("vdamp/arm/status", status.to_json())])
    assert model.device_names() == ["arm"] and "estimator" in model.status_of("arm")
    two = wire.Sample(0, T0, [0.0, 0.0], [0.0, 0.0], [0.0, 0.0])
    model.ingest([("vdamp/arm/sample", two.to_json())])
    assert model.devices["arm"].joints == 2 and "estimator" in model.status_of("arm")
    three = wire.Sample(1, T0 + 1, [0.0] * 3, [0.0] * 3, [0.0] * 3)
    model.ingest([("vdamp/arm/sample", three.to_json())])
    assert model.devices["arm"].joints == 3 and model.devices["arm"].counts["sessions"] == 1
