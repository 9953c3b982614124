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

Sans-IO: :class:`DampingController` maps a reference and a velocity to a force (:meth:`law`),
and, closed loop, learns eq. 23's parameters from each tick's measured velocity, torque and
normal force (:meth:`update`) so that the rendered damping follows the reference even where its
model is wrong (issue 22; ``docs/control.md``).

References
----------
.. [1] N. Kashiri et al., "Real-Time Damping Estimation for Variable Impedance Actuators",
   Sec. III-B, eqs. 1, 23-27, Tables I and II.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import TYPE_CHECKING, Any

import numba
import numpy as np
import numpy.typing as npt

from sim import friction

if TYPE_CHECKING:
    from sim.rig import Rig, RigParams, SimResult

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
    closed_loop : bool
        Use the friction parameters identified online (True) or eq. 25 with the ones above
        (False, the default). See :class:`DampingController`.
    rate : float
        Tick rate of :meth:`DampingController.update`, Hz, > 0.
    memory : float
        Forgetting horizon of the identification, s (``lambda = 1 - 1 / (memory rate)``), at
        least 2 samples.
    delay : float
        Lag of the measured velocity behind the torque, s, >= 0 (``2 tau`` of the paper's
        second-order differentiator): each velocity is paired with the torque and force of
        ``delay`` ago.
    v_min : float
        Slowest measured speed learned from, rad/s, > 0.
    noise : float
        Torque noise assumed, Nm, > 0 (weights the data against the prior; floor of the spike
        test).
    prior : float
        Prior standard deviation of each parameter's relative deviation from the nominal, > 0.
    bound : float
        Trust bound of each relative deviation, in (0, 1): beyond it the law falls back to the
        nominal parameters.
    reject : float
        Spike test: a prediction error beyond ``reject`` times its running RMS is not learned
        from, > 0.
    warmup : float
        Informative motion needed before the identified parameters are used, s, >= 0.
    """

    C_p: float = friction.C_P
    C_a: float = friction.C_A
    mu_p: float = friction.MU_P
    mu_a: float = friction.MU_A
    F_max: float = 250.0
    closed_loop: bool = False
    rate: float = 1000.0
    memory: float = 2.0
    delay: float = 0.02
    v_min: float = 0.2
    noise: float = 0.03
    prior: float = 0.5
    bound: float = 0.6
    reject: float = 6.0
    warmup: float = 0.5

    def __post_init__(self) -> None:
        if not isinstance(self.closed_loop, bool | np.bool_):
            raise ValueError(f"closed_loop: must be True or False, got {self.closed_loop!r}")
        object.__setattr__(self, "closed_loop", bool(self.closed_loop))
        for f in fields(self):
            if f.name == "closed_loop":
                continue
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{f.name}: must be a number, got {value!r}")
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"{f.name}: must be finite and >= 0, got {value!r}")
            object.__setattr__(self, f.name, float(value))
        for name in ("mu_a", "F_max", "rate", "memory", "v_min", "noise", "prior", "reject"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        if not 0 < self.bound < 1:
            raise ValueError(f"bound: must be in (0, 1), got {self.bound}")
        if self.memory * self.rate < 2:
            raise ValueError(
                f"memory: must be at least 2 samples (2 / rate = {2 / self.rate:g} s), "
                f"got {self.memory:g} s"
            )

    @classmethod
    def of_rig(cls, p: RigParams, **changes: Any) -> ControllerParams:
        """The controller of a rig: the plant's parameters times ``1 + model_error_*``
        (``changes``: other fields, e.g. ``closed_loop=True, rate=...``)."""
        return cls(
            **{name: getattr(p, name) * (1.0 + getattr(p, f"model_error_{name}"))
               for name in FRICTION_NAMES},
            F_max=p.F_max,
            **changes,
        )  # fmt: skip

    @property
    def nominal(self) -> FloatArray:
        """The model's friction parameters as an array, in the order of :data:`FRICTION_NAMES`."""
        return np.array([getattr(self, name) for name in FRICTION_NAMES])


