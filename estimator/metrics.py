"""Accuracy measures used by the paper and the benchmarks."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


def nrmse(measured: npt.ArrayLike, estimated: npt.ArrayLike) -> float:
    r"""Normalised root-mean-square error of eq. 30, in percent.

    .. math::

        NRMSE = \frac{100}{\max(\tau_d) - \min(\tau_d)} \sqrt{\frac{1}{m}\,\epsilon^T \epsilon},
        \qquad \epsilon = \tau_d - \hat\tau_d

    normalised by the range of the *measured* signal, as in eq. 30. Non-finite pairs are ignored.
    """
    y = np.asarray(measured, dtype=np.float64).ravel()
    yh = np.asarray(estimated, dtype=np.float64).ravel()
    if y.shape != yh.shape:
        raise ValueError(f"measured and estimated: shapes differ, {y.shape} and {yh.shape}")
    ok = np.isfinite(y) & np.isfinite(yh)
    if ok.sum() < 2:
        raise ValueError("measured: fewer than two finite samples")
    y, yh = y[ok], yh[ok]
    span = float(y.max() - y.min())
    if span <= 0.0:
        raise ValueError("measured: the signal is constant, its range is zero")
    return 100.0 * float(np.sqrt(np.mean((y - yh) ** 2))) / span


def damping_error_stats(
    estimate: npt.ArrayLike, reference: npt.ArrayLike, mask: npt.ArrayLike | None = None
) -> dict[str, float]:
    """Relative damping error ``|D_est - D_ref| / D_ref`` in percent: median, p95, max.

    ``mask`` selects the samples to count (e.g. where the rig can physically produce the
    reference and the link moves); non-finite values are ignored.
    """
    d = np.asarray(estimate, dtype=np.float64).ravel()
    ref = np.asarray(reference, dtype=np.float64).ravel()
    ok = np.isfinite(d) & np.isfinite(ref) & (ref > 0)
    if mask is not None:
        ok &= np.asarray(mask, dtype=bool).ravel()
    if not ok.any():
        raise ValueError("no sample to compare: the mask selects nothing")
    rel = 100.0 * np.abs(d[ok] - ref[ok]) / ref[ok]
    return {
        "median": float(np.median(rel)),
        "p95": float(np.percentile(rel, 95)),
        "max": float(rel.max()),
        "count": int(ok.sum()),
    }
