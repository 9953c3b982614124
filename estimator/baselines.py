r"""Baseline estimators for ``vdamp bench paper``: what the paper's algorithm is compared with.

All fit the same odd polynomial (eq. 4) and report the damping of eq. 5.

- :func:`ef_rls` with ``variable=False``: plain RLS with a constant exponential forgetting
  factor :math:`\lambda` (Ljung, *System Identification*, eq. 11.63):

  .. math::

      k = \frac{P v}{\lambda + v^T P v}, \quad \hat w \leftarrow \hat w + k\,\epsilon, \quad
      P \leftarrow \frac{1}{\lambda}\left(P - \frac{P v v^T P}{\lambda + v^T P v}\right)

- :func:`ef_rls` with ``variable=True``: the same exponential forgetting with the paper's
  variable forgetting factor (eqs. 19-21) but without the directional part (eqs. 17-18).
- :func:`sliding_window_ls`: the batch least-squares solution (eq. 10) over the last ``window``
  samples, recomputed at every sample from running sums of :math:`V^T V` and
  :math:`V^T \tau_d`.
"""

from __future__ import annotations

import numba
import numpy as np
import numpy.typing as npt

from estimator.params import EstimatorParams


def _regressors(vel: np.ndarray, order: int) -> tuple[np.ndarray, np.ndarray]:
    j = np.arange(1, order + 1)
    v = vel[:, None] ** (2 * j - 1)  # eq. 4
    vp = (2 * j - 1) * vel[:, None] ** (2 * j - 2)  # eq. 6
    return v, vp


@numba.njit(cache=True)
def _ef_kernel(V, tau, w, P, lam_const, variable, lambda_min, lambda_c, rho, sigma0, out_w):
    T, n = V.shape
    sigma = sigma0
    pv = np.empty(n)
    for i in range(T):
        v = V[i]
        pred = 0.0
        for a in range(n):
            pred += v[a] * w[a]
        eps = tau[i] - pred
        lam = lam_const
        if variable:
            sigma = lambda_c * sigma + eps * eps
            lam = lambda_min + (1.0 - lambda_min) * 2.0 ** (-np.rint(rho * eps * eps / sigma))
        den = lam
        for a in range(n):
            acc = 0.0
            for b in range(n):
                acc += P[a, b] * v[b]
            pv[a] = acc
            den += v[a] * acc
        for a in range(n):
            w[a] += pv[a] / den * eps
        for a in range(n):
            for b in range(n):
                P[a, b] = (P[a, b] - pv[a] * pv[b] / den) / lam
        out_w[i] = w


def ef_rls(
    velocity: npt.ArrayLike,
    torque: npt.ArrayLike,
    params: EstimatorParams | None = None,
    variable: bool = False,
    lam: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Exponential-forgetting RLS; returns ``(damping, weights)`` for a single joint.

    ``lam`` is the constant factor (default ``params.lambda_min``); with ``variable`` the factor
    follows eqs. 19-21 with ``params``' lambda_min, lambda_c, rho and sigma0. ``params``
    defaults to the paper's settings with its ``n = 2`` (``EstimatorParams(order=2)``).
    """
    p = params or EstimatorParams(order=2)
    vel = np.asarray(velocity, dtype=np.float64)
    tau = np.asarray(torque, dtype=np.float64)
    V, Vp = _regressors(vel, p.order)
    w = np.full(p.order, p.w0)
    P = np.eye(p.order) * p.p0
    out_w = np.empty_like(V)
    lam_c = p.lambda_min if lam is None else float(lam)
    _ef_kernel(V, tau, w, P, lam_c, variable, p.lambda_min, p.lambda_c, p.rho, p.sigma0, out_w)
    return (Vp * out_w).sum(axis=1), out_w


def sliding_window_ls(
    velocity: npt.ArrayLike, torque: npt.ArrayLike, window: int, order: int = 2
) -> tuple[np.ndarray, np.ndarray]:
    """Batch LS (eq. 10) over the last ``window`` samples at each sample: ``(damping, weights)``.

    Samples before the first full window use what is there; a singular window (no motion)
    carries the previous solution forward.
    """
    vel = np.asarray(velocity, dtype=np.float64)
    tau = np.asarray(torque, dtype=np.float64)
    V, Vp = _regressors(vel, order)
    outer = V[:, :, None] * V[:, None, :]
    rhs = V * tau[:, None]
    zero_a = np.zeros((1, order, order))
    zero_b = np.zeros((1, order))
    ca = np.concatenate([zero_a, np.cumsum(outer, axis=0)])
    cb = np.concatenate([zero_b, np.cumsum(rhs, axis=0)])
    idx = np.arange(1, len(vel) + 1)
    lo = np.maximum(idx - window, 0)
    A = ca[idx] - ca[lo]
    b = cb[idx] - cb[lo]
    # Tikhonov term far below the data's scale keeps empty windows solvable.
    A = A + 1e-9 * np.eye(order)
    w = np.linalg.solve(A, b[:, :, None])[:, :, 0]
    return (Vp * w).sum(axis=1), w
