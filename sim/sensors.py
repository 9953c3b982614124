"""Sensors of the CompAct rig: 12-bit encoder, strain-gauge torque sensor, velocity differentiator.

The paper (Sec. III-A): the plates' relative displacement is read by a 12-bit encoder, the
transmission torque by a strain-gauge sensor, and the velocity is computed on the DSP by a
second-order differentiator filter with a time constant of 0.01 s, at 1 kHz.

References
----------
.. [1] N. Kashiri et al., "Real-Time Damping Estimation for Variable Impedance Actuators",
   Sec. III-A, eq. 22.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

#: the smallest speed (rad/s) the differentiator reports; below it, it reports exactly 0. One
#: encoder count (1.5 mrad) in 18 days: nothing the rig resolves. Without it, the filter's output
#: at rest decays geometrically through the subnormal floats (5e-324) instead of reaching 0,
#: which a real DSP's fixed-point or flush-to-zero arithmetic never shows, and plots choke on.
VELOCITY_FLOOR = 1e-9


def encoder_step(bits: int) -> float:
    """Quantisation step of a ``bits``-bit absolute encoder over one turn, ``2 pi / 2^bits`` rad."""
    return 2.0 * math.pi / (1 << bits)


def quantise(angle: npt.ArrayLike, bits: int) -> FloatArray:
    """Encoder reading of ``angle`` (rad): the nearest multiple of :func:`encoder_step`.

    ``bits = 0`` means an ideal sensor (the angle itself). Multi-turn: the count is not wrapped.
    """
    a = np.asarray(angle, dtype=np.float64)
    if bits == 0:
        return a.copy()
    q = encoder_step(bits)
    return q * np.round(a / q)


class DiffState(NamedTuple):
    """State of :class:`Differentiator`: the last two inputs and outputs, each shape ``(J,)``."""

    u1: FloatArray
    u2: FloatArray
    y1: FloatArray
    y2: FloatArray


class Differentiator:
    """Second-order differentiator filter ``H(s) = s / (tau s + 1)^2``, discretised by Tustin.

    With ``c = 2 / dt`` the bilinear substitution ``s = c (z - 1) / (z + 1)`` gives

    .. math:: H(z) = \\frac{c}{\\alpha^2} \\frac{1 - z^{-2}}{(1 + (\\beta/\\alpha) z^{-1})^2},
              \\quad \\alpha = \\tau c + 1, \\; \\beta = 1 - \\tau c,

    i.e. ``y[k] = b0 (u[k] - u[k-2]) - a1 y[k-1] - a2 y[k-2]`` with ``b0 = c / alpha^2``,
    ``a1 = 2 beta / alpha``, ``a2 = (beta / alpha)^2``. Properties kept from the continuous filter:
    zero DC gain, and the exact slope on a ramp after settling (``H(z) / (z - 1) -> 1 / dt`` at
    ``z = 1``); the double pole is ``(tau c - 1) / (tau c + 1)`` (vs ``exp(-dt / tau)``). The output
    lags the true velocity by about ``2 tau``. An output below ``floor`` in magnitude is 0 (it
    and the state it leaves): at rest the filter reaches exactly 0 instead of decaying forever.

    Sans-IO: :meth:`run` maps an input block and a state to an output block and the next state.

    Parameters
    ----------
    tau : float
        Time constant, s (> 0). The paper's DSP uses 0.01 s.
    dt : float
        Sample period, s (> 0).
    floor : float
        Smallest output magnitude, rad/s (>= 0; default :data:`VELOCITY_FLOOR`).
    """

    def __init__(self, tau: float, dt: float, floor: float = VELOCITY_FLOOR) -> None:
        if not (tau > 0 and math.isfinite(tau)):
            raise ValueError(f"tau: must be a finite number > 0, got {tau}")
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt: must be a finite number > 0, got {dt}")
        if not (floor >= 0 and math.isfinite(floor)):
            raise ValueError(f"floor: must be a finite number >= 0, got {floor}")
        self.floor = float(floor)
        self.tau = float(tau)
        self.dt = float(dt)
        c = 2.0 / dt
        alpha = tau * c + 1.0
        beta = 1.0 - tau * c
        self.b0 = c / (alpha * alpha)
        self.a1 = 2.0 * beta / alpha
        self.a2 = (beta / alpha) ** 2

    def rest_state(self, angle: npt.ArrayLike) -> DiffState:
        """State of the filter after resting at ``angle`` forever (output 0)."""
        u = np.array(angle, dtype=np.float64, ndmin=1)
        z = np.zeros_like(u)
        return DiffState(u.copy(), u.copy(), z, z.copy())

    def run(self, u: npt.ArrayLike, state: DiffState) -> tuple[FloatArray, DiffState]:
        """Filter a block ``u`` of shape ``(n, J)`` (angle, rad) into velocities ``(n, J)`` (rad/s)."""
        u = np.asarray(u, dtype=np.float64)
        n = u.shape[0]
        y = np.empty_like(u)
        if n == 0:
            return y, state
        # the FIR part b0 (u[k] - u[k-2]) for the whole block, then the recursion row by row
        prev = np.concatenate([state.u2[None], state.u1[None], u])
        w = self.b0 * (prev[2:] - prev[:-2])
        a1, a2, floor = self.a1, self.a2, self.floor
        y1, y2 = state.y1, state.y2
        for k in range(n):
            yk = w[k] - a1 * y1 - a2 * y2
            y[k] = yk
            y2, y1 = y1, yk
        # the floor once a block (per sample, it slowed the whole simulation by 15-30 %):
        # within a block the recursion may pass below it; the outputs and the state the next
        # block starts from do not
        y[np.abs(y) < floor] = 0.0
        y2 = y[-2] if n > 1 else state.y1
        return y, DiffState(prev[-1].copy(), prev[-2].copy(), y[-1].copy(), y2.copy())

    def step(self, u: npt.ArrayLike, state: DiffState) -> tuple[FloatArray, DiffState]:
        """One sample: ``u`` of shape ``(J,)``; same arithmetic as :meth:`run`."""
        y, state = self.run(np.asarray(u, dtype=np.float64)[None], state)
        return y[0], state


def lag_coefficient(tau: float, dt: float) -> float:
    """Per-sample gain of a first-order lag ``x+ = x + a (u - x)``, exact for a held input.

    ``a = 1 - exp(-dt / tau)``; ``tau = 0`` gives ``a = 1`` (no lag).
    """
    if tau == 0:
        return 1.0
    return -math.expm1(-dt / tau)
