"""The RLS estimator against an independent per-sample implementation, batch LS and invariants."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from estimator import DampingEstimator, EstimatorParams


def plain_paper_rls(vel, tau, p: EstimatorParams):
    """Eqs. 4-6, 11-14, 17-21 written out as printed, one sample at a time, with beta^-1."""
    n = p.order
    w = np.full(n, p.w0)
    P = np.eye(n) * p.p0
    sigma = p.sigma0
    D, W, LAM, ERR = [], [], [], []
    for x, y in zip(vel, tau, strict=True):
        v = np.array([x ** (2 * j - 1) for j in range(1, n + 1)])  # eq. 4
        vp = np.array([(2 * j - 1) * x ** (2 * j - 2) for j in range(1, n + 1)])  # eq. 6
        eps = y - v @ w  # eq. 11
        sigma = p.lambda_c * sigma + eps**2  # eq. 21
        L = -np.round(p.rho * eps**2 / sigma)  # eq. 20
        lam = p.lambda_min + (1 - p.lambda_min) * 2.0**L  # eq. 19
        r = v @ P @ v  # eq. 12
        k = P @ v / (1 + r)  # eq. 13
        w = w + k * eps  # eq. 14
        beta = lam - (1 - lam) / r if r > 0 else 1.0  # eq. 18
        P = (np.eye(n) - np.outer(P @ v, v) / (1 / beta + r)) @ P + p.delta * np.eye(n)  # eq. 17
        D.append(vp @ w)  # eq. 5
        W.append(w.copy())
        LAM.append(lam)
        ERR.append(eps)
    return np.array(D), np.array(W), np.array(LAM), np.array(ERR), P


def excitation(T: int, seed: int, damping: float = 3.0):
    rng = np.random.default_rng(seed)
    t = np.arange(T) / 1000.0
    vel = 1.5 * np.sin(2 * np.pi * 0.7 * t) + 0.8 * np.sin(2 * np.pi * 1.9 * t + 1.0)
    tau = damping * vel + 0.05 * vel**3 + 0.3 * np.tanh(vel / 0.02) + rng.normal(0, 0.01, T)
    return vel, tau


@pytest.mark.parametrize("order", [1, 2, 3])
def test_paper_variant_equals_plain_implementation(order):
    vel, tau = excitation(3000, seed=order)
    p = EstimatorParams(variant="paper", order=order)
    D, W, LAM, ERR, P = plain_paper_rls(vel, tau, p)
    est = DampingEstimator(p)
    out = est.run(vel, tau)
    np.testing.assert_allclose(out.damping, D, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(out.weights, W, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(out.forgetting, LAM, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out.error, ERR, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(est.covariance[0], P, rtol=1e-9, atol=1e-9)
    assert out.updated.all()


def test_damping_is_slope_of_the_polynomial():
    """Eq. 5: D = v'^T w is the derivative of v^T w with respect to the velocity."""
    vel, tau = excitation(2000, seed=3)
    out = DampingEstimator(EstimatorParams(order=3, variant="paper")).run(vel, tau)
    w = out.weights[-1]
    x, h = vel[-1], 1e-6

    def poly(z):
        return w[0] * z + w[1] * z**3 + w[2] * z**5

    assert out.damping[-1] == pytest.approx((poly(x + h) - poly(x - h)) / (2 * h), rel=1e-7)
    assert out.torque_est[-1] == pytest.approx(poly(x), rel=1e-12)


@pytest.mark.parametrize("variant", ["paper", "robust"])
def test_no_forgetting_approaches_batch_least_squares(variant):
    """lambda_min = 1, delta = 0: plain RLS, whose solution tends to eq. 10 as P(0) grows."""
    vel, tau = excitation(20000, seed=5)
    p = EstimatorParams(
        variant=variant, order=2, lambda_min=1.0, delta=0.0, p0=1e8, outlier=0.0, v_hold=0
    )
    out = DampingEstimator(p).run(vel, tau)
    V = np.column_stack([vel, vel**3])
    w_ls = np.linalg.solve(V.T @ V, V.T @ tau)  # eq. 10
    np.testing.assert_allclose(out.weights[-1], w_ls, rtol=1e-6)
    assert np.all(out.forgetting == 1.0)


@pytest.mark.parametrize("variant", ["paper", "robust"])
def test_joints_equal_independent_single_joint_runs(variant):
    J = 4
    cols = [excitation(2500, seed=10 + j, damping=1.0 + j) for j in range(J)]
    vel = np.column_stack([c[0] for c in cols])
    tau = np.column_stack([c[1] for c in cols])
    p = EstimatorParams(variant=variant)
    multi = DampingEstimator(p, joints=J).run(vel, tau)
    for j in range(J):
        single = DampingEstimator(p, joints=1).run(vel[:, j], tau[:, j])
        np.testing.assert_array_equal(multi.damping[:, j], single.damping)
        np.testing.assert_array_equal(multi.weights[:, j], single.weights)
        np.testing.assert_array_equal(multi.damping_std[:, j], single.damping_std)


