r"""Identification of the friction damper model by batch least squares (eqs. 10, 23, 28-30).

The damper's dissipation torque is modelled as (eq. 23)

.. math::

    \tau_c(\dot\phi, F_n) = C_p \dot\phi + C_a F_n \dot\phi + \mu_p\, \mathrm{sign}(\dot\phi)
        + \mu_a F_n\, \mathrm{sign}(\dot\phi)

which is linear in :math:`w = [C_p, C_a, \mu_p, \mu_a]^T` (eq. 28) with regressor
:math:`v = [\dot\phi, F_n\dot\phi, \mathrm{sign}(\dot\phi), F_n\,\mathrm{sign}(\dot\phi)]^T`
(eq. 29), so :math:`\hat w = (V^T V)^{-1} V^T \tau_d` (eq. 10), solved with ``numpy.linalg.lstsq``
(an orthogonal factorisation, better conditioned than forming :math:`V^T V`). The model's accuracy
at each force level is the NRMSE of eq. 30 (Table II).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from estimator.metrics import nrmse


@dataclass(frozen=True)
class FrictionFit:
    """Table I (``C_p``, ``C_a``, ``mu_p``, ``mu_a``) and Table II (``nrmse_by_force``)."""

    C_p: float  # N·m·s/rad
    C_a: float  # m·s/rad
    mu_p: float  # N·m
    mu_a: float  # m
    nrmse: float  # % over all samples
    nrmse_by_force: dict[float, float] = field(default_factory=dict)  # force level (N) -> %

    def torque(self, velocity: npt.ArrayLike, normal_force: npt.ArrayLike) -> np.ndarray:
        """The fitted model of eq. 23."""
        v = np.asarray(velocity, dtype=np.float64)
        f = np.asarray(normal_force, dtype=np.float64)
        s = np.sign(v)
        return (self.C_p + self.C_a * f) * v + (self.mu_p + self.mu_a * f) * s


def identify_friction(
    velocity: npt.ArrayLike,
    normal_force: npt.ArrayLike,
    torque: npt.ArrayLike,
    levels: npt.ArrayLike | None = None,
    level_tolerance: float = 5.0,
) -> FrictionFit:
    """Fit eq. 23 to measured velocity (rad/s), normal force (N) and dissipation torque (N·m).

    Parameters
    ----------
    levels : array_like, optional
        Force levels (N) at which to report the NRMSE (Table II). Default: the distinct force
        levels found in ``normal_force`` rounded to ``level_tolerance``.
    level_tolerance : float
        Samples within this many newtons of a level count for that level.
    """
    v = np.asarray(velocity, dtype=np.float64).ravel()
    f = np.asarray(normal_force, dtype=np.float64).ravel()
    tau = np.asarray(torque, dtype=np.float64).ravel()
    if not (v.shape == f.shape == tau.shape):
        raise ValueError(
            f"velocity, normal_force, torque: lengths differ ({v.size}, {f.size}, {tau.size})"
        )
    ok = np.isfinite(v) & np.isfinite(f) & np.isfinite(tau)
    v, f, tau = v[ok], f[ok], tau[ok]
    if v.size < 8:
        raise ValueError("velocity: fewer than 8 finite samples to fit four parameters")
    s = np.sign(v)
    V = np.column_stack([v, f * v, s, f * s])  # eq. 29
    if np.linalg.matrix_rank(V) < 4:
        raise ValueError(
            "normal_force: the data do not identify C_a and mu_a apart from C_p and mu_p; "
            "record at two or more force levels with motion in both directions"
        )
    w, *_ = np.linalg.lstsq(V, tau, rcond=None)  # eq. 10
    fit = V @ w
    if levels is None:
        levels = np.unique(np.round(f / level_tolerance) * level_tolerance)
    by_force: dict[float, float] = {}
    for level in np.asarray(levels, dtype=np.float64).ravel():
        sel = np.abs(f - level) <= level_tolerance
        if sel.sum() >= 2 and np.ptp(tau[sel]) > 0:
            by_force[float(level)] = nrmse(tau[sel], fit[sel])
    return FrictionFit(
        C_p=float(w[0]),
        C_a=float(w[1]),
        mu_p=float(w[2]),
        mu_a=float(w[3]),
        nrmse=nrmse(tau, fit),
        nrmse_by_force=by_force,
    )