class DampingController:
    r"""Damping control by eq. 25, open loop or with friction parameters identified online.

    Sans-IO and vectorised over ``joints``: a driver calls :meth:`update` once per tick with
    that tick's measurements and sends the returned normal force; :meth:`law` is what it would
    command at a velocity without learning anything.

    **Open loop** (``closed_loop=False``): eq. 25 with the parameters given, clamped to
    ``[0, F_max]``. The controller still identifies the parameters in the background (so that a
    switch to closed loop starts from what it has learned), but does not use them.

    **Closed loop** (``closed_loop=True``): eq. 25 with the parameters identified from the
    measured velocity, torque and normal force, wherever that identification is trusted, the
    given (nominal) parameters otherwise. Eq. 23 is linear in the parameters; written as
    relative deviations :math:`x` from the nominal :math:`\theta_0`,

    .. math::

        \tau - \theta_0^T\varphi = (\theta_0 \circ \varphi)^T x + e, \qquad
        \varphi = [\dot\phi,\ F_n\dot\phi,\ \mathrm{sign}\,\dot\phi,\
        F_n\,\mathrm{sign}\,\dot\phi]^T \quad (23)

    and :math:`x` is the exponentially weighted least-squares fit with a prior at 0 (the
    nominal), in information form (forgetting towards the prior, so the information matrix
    stays between the prior's and the data's and cannot wind up):

    .. math::

        A \leftarrow \lambda A + (1 - \lambda) A_0 + \psi\psi^T / \sigma^2, \quad
        b \leftarrow \lambda b + \psi y / \sigma^2, \quad x = A^{-1} b,

    with :math:`\psi = \theta_0 \circ \varphi`, :math:`y = \tau - \theta_0^T\varphi`,
    :math:`A_0 = I / \text{prior}^2`, :math:`\lambda = 1 - 1/(\text{memory}\cdot\text{rate})`,
    :math:`\sigma` = ``noise``. The velocity a rig measures lags the true one (the paper's
    second-order differentiator: about :math:`2\tau_v`), so the torque and force of ``delay``
    s ago are paired with the velocity measured now. A sample updates :math:`A, b` only when it
    carries information: both velocities of the pair above ``v_min`` with one sign (no hold, no
    reversal), the force strictly inside ``(0, F_max)`` (not saturated), every value finite, and a
    prediction error within ``reject`` times its running RMS (not a spike). Otherwise the
    learning holds still.

    The identified parameters are used only while *trusted*: at least ``warmup`` s of
    informative samples in memory, every deviation within ``bound`` (``|x_i| < bound``, so
    :math:`\hat C_a + \hat\mu_a\gamma > 0` and eq. 25 stays finite), and the identified
    model's running prediction error no larger than the nominal's. Otherwise the law is open loop
    and :attr:`status` says why. A run of rejected samples longer than ``memory`` (the plant
    changed under it) restarts the learning from the prior.

    Parameters
    ----------
    params : ControllerParams, optional
    joints : int
        Number of joints J, >= 1.
    """

    def __init__(self, params: ControllerParams | None = None, joints: int = 1) -> None:
        self.params = params if params is not None else ControllerParams()
        if not isinstance(self.params, ControllerParams):
            raise ValueError(f"params: expected ControllerParams, got {type(params).__name__}")
        if isinstance(joints, bool) or not isinstance(joints, int | np.integer) or joints < 1:
            raise ValueError(f"joints: must be an integer >= 1, got {joints!r}")
        self.joints = int(joints)
        c = self.params
        self._theta0 = c.nominal
        self._lam = 1.0 - 1.0 / (c.memory * c.rate)
        self._a0 = np.eye(4) / c.prior**2
        self._d = round(c.delay * c.rate)
        self._warmup = c.warmup * c.rate
        self.reset()

    # ---------------------------------------------------------------- state

    def reset(self) -> None:
        """Forget everything learned (every joint back to the prior: open loop)."""
        j, n = self.joints, self._d + 1
        self._state = {
            "A": np.broadcast_to(self._a0, (j, 4, 4)).copy(),
            "b": np.zeros((j, 4)),
            "x": np.zeros((j, 4)),
            "count": np.zeros(j),  # informative samples in memory (forgetting-weighted)
            "e2": np.full(j, self.params.noise**2),  # identified model's mean square error
            "e2_nom": np.full(j, self.params.noise**2),  # nominal model's
            "rejected": np.zeros(j),  # consecutive rejected samples
            "buf": np.full((n, 3, j), np.nan),  # ring of (velocity, torque, force)
            "pos": np.zeros(1, dtype=np.int64),
            "command": np.zeros(j),
            "law": np.broadcast_to(self._theta0, (j, 4)).copy(),  # trusted ones, else nominal
        }

    def fresh_state(self) -> dict[str, FloatArray]:
        """The state :meth:`reset` starts from (nothing learned), without changing this one."""
        keep = self._state
        self.reset()
        fresh, self._state = self._state, keep
        return fresh

    def get_state(self) -> dict[str, FloatArray]:
        """A copy of the learning state (for :meth:`set_state`)."""
        return {k: v.copy() for k, v in self._state.items()}

    def set_state(self, state: dict[str, FloatArray]) -> None:
        self._state = {k: np.array(v, copy=True) for k, v in state.items()}

    def with_loop(self, closed_loop: bool) -> None:
        """Switch the law between open and closed loop (the learning is kept)."""
        self.params = replace(self.params, closed_loop=bool(closed_loop))

    @property
    def deviation(self) -> FloatArray:
        """The identified parameters' relative deviations from the nominal, shape ``(J, 4)``."""
        return self._state["x"].copy()

    @property
    def identified(self) -> FloatArray:
        """The identified friction parameters, shape ``(J, 4)`` (order of FRICTION_NAMES)."""
        return self._theta0 * (1.0 + self._state["x"])

    @property
    def trusted(self) -> npt.NDArray[np.bool_]:
        """Where the identified parameters pass the trust test, shape ``(J,)``."""
        s = self._state
        return _trusted(s["x"], s["count"], s["e2"], s["e2_nom"], self.params.bound, self._warmup)

    @property
    def law_params(self) -> FloatArray:
        """The parameters eq. 25 uses now, shape ``(J, 4)``: the identified ones where closed
        loop and trusted, the nominal ones elsewhere."""
        if not self.params.closed_loop:
            return np.broadcast_to(self._theta0, (self.joints, 4)).copy()
        return self._state["law"].copy()

    @property
    def status(self) -> list[str]:
        """Per joint: ``open loop``, ``closed loop`` or ``fall-back to open loop: WHY``."""
        if not self.params.closed_loop:
            return ["open loop"] * self.joints
        s, out = self._state, []
        for j in range(self.joints):
            x = s["x"][j]
            if not np.all(np.isfinite(x)):
                why = "identified parameters not finite"
            elif np.max(np.abs(x)) >= self.params.bound:
                i = int(np.argmax(np.abs(x)))
                why = f"{FRICTION_NAMES[i]} {x[i]:+.0%} off nominal (bound {self.params.bound:.0%})"
            elif s["count"][j] < self._warmup:
                why = (
                    f"learning ({s['count'][j] / self.params.rate:.2f} of "
                    f"{self.params.warmup:g} s of motion)"
                )
            elif s["e2"][j] > s["e2_nom"][j]:
                why = "identified model predicts worse than the nominal"
            else:
                out.append("closed loop")
                continue
            out.append(f"fall-back to open loop: {why}")
        return out

    # ---------------------------------------------------------------- the law

    def raw(self, damping_ref: npt.ArrayLike, velocity: npt.ArrayLike) -> FloatArray:
        """Eq. 25 not clamped (negative where eq. 27 fails), with :attr:`law_params` (the
        parameters given when open loop). Shapes broadcast against ``(J,)``; the parameters
        are per joint, on the last axis."""
        if self.params.closed_loop:
            th = self._state["law"]
            return friction.desired_force(damping_ref, velocity, th[:, 0], th[:, 1],
                                          th[:, 2], th[:, 3])  # fmt: skip
        c = self.params
        return friction.desired_force(damping_ref, velocity, c.C_p, c.C_a, c.mu_p, c.mu_a)

    def law(self, damping_ref: npt.ArrayLike, velocity: npt.ArrayLike) -> FloatArray:
        """The commanded normal force, N: eq. 25 clamped to ``[0, F_max]``; 0 where the
        reference or the velocity is not finite."""
        with np.errstate(invalid="ignore", over="ignore"):
            raw = self.raw(damping_ref, velocity)
        if not np.isfinite(raw).all():
            raw = np.where(np.isfinite(raw), raw, 0.0)
        return np.minimum(np.maximum(raw, 0.0), self.params.F_max)

    # ---------------------------------------------------------------- learning

    def learn(
        self, velocity: npt.ArrayLike, torque: npt.ArrayLike, normal_force: npt.ArrayLike
    ) -> npt.NDArray[np.bool_]:
        """Take one tick's measurements (each shape ``(J,)``) into the identification.

        Returns where the sample updated it (True) or was held (False: no information, or
        rejected).
        """
        j = self.joints
        v = _joint_array(velocity, j, "velocity")
        tau = _joint_array(torque, j, "torque")
        f = _joint_array(normal_force, j, "normal_force")
        c, s = self.params, self._state
        use = np.zeros(j, dtype=np.bool_)
        _learn_kernel(
            v, tau, f, s["A"], s["b"], s["x"], s["count"], s["e2"], s["e2_nom"], s["rejected"],
            s["buf"], s["pos"], self._theta0, 1.0 / c.prior**2, self._lam, c.noise, c.v_min,
            c.F_max, c.reject, c.memory * c.rate, c.bound, self._warmup, s["law"], use,
        )  # fmt: skip
        return use

    def update(
        self,
        damping_ref: npt.ArrayLike,
        velocity: npt.ArrayLike,
        torque: npt.ArrayLike,
        normal_force: npt.ArrayLike,
    ) -> FloatArray:
        """One tick: learn from this tick's measurements (``(J,)`` each), return the normal
        force to command for the next tick, N, within ``[0, F_max]`` (eq. 25 at this tick's
        velocity with :attr:`law_params`). Where the reference or the velocity is not finite the
        previous command is held."""
        self.learn(velocity, torque, normal_force)
        j = self.joints
        d = _joint_array(damping_ref, j, "damping_ref")
        v = _joint_array(velocity, j, "velocity")
        cmd = self.law(d, v)
        good = np.isfinite(d) & np.isfinite(v)
        if not good.all():
            cmd = np.where(good, cmd, self._state["command"])
        self._state["command"] = cmd.copy()
        return cmd


