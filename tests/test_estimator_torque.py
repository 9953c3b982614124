"""The robust variant's torque prediction (estimator.rls, "Torque prediction").

A second recursion, eqs. 11-21 on h = (phidot, sign phidot), gives ``torque_est``; the damping
stays the order-1 model's slope. Held against a plain per-sample transcription, and against the
paper variant's torque NRMSE (eq. 30) on the simulated rig, on seeds no default was chosen on.
"""

from __future__ import annotations

import numpy as np
import pytest

from estimator import DampingEstimator, EstimatorParams, nrmse
from vdamp_dash.bench import accuracy


def plain_torque_model(vel, tau, p: EstimatorParams):
    """Eqs. 11-21 on h = (v, sign v), one sample at a time, with beta^-1, plus the robust
    variant's error clip (safeguard 4), bounded trace (3) and sigma floor (5)."""
    w = np.full(2, p.w0)
    P = np.eye(2) * p.p0
    sigma = p.sigma0
    out = []
    for x, y in zip(vel, tau, strict=True):
        h = np.array([x, np.sign(x)])
        eps = y - h @ w  # eq. 11
        bound = p.outlier * np.sqrt((1 - p.lambda_c) * sigma)
        eps = min(max(eps, -bound), bound)
        sigma = max(p.lambda_c * sigma + eps**2, 1e-300)  # eq. 21
        L = -np.round(p.rho * eps**2 / sigma)  # eq. 20
        lam = p.lambda_min + (1 - p.lambda_min) * 2.0**L  # eq. 19
        r = h @ P @ h  # eq. 12
        w = w + P @ h / (1 + r) * eps  # eqs. 13-14
        if np.trace(P) > p.p_max:
            lam = 1.0
        beta = lam - (1 - lam) / r if r > 0 else 1.0  # eq. 18
        P = (np.eye(2) - np.outer(P @ h, h) / (1 / beta + r)) @ P + p.delta * np.eye(2)  # eq. 17
        out.append(h @ w)
    return np.array(out)


def test_torque_estimate_equals_plain_transcription():
    rng = np.random.default_rng(5)
    t = np.arange(4000) / 1000.0
    vel = 1.2 * np.sin(2 * np.pi * 0.8 * t) + 0.05 * rng.normal(size=t.size)
    vel[1500:1800] = 0.0  # held: h = 0, only delta I is added
    tau = 2.5 * vel + 0.4 * np.sign(vel) + rng.normal(0, 0.02, t.size)
    p = EstimatorParams()
    out = DampingEstimator(p).run(vel, tau)
    np.testing.assert_allclose(out.torque_est, plain_torque_model(vel, tau, p), atol=1e-9)
    # the damping is the order-1 model's chord tau / v, not the torque model's slope
    est = DampingEstimator(p)
    out = est.run(vel, tau)
    slope, offset = est.get_state().torque[0, :2]
    assert abs(slope - 2.5) < 0.1 and abs(offset - 0.4) < 0.05
    assert out.damping[-1] > slope + 0.1


def test_torque_model_follows_the_coulomb_plateau_in_the_dead_zone():
    """Slow samples (|v| < v_hold) update the torque model though not the damping."""
    t = np.arange(6000) / 1000.0
    vel = 0.05 * np.sin(2 * np.pi * 0.5 * t)  # all below v_hold = 0.15
    tau = 3.0 * vel + 0.5 * np.sign(vel)
    out = DampingEstimator(EstimatorParams()).run(vel, tau)
    assert not out.updated.any()
    np.testing.assert_allclose(out.damping, 1.0)  # w(0): the damping stays put
    late = slice(2000, None)
    assert np.abs(out.torque_est[late] - tau[late]).max() < 0.05 * np.abs(tau).max()


def test_state_round_trip_carries_the_torque_model():
    rng = np.random.default_rng(3)
    vel = np.sin(np.arange(2000) / 150.0)
    tau = 2.0 * vel + 0.3 * np.sign(vel) + rng.normal(0, 0.01, vel.size)
    a = DampingEstimator()
    a.run(vel[:1000], tau[:1000])
    saved = a.get_state()
    assert saved.torque is not None and saved.torque.shape == (1, 6)
    b = DampingEstimator()
    b.set_state(**{k: np.asarray(v) for k, v in saved.to_dict().items()})
    np.testing.assert_array_equal(
        a.run(vel[1000:], tau[1000:]).torque_est, b.run(vel[1000:], tau[1000:]).torque_est
    )
    bad = saved.torque.copy()
    bad[0, 5] = 0.0
    with pytest.raises(ValueError, match="torque"):
        b.set_state(
            weights=saved.weights,
            covariance=saved.covariance,
            sigma=saved.sigma,
            last_v=saved.last_v,
            torque=bad,
        )
    with pytest.raises(ValueError, match="torque"):
        b.set_state(
            weights=saved.weights,
            covariance=saved.covariance,
            sigma=saved.sigma,
            last_v=saved.last_v,
            torque=np.zeros((1, 5)),
        )


@pytest.mark.parametrize("name", ["eq31", "holds", "mismatch 1 steps"])
def test_torque_nrmse_no_worse_than_the_paper_variant(name):
    """Issue 21's target on the simulated rig (seed 23: not one the defaults were chosen on)."""
    sc = {s.name: s for s in accuracy.scenarios(accuracy.HELDOUT_MISMATCH[:1])}[name]
    r = accuracy.simulate_scenario(sc, accuracy.HELDOUT_RIGS["default"], 23, 20.0)
    vel, tau = r.velocity[:, 0], r.torque[:, 0]
    robust = DampingEstimator(EstimatorParams()).run(vel, tau).torque_est
    paper = DampingEstimator(EstimatorParams(variant="paper", order=2)).run(vel, tau).torque_est
    assert nrmse(tau, robust) < nrmse(tau, paper)
