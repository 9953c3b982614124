"""The CompAct friction damper: the paper's model (eq. 23), its inverse (eq. 25) and what it leaves out.

The paper models the dissipation torque of the piezo-actuated friction plates as viscous plus
Coulomb friction, both growing with the normal force ``F_n`` (eq. 23). The damping controller
inverts that model for the normal force that makes the damper look like a viscous damper ``D_d``
(eq. 25). The simulated plant adds what eq. 23 leaves out (the paper's Fig. 4 blames stiction for
most of the model error):

- a Stribeck effect: the friction level rises from Coulomb ``F_c`` to static ``(1 + s) F_c`` as the
  speed falls below a Stribeck velocity ``v_s``;
- pre-sliding (a normalised Dahl/LuGre bristle state ``z``): after a reversal the friction takes a
  small displacement ``delta`` to build up, and when the link stops the last friction torque is held
  (stuck plates), bounded by static friction, and relaxes with a time constant ``tau_r``.

References
----------
.. [1] N. Kashiri et al., "Real-Time Damping Estimation for Variable Impedance Actuators",
   Sec. III-B, eqs. 23-27, Table I.
.. [2] C. Canudas de Wit, H. Olsson, K. J. Astrom, P. Lischinsky, "A new model for control of
   systems with friction", IEEE TAC 40(3), 1995 (the LuGre model).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

#: Table I of the paper: identified friction parameters of the CompAct damper
C_P = 0.0969  # Nms/rad, intrinsic viscous friction
C_A = 0.003253  # m s/rad, viscous friction per newton of normal force
MU_P = 0.4218  # Nm, intrinsic Coulomb friction
MU_A = 0.01416  # m, Coulomb friction per newton of normal force

#: guard of gamma at zero velocity, rad/s
GAMMA_V_MIN = 1e-12


def eq23_torque(
    velocity: npt.ArrayLike,
    force: npt.ArrayLike,
    c_p: float = C_P,
    c_a: float = C_A,
    mu_p: float = MU_P,
    mu_a: float = MU_A,
) -> FloatArray:
    """Dissipation torque of the friction damper as the paper models it (eq. 23).

    .. math:: \\tau_c = C_p \\dot\\phi + C_a F_n \\dot\\phi + \\mu_p \\operatorname{sign}(\\dot\\phi)
              + \\mu_a F_n \\operatorname{sign}(\\dot\\phi)

    Parameters
    ----------
    velocity : array_like
        ``phidot``, rad/s.
    force : array_like
        Normal force ``F_n`` on the friction plates, N.
    c_p, c_a, mu_p, mu_a : float
        Friction parameters (Table I by default).

    Returns
    -------
    ndarray
        ``tau_c`` in Nm (0 at exactly zero velocity).
    """
    v = np.asarray(velocity, dtype=np.float64)
    f = np.asarray(force, dtype=np.float64)
    return (c_p + c_a * f) * v + (mu_p + mu_a * f) * np.sign(v)


def gamma(velocity: npt.ArrayLike) -> FloatArray:
    """The even, positive function of eq. 26, ``gamma = sign(phidot) / phidot = 1 / |phidot|``.

    Guarded at zero velocity: ``1 / max(|phidot|, GAMMA_V_MIN)``, so it is finite everywhere.
    (Writing it as ``sign(v) / |v|`` would flip the force law for negative velocities.)
    """
    v = np.abs(np.asarray(velocity, dtype=np.float64))
    return 1.0 / np.maximum(v, GAMMA_V_MIN)


def desired_force(
    damping: npt.ArrayLike,
    velocity: npt.ArrayLike,
    c_p: float = C_P,
    c_a: float = C_A,
    mu_p: float = MU_P,
    mu_a: float = MU_A,
) -> FloatArray:
    """Normal force that makes eq. 23 equal a viscous damper ``D_d`` (eq. 25), not clamped.

    .. math:: F_{n,d} = \\frac{D_d - C_p - \\mu_p \\gamma(\\dot\\phi)}{C_a + \\mu_a \\gamma(\\dot\\phi)},
              \\qquad \\gamma = 1 / |\\dot\\phi| \\quad (26)

    Computed with numerator and denominator multiplied by ``|phidot|``,
    ``(D_d |v| - C_p |v| - mu_p) / (C_a |v| + mu_a)``, which is the same function for ``v != 0``,
    finite at ``v = 0`` (``-mu_p / mu_a``) and exact to rounding: with ``F_n = F_{n,d}``,
    :func:`eq23_torque` returns ``D_d * phidot``. The result is negative where eq. 27 fails
    (``gamma > (D_d - C_p) / mu_p``: passive Coulomb friction already exceeds the desired torque);
    the caller clamps it to what the piezo stack can do.

    Parameters
    ----------
    damping : array_like
        Desired viscous damping ``D_d``, Nms/rad.
    velocity : array_like
        ``phidot`` as the controller sees it (the measured, filtered velocity), rad/s.
    c_p, c_a, mu_p, mu_a : float
        The controller's friction model (Table I by default).
    """
    d = np.asarray(damping, dtype=np.float64)
    a = np.abs(np.asarray(velocity, dtype=np.float64))
    return (d * a - c_p * a - mu_p) / (c_a * a + mu_a)


def stribeck_ratio(velocity: npt.ArrayLike, stiction: float, v_stribeck: float) -> FloatArray:
    """Friction level relative to Coulomb, ``r(v) = 1 + s exp(-(v / v_s)^2)``.

    ``r = 1 + s`` at rest (static friction ``(1 + s) F_c``), ``r -> 1`` (Coulomb) for ``|v| >> v_s``.
    """
    v = np.asarray(velocity, dtype=np.float64)
    if stiction == 0.0:
        return np.ones_like(v)
    x = v / v_stribeck
    return 1.0 + stiction * np.exp(-(x * x))


def presliding_step(
    velocity: npt.ArrayLike,
    dt: float,
    presliding: float,
    relax_time: float,
    stiction: float,
    v_stribeck: float,
) -> tuple[FloatArray, FloatArray]:
    """Coefficients of one exact step of the normalised bristle state, ``z+ = A z + B``.

    The friction torque is ``(mu_p + mu_a F_n) z``; ``z`` (dimensionless) obeys

    .. math:: \\dot z = \\frac{\\dot\\phi}{\\delta}
              - \\left(\\frac{|\\dot\\phi|}{\\delta\\, r(\\dot\\phi)} + \\frac{1}{\\tau_r}\\right) z,

    a Dahl/LuGre model with Stribeck level ``r`` (:func:`stribeck_ratio`), pre-sliding displacement
    ``delta`` (rad) and stuck-torque relaxation ``tau_r`` (s). In steady sliding
    ``z -> sign(v) r(v)`` (up to a relative ``delta r / (|v| tau_r)``); at rest ``z`` decays to 0 with
    ``tau_r``, and ``|z| <= 1 + s`` always. With ``phidot`` held constant over the step the equation
    is linear in ``z`` and is integrated exactly, so the step is stable for any ``dt``.

    Returns
    -------
    A, B : ndarray
        ``A = exp(-k dt)``, ``B = z_ss (1 - A)`` with ``k`` the bracket above and
        ``z_ss = (phidot / delta) / k``.
    """
    v = np.asarray(velocity, dtype=np.float64)
    r = stribeck_ratio(v, stiction, v_stribeck)
    k = np.abs(v) / (presliding * r) + 1.0 / relax_time
    z_ss = (v / presliding) / k
    a = np.exp(-k * dt)
    return a, z_ss * -np.expm1(-k * dt)