@numba.njit(cache=True)
def _learn_kernel(
    v,
    tau,
    f,
    A,
    b,
    x,
    count,
    e2,
    e2_nom,
    rejected,
    buf,
    pos,
    th0,
    a0,
    lam,
    noise,
    v_min,
    f_max,
    reject,
    stuck_after,
    bound,
    warmup,
    law,
    use,
):  # pragma: no cover - compiled
    """One sample of :meth:`DampingController.learn` for every joint, in place (see there)."""
    n = buf.shape[0]
    p = pos[0]
    inv_r = 1.0 / (noise * noise)
    psi = np.empty(4)
    L = np.empty((4, 4))
    z = np.empty(4)
    for j in range(v.shape[0]):
        buf[p, 0, j] = v[j]
        buf[p, 1, j] = tau[j]
        buf[p, 2, j] = f[j]
        q = (p + 1) % n
        v_old, tau_old, f_old = buf[q, 0, j], buf[q, 1, j], buf[q, 2, j]
        vj = v[j]
        if not (
            np.isfinite(vj) and np.isfinite(v_old) and np.isfinite(tau_old)
            and np.isfinite(f_old) and abs(vj) > v_min and abs(v_old) > v_min
            and (vj > 0) == (v_old > 0) and 1e-3 * f_max < f_old < (1.0 - 1e-3) * f_max
        ):  # fmt: skip
            continue
        sg = 1.0 if vj > 0 else -1.0
        psi[0] = th0[0] * vj
        psi[1] = th0[1] * f_old * vj
        psi[2] = th0[2] * sg
        psi[3] = th0[3] * f_old * sg
        y = tau_old - (psi[0] + psi[1] + psi[2] + psi[3])
        e = y
        for i in range(4):
            e -= psi[i] * x[j, i]
        if abs(e) > reject * np.sqrt(max(e2[j], noise * noise)):
            rejected[j] += 1.0
            if rejected[j] > stuck_after:  # the plant changed under the model: start again
                for i in range(4):
                    b[j, i] = 0.0
                    x[j, i] = 0.0
                    for k in range(4):
                        A[j, i, k] = a0 if i == k else 0.0
                count[j] = 0.0
                e2[j] = e2_nom[j] = noise * noise
                rejected[j] = 0.0
                for i in range(4):
                    law[j, i] = th0[i]
            continue
        rejected[j] = 0.0
        for i in range(4):
            b[j, i] = lam * b[j, i] + psi[i] * y * inv_r
            for k in range(4):
                A[j, i, k] = lam * A[j, i, k] + psi[i] * psi[k] * inv_r
            A[j, i, i] += (1.0 - lam) * a0
        count[j] = lam * count[j] + 1.0
        e2[j] = lam * e2[j] + (1.0 - lam) * e * e
        e2_nom[j] = lam * e2_nom[j] + (1.0 - lam) * y * y
        # x = A^-1 b by Cholesky (A is symmetric positive definite: >= (1 - lam) a0 I)
        good = True
        for i in range(4):
            for k in range(i + 1):
                acc = A[j, i, k]
                for m in range(k):
                    acc -= L[i, m] * L[k, m]
                if i == k:
                    if not acc > 0.0:
                        good = False
                        break
                    L[i, i] = np.sqrt(acc)
                else:
                    L[i, k] = acc / L[k, k]
            if not good:
                break
        if good:
            for i in range(4):
                acc = b[j, i]
                for m in range(i):
                    acc -= L[i, m] * z[m]
                z[i] = acc / L[i, i]
            for i in range(3, -1, -1):
                acc = z[i]
                for m in range(i + 1, 4):
                    acc -= L[m, i] * psi[m]
                psi[i] = acc / L[i, i]
            if np.isfinite(psi[0] + psi[1] + psi[2] + psi[3]):
                for i in range(4):
                    x[j, i] = psi[i]
        use[j] = True
        # the trust test (as _trusted): the law's parameters, identified or nominal
        trust = count[j] >= warmup and e2[j] <= e2_nom[j]
        for i in range(4):
            trust = trust and abs(x[j, i]) < bound
        for i in range(4):
            law[j, i] = th0[i] * (1.0 + x[j, i]) if trust else th0[i]
    pos[0] = (p + 1) % n