def test_update_equals_run_and_run_continues_state():
    vel, tau = excitation(1000, seed=7)
    a = DampingEstimator()
    stepped = np.array([a.update(v, t).damping[0] for v, t in zip(vel, tau, strict=True)])
    b = DampingEstimator()
    first = b.run(vel[:400], tau[:400]).damping
    second = b.run(vel[400:], tau[400:]).damping
    np.testing.assert_array_equal(stepped, np.concatenate([first, second]))


@pytest.mark.parametrize("variant", ["paper", "robust"])
def test_tracks_constant_damping(variant):
    vel, _ = excitation(20000, seed=1)
    tau = 3.0 * vel + np.random.default_rng(2).normal(0, 0.01, vel.size)
    out = DampingEstimator(EstimatorParams(variant=variant)).run(vel, tau)
    moving = np.abs(vel[10000:]) > 0.3
    assert np.median(np.abs(out.damping[10000:][moving] - 3.0)) < 0.05


def test_reset_and_live_parameter_change():
    vel, tau = excitation(3000, seed=4)
    est = DampingEstimator()
    est.run(vel, tau)
    w_before = est.weights
    assert est.set_params(lambda_min=0.98) is False
    np.testing.assert_array_equal(est.weights, w_before)  # state kept
    assert est.params.lambda_min == 0.98
    with pytest.raises(ValueError, match="lambda_min"):
        est.set_params(lambda_min=1.5)
    assert est.params.lambda_min == 0.98  # last valid parameters kept
    assert est.set_params(order=3) is True
    assert est.weights.shape == (1, 3)
    np.testing.assert_array_equal(est.weights, np.ones((1, 3)))
    est.run(vel, tau)
    est.reset()
    np.testing.assert_array_equal(est.covariance[0], np.eye(3) * 1e3)


def hold_signal(seconds_moving=10.0, seconds_held=5.0):
    """Manual-like motion, then the hand holds the link: velocity decays to ~1e-6 rad/s."""
    vel, tau = excitation(int(seconds_moving * 1000), seed=9)
    T = int(seconds_held * 1000)
    rng = np.random.default_rng(11)
    held_v = vel[-1] * np.exp(-np.arange(T) / 10.0) + rng.normal(0, 1e-6, T)
    held_tau = 0.2 + rng.normal(0, 0.01, T)  # stiction holds a small torque
    return np.concatenate([vel, held_v]), np.concatenate([tau, held_tau]), vel.size


def test_paper_variant_winds_up_when_held_and_robust_does_not():
    vel, tau, start = hold_signal()
    paper = DampingEstimator(EstimatorParams(variant="paper")).run(vel, tau)
    robust_est = DampingEstimator(EstimatorParams(variant="robust"))
    robust = robust_est.run(vel, tau)
    # the printed algorithm's covariance grows by 1/lambda per held sample (estimator/rls.py)
    assert np.nanmax(np.abs(paper.damping[start:])) > 1e3 or not np.isfinite(paper.damping).all()
    held = robust.damping[start:]
    assert np.isfinite(held).all()
    assert held.min() > 0.5 and held.max() < 10.0
    p = robust_est.params
    # checked before each update, so one forgetting step may overshoot by 1/lambda
    assert np.trace(robust_est.covariance[0]) <= p.p_max / p.lambda_min + p.order * p.delta


def test_robust_rejects_nan_and_spikes_without_touching_state():
    vel, tau = excitation(3000, seed=12)
    est = DampingEstimator()
    est.run(vel, tau)
    w, P, s = est.weights, est.covariance, est.sigma
    bad = est.run(np.array([np.nan, 1.0, np.inf, 2e3]), np.array([1.0, np.nan, 1.0, 1.0]))
    assert not bad.updated.any()
    assert np.isfinite(bad.damping).all() and np.isfinite(bad.damping_std).all()
    np.testing.assert_array_equal(est.weights, w)
    np.testing.assert_array_equal(est.covariance, P)
    np.testing.assert_array_equal(est.sigma, s)
    good = est.update(vel[-1], tau[-1])
    reference = DampingEstimator()
    reference.run(vel, tau)  # the same stream without the bad samples
    expected = reference.update(vel[-1], tau[-1])
    assert good.updated[0]
    assert good.damping[0] == expected.damping[0]


def test_robust_outlier_clipping_bounds_a_torque_spike():
    vel, _ = excitation(6000, seed=13)
    tau = 3.0 * vel + np.random.default_rng(3).normal(0, 0.01, vel.size)
    tau_spiky = tau.copy()
    tau_spiky[5000] += 50.0
    clean = DampingEstimator().run(vel, tau).damping
    spiky = DampingEstimator().run(vel, tau_spiky).damping
    paper = DampingEstimator(EstimatorParams(variant="paper")).run(vel, tau_spiky).damping
    robust_dev = np.max(np.abs(spiky[5000:5100] - clean[5000:5100]))
    paper_dev = np.max(np.abs(paper[5000:5100] - clean[5000:5100]))
    assert robust_dev < 0.2 * paper_dev


