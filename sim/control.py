r"""The rig's open-loop damping controller (eq. 25) and the damping the rig actually renders.

The controller inverts its *model* of the damper, eq. 23 with :class:`ControllerParams`, for the
normal force that makes the damper look like a viscous damper :math:`D_d` (eq. 25), clamped to
what the piezo stack can do:

.. math::

    F_n = \mathrm{clamp}\Big(\frac{D_d - \hat C_p - \hat\mu_p \gamma(v)}
        {\hat C_a + \hat\mu_a \gamma(v)},\ 0,\ F_{max}\Big), \qquad \gamma = 1/|v| \quad (25, 26)

A real rig's identification is never exact (the paper's Table II: 14-23 % model error). Where
the controller's parameters :math:`\hat C_p, \hat C_a, \hat\mu_p, \hat\mu_a` differ from the
plant's, the rendered torque-velocity characteristic :math:`\tau(v)` is not the straight line
:math:`D_d v`, and the damping the rig renders is its local slope (eq. 1),

.. math::

    D_r(v) = \frac{\partial \tau(v)}{\partial v}, \qquad
    \tau(v) = \big(C_p + C_a F_n(v)\big) v + \big(\mu_p + \mu_a F_n(v)\big) z_{ss}(v),

with the plant's parameters and :math:`z_{ss}` the steady-sliding friction state of
:mod:`sim.friction` (``sign(v)`` times the Stribeck ratio, less the relaxation). With an exact
controller and away from the Stribeck zone :math:`D_r = D_d` wherever the force is not clamped.
:func:`rendered_damping` evaluates :math:`D_r` at the *measured* velocity, the static
characteristic the estimator sees (the piezo lag and the differentiator's lag are dynamics on
top of it). It is the ground truth of ``vdamp bench paper``'s accuracy tables.

Sans-IO: :class:`DampingController` maps a reference and a velocity to a force; it holds no
state (open loop).

References
----------
.. [1] N. Kashiri et al., "Real-Time Damping Estimation for Variable Impedance Actuators",
   Sec. III-B, eqs. 1, 23-27, Tables I and II.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from sim import friction

if TYPE_CHECKING:
    from sim.rig import RigParams, SimResult

FloatArray = npt.NDArray[np.float64]

#: the controller's friction parameters, in the order of eq. 28
FRICTION_NAMES = ("C_p", "C_a", "mu_p", "mu_a")
#: central-difference step of :func:`rendered_damping`, relative to |v| (at least 1e-6 rad/s)
_H_REL = 1e-5


@dataclass(frozen=True)
class ControllerParams:
    """The controller's model of the damper (eq. 23) and the force range it commands.

    Parameters
    ----------
    C_p, C_a, mu_p, mu_a : float
        What the controller believes eq. 23's parameters are (Table I by default), >= 0,
        ``mu_a > 0``.
    F_max : float
        The largest normal force it commands, N, > 0.
    """

    C_p: float = friction.C_P
    C_a: float = friction.C_A
    mu_p: float = friction.MU_P
    mu_a: float = friction.MU_A
    F_max: float = 250.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{f.name}: must be a number, got {value!r}")
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"{f.name}: must be finite and >= 0, got {value!r}")
            object.__setattr__(self, f.name, float(value))
        for name in ("mu_a", "F_max"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")

    @classmethod
    def of_rig(cls, p: RigParams) -> ControllerParams:
        """The controller of a rig: the plant's parameters times ``1 + model_error_*``."""
        return cls(
            **{name: getattr(p, name) * (1.0 + getattr(p, f"model_error_{name}"))
               for name in FRICTION_NAMES},
            F_max=p.F_max,
        )  # fmt: skip


class DampingController:
    """Open-loop damping control: eq. 25 with the controller's model, clamped to [0, F_max]."""

    def __init__(self, params: ControllerParams | None = None) -> None:
        self.params = params if params is not None else ControllerParams()

    def raw(self, damping_ref: npt.ArrayLike, velocity: npt.ArrayLike) -> FloatArray:
        """Eq. 25 not clamped (negative where eq. 27 fails)."""
        c = self.params
        return friction.desired_force(damping_ref, velocity, c.C_p, c.C_a, c.mu_p, c.mu_a)

    def law(self, damping_ref: npt.ArrayLike, velocity: npt.ArrayLike) -> FloatArray:
        """The commanded normal force, N: eq. 25 clamped to ``[0, F_max]``."""
        return np.clip(self.raw(damping_ref, velocity), 0.0, self.params.F_max)


def static_torque(p: RigParams, damping_ref: npt.ArrayLike, velocity: npt.ArrayLike) -> FloatArray:
    """The rig's steady-sliding torque at constant ``velocity`` (rad/s) under ``damping_ref``:
    the plant's eq. 23 with Stribeck and relaxation, at the force the controller commands."""
    v = np.asarray(velocity, dtype=np.float64)
    force = DampingController(ControllerParams.of_rig(p)).law(damping_ref, v)
    if p.presliding > 0:
        ratio = friction.stribeck_ratio(v, p.stiction, p.v_stribeck)
        a = np.abs(v)
        z = np.sign(v) * ratio * a / (a + p.presliding * ratio / p.relax_time)
    else:
        z = friction.stribeck_ratio(v, p.stiction, p.v_stribeck) * np.sign(v)
    return (p.C_p + p.C_a * force) * v + (p.mu_p + p.mu_a * force) * z


def rendered_damping(
    p: RigParams, damping_ref: npt.ArrayLike, velocity: npt.ArrayLike
) -> FloatArray:
    """The damping the rig renders, the slope of :func:`static_torque` at ``velocity`` (eq. 1),
    by a central difference (step ``1e-5 |v|``, at least 1e-6 rad/s)."""
    v = np.asarray(velocity, dtype=np.float64)
    h = np.maximum(_H_REL * np.abs(v), 1e-6)
    up = static_torque(p, damping_ref, v + h)
    down = static_torque(p, damping_ref, v - h)
    return (up - down) / (2.0 * h)


def rendered_damping_of(result: SimResult) -> FloatArray:
    """:func:`rendered_damping` of a run, at its measured velocity, shape ``(T, J)``."""
    return rendered_damping(result.params, result.damping_ref, result.velocity)


def parse_model_error(spec: str) -> dict[str, float]:
    """``RigParams`` changes from the text of ``vdamp sim --model-error``.

    ``"0.2"`` puts a relative error of +20 % on all four of the controller's friction
    parameters; ``"C_p=0.2,mu_a=-0.15"`` on the ones named (the others exact). Each error must be
    a finite number > -1; ValueError names what is wrong.
    """
    text = spec.strip()
    if not text:
        raise ValueError("model error: empty (give E or C_p=E,C_a=E,mu_p=E,mu_a=E)")
    if "=" not in text:
        pairs = [(name, text) for name in FRICTION_NAMES]
    else:
        pairs = []
        for part in text.split(","):
            name, sep, value = part.partition("=")
            name = name.strip()
            if not sep or name not in FRICTION_NAMES:
                raise ValueError(
                    f"model error: {part.strip()!r} is not NAME=E with NAME one of "
                    f"{', '.join(FRICTION_NAMES)}"
                )
            pairs.append((name, value))
    out = {}
    for name, value in pairs:
        try:
            x = float(value)
        except ValueError:
            raise ValueError(f"model error: {name}: {value.strip()!r} is not a number") from None
        if not math.isfinite(x) or x <= -1:
            raise ValueError(f"model error: {name}: must be a finite number > -1, got {x:g}")
        out[f"model_error_{name}"] = x
    return out