def _trusted(
    x: FloatArray,
    count: FloatArray,
    e2: FloatArray,
    e2_nom: FloatArray,
    bound: float,
    warmup: float,
) -> npt.NDArray[np.bool_]:
    """The trust test of :class:`DampingController` (see there), per joint."""
    with np.errstate(invalid="ignore"):
        return (
            np.all(np.isfinite(x), axis=1) & (np.max(np.abs(x), axis=1) < bound)
            & (count >= warmup) & (e2 <= e2_nom)
        )  # fmt: skip


def _joint_array(value: npt.ArrayLike, joints: int, name: str) -> FloatArray:
    if isinstance(value, np.ndarray) and value.dtype == np.float64 and value.shape == (joints,):
        return value
    a = np.asarray(value, dtype=np.float64)
    try:
        return np.broadcast_to(a, (joints,)).astype(np.float64)
    except ValueError:
        raise ValueError(f"{name}: expected shape ({joints},), got {a.shape}") from None


def static_torque(
    p: RigParams,
    damping_ref: npt.ArrayLike,
    velocity: npt.ArrayLike,
    law_params: npt.ArrayLike | None = None,
) -> FloatArray:
    """The rig's steady-sliding torque at constant ``velocity`` (rad/s) under ``damping_ref``:
    the plant's eq. 23 with Stribeck and relaxation, at the force the controller commands
    (eq. 25 clamped, with the rig's controller model, or with ``law_params``, shape
    ``(..., 4)`` broadcast against ``velocity``'s shape plus the last axis: the parameters a
    learning controller used, :attr:`sim.rig.SimResult.law_params`)."""
    v = np.asarray(velocity, dtype=np.float64)
    if law_params is None:
        force = DampingController(ControllerParams.of_rig(p)).law(damping_ref, v)
    else:
        th = np.asarray(law_params, dtype=np.float64)
        raw = friction.desired_force(damping_ref, v, th[..., 0], th[..., 1], th[..., 2], th[..., 3])
        force = np.clip(raw, 0.0, p.F_max)
    if p.presliding > 0:
        ratio = friction.stribeck_ratio(v, p.stiction, p.v_stribeck)
        a = np.abs(v)
        z = np.sign(v) * ratio * a / (a + p.presliding * ratio / p.relax_time)
    else:
        z = friction.stribeck_ratio(v, p.stiction, p.v_stribeck) * np.sign(v)
    return (p.C_p + p.C_a * force) * v + (p.mu_p + p.mu_a * force) * z


