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
