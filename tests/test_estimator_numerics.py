"""Numerics of the estimator kernel at the edges of float64 (issue 21, item 3).

Each case failed before the fix: an indefinite P with c = 1 at r <= 0 (the paper variant went
1e14 -> inf -> NaN), subnormal r (velocities of 1e-162..1e-154 rad/s) overflowing c to -inf in
every variant, and exactly-zero error for long (sigma underflows to 0, eq. 20 divides 0 by 0).
"""

from __future__ import annotations

import numpy as np
import pytest

from estimator import DampingEstimator, EstimatorParams
from estimator.params import VARIANTS


def _moving(T: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = np.arange(T) / 1000.0
    vel = 1.2 * np.sin(2 * np.pi * 0.6 * t) + 0.5 * np.sin(2 * np.pi * 1.7 * t)
    return vel, 3.0 * vel + rng.normal(0, 0.01, T)


def _finite(out) -> bool:
    return all(
        np.isfinite(a).all()
        for a in (out.damping, out.torque_est, out.weights, out.error, out.damping_std)
    )


def test_indefinite_covariance_uses_eq17_with_beta_one():
    """r <= 0 is eq. 18's second case, beta = 1: P - P v v^T P / (1 + r) (not c = 1)."""
    p = EstimatorParams(variant="paper", order=2, delta=0.0)
    est = DampingEstimator(p)
    P = np.array([[[-0.5, 0.0], [0.0, 0.1]]])  # indefinite: r = -0.4 at v = [1, 1]
    est.set_state(weights=[[1.0, 0.0]], covariance=P, sigma=[1.0], last_v=[0.0])
    x = 1.0
    est.update(x, 3.0)
    v = np.array([x, x**3])
    pv = P[0] @ v
    r = v @ pv
    assert r < 0
    expected = P[0] - np.outer(pv, pv) / (1.0 + r)
    np.testing.assert_allclose(est.covariance[0], expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("speed", [1e-162, 1e-158, 1e-155, 5e-324, 0.0, -1e-160])
def test_tiny_and_zero_velocities_stay_finite(variant, speed):
    vel, tau = _moving(3000)
    est = DampingEstimator(EstimatorParams(variant=variant))
    est.run(vel, tau)
    tiny = np.full(200, speed)
    out = est.run(tiny, np.full(200, 0.05))
    assert _finite(out)
    assert est.state_is_finite()
    again = est.run(vel, tau)  # and it goes on estimating afterwards
    assert _finite(again) and est.state_is_finite()


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("lambda_c", [0.95, 0.4])
def test_long_exactly_zero_error_stays_finite(variant, lambda_c):
    """20 s of v = 0 and tau = 0: sigma decays by lambda_c per sample through the subnormals
    (to exactly 0 with lambda_c < 0.5, where eq. 20's rho eps^2 / sigma is 0 / 0)."""
    vel, tau = _moving(2000)
    est = DampingEstimator(EstimatorParams(variant=variant, w0=0.0, lambda_c=lambda_c))
    zeros = np.zeros(20_000)
    out = est.run(zeros, zeros)
    assert _finite(out) and np.isfinite(out.forgetting).all()
    again = est.run(vel, tau)
    assert _finite(again) and est.state_is_finite()


def test_paper_variant_from_an_indefinite_covariance_follows_the_printed_equations():
    """Eqs. 11-21 transcribed with beta^-1 (eq. 18: beta = 1 where r <= 0), from a state with
    an indefinite P, against the kernel: the same numbers sample by sample."""
    p = EstimatorParams(variant="paper", order=2)
    P = np.array([[-0.3, 0.05], [0.05, 0.2]])
    w = np.array([2.0, 0.1])
    sigma = 0.5
    est = DampingEstimator(p)
    est.set_state(weights=w[None], covariance=P[None], sigma=[sigma], last_v=[0.0])
    vel, tau = _moving(400, seed=3)
    out = est.run(vel, tau)
    rs = []
    for i, (x, y) in enumerate(zip(vel, tau, strict=True)):
        v = np.array([x, x**3])  # eq. 4
        eps = y - v @ w  # eq. 11
        sigma = p.lambda_c * sigma + eps**2  # eq. 21
        lam = p.lambda_min + (1 - p.lambda_min) * 2.0 ** -np.round(p.rho * eps**2 / sigma)
        r = v @ P @ v  # eq. 12
        rs.append(r)
        w = w + P @ v / (1 + r) * eps  # eqs. 13-14
        beta = lam - (1 - lam) / r if r > 0 else 1.0  # eq. 18
        P = (np.eye(2) - np.outer(P @ v, v) / (1 / beta + r)) @ P + p.delta * np.eye(2)  # eq. 17
        np.testing.assert_allclose(out.weights[i], w, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(out.damping[i], w[0] + 3 * w[1] * x**2, rtol=1e-8)  # eq. 5
    assert min(rs) < 0  # the r <= 0 branch was taken
    np.testing.assert_allclose(est.covariance[0], P, rtol=1e-8, atol=1e-10)