def rendered_damping(
    p: RigParams,
    damping_ref: npt.ArrayLike,
    velocity: npt.ArrayLike,
    law_params: npt.ArrayLike | None = None,
) -> FloatArray:
    """The damping the rig renders, the slope of :func:`static_torque` at ``velocity`` (eq. 1),
    by a central difference (step ``1e-5 |v|``, at least 1e-6 rad/s); ``law_params`` as
    there."""
    v = np.asarray(velocity, dtype=np.float64)
    h = np.maximum(_H_REL * np.abs(v), 1e-6)
    up = static_torque(p, damping_ref, v + h, law_params)
    down = static_torque(p, damping_ref, v - h, law_params)
    return (up - down) / (2.0 * h)


def rendered_damping_of(result: SimResult) -> FloatArray:
    """:func:`rendered_damping` of a run, at its measured velocity, shape ``(T, J)`` (with the
    parameters its controller used at each sample where it learned)."""
    law = getattr(result, "law_params", None)
    return rendered_damping(result.params, result.damping_ref, result.velocity, law)


def controller_report(rig: Rig) -> dict[str, Any]:
    """What a simulator's status says of its damping controller (``extra.controller``).

    ``closed_loop`` (None: open loop, learning nothing) and ``status`` (per joint,
    :meth:`sim.rig.Rig.controller_status`); with a learning controller also ``law_params``, per
    joint the parameters ``[C_p, C_a, mu_p, mu_a]`` eq. 25 uses now
    (:attr:`DampingController.law_params`: the identified ones where closed loop and trusted,
    the nominal ones elsewhere). Without it, the law's parameters are the nominal ones, the
    rig's times ``1 + model_error_*`` (:meth:`ControllerParams.of_rig`). The dashboard draws
    the damping the controller aims at from them (``docs/control.md``).
    """
    out: dict[str, Any] = {"closed_loop": rig.closed_loop, "status": rig.controller_status()}
    ctl = rig.controller
    if ctl is not None:  # (after controller_status, which sets its mode)
        out["law_params"] = ctl.law_params.tolist()
    return out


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