def test_uncertainty_shrinks_with_information_and_is_finite():
    vel, tau = excitation(5000, seed=14)
    out = DampingEstimator().run(vel, tau)
    assert np.isfinite(out.damping_std).all() and (out.damping_std >= 0).all()
    assert np.median(out.damping_std[-1000:]) < np.median(out.damping_std[:20])


def test_shapes_and_input_errors():
    est = DampingEstimator(EstimatorParams(order=2), joints=3)
    out = est.run(np.zeros((5, 3)) + 1.0, np.ones((5, 3)))
    assert out.damping.shape == (5, 3) and out.weights.shape == (5, 3, 2)
    one = est.update(np.ones(3), np.ones(3))
    assert one.damping.shape == (3,) and one.weights.shape == (3, 2)
    with pytest.raises(ValueError, match="joints"):
        est.update(np.ones(2), np.ones(2))
    with pytest.raises(ValueError, match="shapes"):
        est.run(np.ones((5, 3)), np.ones((4, 3)))
    with pytest.raises(ValueError, match="joints"):
        DampingEstimator(joints=0)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    scale=st.floats(1e-4, 20.0),
    hold_fraction=st.floats(0.0, 0.9),
    lambda_min=st.floats(0.5, 1.0),
    delta=st.floats(0.0, 0.01),
    order=st.integers(1, 4),
)
def test_covariance_stays_symmetric_positive_definite(
    seed, scale, hold_fraction, lambda_min, delta, order
):
    """Robust variant: P is SPD and finite after any mix of motion, holds, spikes and NaN."""
    rng = np.random.default_rng(seed)
    T = 1500
    vel = scale * rng.standard_normal(T).cumsum() / 30.0
    vel[rng.random(T) < hold_fraction] *= 1e-7  # held still / reversals
    tau = 3.0 * vel + 0.4 * np.sign(vel) + rng.normal(0, 0.02, T)
    spikes = rng.random(T) < 0.01
    tau[spikes] += rng.normal(0, 100.0, spikes.sum())
    tau[rng.random(T) < 0.005] = np.nan
    p = EstimatorParams(lambda_min=lambda_min, delta=delta, order=order)
    est = DampingEstimator(p)
    out = est.run(vel, tau)
    P = est.covariance[0]
    assert np.isfinite(P).all()
    np.testing.assert_array_equal(P, P.T)
    assert np.linalg.eigvalsh(P).min() > 0
    assert np.isfinite(out.damping).all()


def test_state_round_trip_continues_exactly_and_bad_state_is_refused():
    vel, tau = excitation(2000, seed=21)
    a = DampingEstimator(joints=1)
    a.run(vel[:1000], tau[:1000])
    saved = a.get_state()
    b = DampingEstimator(joints=1)
    b.set_state(saved)
    np.testing.assert_array_equal(
        a.run(vel[1000:], tau[1000:]).damping, b.run(vel[1000:], tau[1000:]).damping
    )
    c = DampingEstimator(joints=1)
    c.set_state(**{k: np.asarray(v) for k, v in saved.to_dict().items()})
    np.testing.assert_array_equal(c.covariance, saved.covariance)
    before = c.get_state()
    with pytest.raises(ValueError, match="covariance"):
        c.set_state(
            weights=saved.weights,
            covariance=np.eye(3)[None],
            sigma=saved.sigma,
            last_v=saved.last_v,
        )
    with pytest.raises(ValueError, match="sigma"):
        c.set_state(
            weights=saved.weights, covariance=saved.covariance, sigma=[0.0], last_v=saved.last_v
        )
    np.testing.assert_array_equal(c.weights, before.weights)


@pytest.mark.parametrize("variant", ["paper", "robust"])
def test_last_peak_and_finiteness_come_from_the_kernel(variant):
    """``last_peak`` is the largest |output| the service would have to bound, and
    ``state_is_finite`` what summing the state says, both without looking at the arrays."""
    rng = np.random.default_rng(3)
    v = rng.normal(0, 1, (400, 3))
    est = DampingEstimator(EstimatorParams(variant=variant, order=3), joints=3)
    out = est.run(v, 2 * v + rng.normal(0, 0.05, v.shape))
    peak = max(
        np.abs(x).max()
        for x in (out.damping, out.torque_est, out.weights, out.error, out.damping_std)
    )
    assert est.last_peak == peak
    assert est.state_is_finite()
    one = est.update(v[0], 2 * v[0])
    assert est.last_peak == max(
        np.abs(x).max()
        for x in (one.damping, one.torque_est, one.weights, one.error, one.damping_std)
    )
    est.update([np.nan, 0.1, 0.2], [1.0, 1.0, 1.0])
    if variant == "paper":  # NaN gets into the state and the outputs
        assert est.last_peak == np.inf and not est.state_is_finite()
        est.reset()
        assert est.state_is_finite()
    else:  # rejected: the state is untouched
        assert np.isfinite(est.last_peak) and est.state_is_finite()
