"""The simulated CompAct VPDA rig: hand, friction damper, damping controller and sensors.

Signal flow of every sample (Sec. III of the paper; all vectorised over J joints)::

    hand phi(t) --> encoder (12 bit) --> differentiator s/(tau s+1)^2 --> measured velocity v_m
       |                                                                       |
       |  damping reference D_d(t) --> F_nd = eq. 25 (v_m), clamp [0, F_max] --+--> piezo lag --> F_n
       v                                                                                          |
    damper tau_c(phidot, F_n) = eq. 23 + Stribeck + pre-sliding  <--------------------------------+
       |
    torque sensor tau_t = K phi + tau_c + noise  -->  reported tau_d = tau_t - K phi_encoder (eq. 22)

The hand is a stiff position source (:mod:`sim.excitation`), so nothing feeds back into the
motion and the motor, held still, does not appear. The reported torque is eq. 22 applied to the
measured signals exactly as the real rig computes it, so the encoder's quantisation (times ``K``)
and the torque sensor's noise reach the estimator.

Timing within a sample ``k`` (``t = k / rate``): the controller reads ``v_m[k]`` and commands
``F_nd[k]``; the piezo force follows ``F_n[k] = F_n[k-1] + a (F_nd[k] - F_n[k-1])`` with
``a = 1 - exp(-dt / force_lag)`` (``F_n[k] = F_nd[k]`` without lag; a force below
:data:`FORCE_FLOOR` is 0); the sensors then read the
torque produced by ``F_n[k]`` at ``phidot[k]``.

With ``Rig(closed_loop=...)`` (or :meth:`Rig.set_closed_loop`) the controller is the learning
:class:`~sim.control.DampingController`: at sample ``k`` it commands eq. 25 with what it learned
from samples ``< k``, then learns from sample ``k``'s measured velocity, torque and force (a
compiled per-sample loop; its state is part of the engine's, so rewinds and live changes give
the same samples).

Tick and batch APIs share one engine that computes blocks of :data:`BLOCK` samples ahead; a live
change (reference, excitation, force) discards the samples computed past the current one and
recomputes from there, so ``step()`` called ``n`` times and ``run(n)`` give identical arrays.

References
----------
.. [1] N. Kashiri et al., "Real-Time Damping Estimation for Variable Impedance Actuators",
   Sec. III, eqs. 22-27, Tables I and II.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, NamedTuple

import numba
import numpy as np
import numpy.typing as npt

from sim import friction
from sim.control import FRICTION_NAMES, ControllerParams, DampingController, _learn_kernel
from sim.excitation import Blend, Excitation, Trajectory, as_excitation, start_motion
from sim.profiles import Profile, as_profile, slew_limit
from sim.sensors import Differentiator, DiffState, lag_coefficient, quantise

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: excitation changes still blending in at most: each cross-fades from the motion before it (over
#: its ``blend`` s), itself maybe a cross-fade in progress, and every evaluation of the hand goes
#: through all of them (nested :class:`~sim.excitation.Blend`\ s). A change beyond them is refused
#: with :class:`ExcitationBusy` until the oldest one has taken effect. (Without the bound, a change
#: per sample nested one level per sample: quadratic cost, then Python's recursion limit.)
MAX_BLENDS = 32
#: samples computed per engine block (fixed: results must not depend on how the rig is driven)
BLOCK = 200
#: samples per block of sensor noise drawn from each joint's noise stream
NOISE_BLOCK = 1000
#: the smallest normal force (N) the piezo lag holds; below it the force is exactly 0. A
#: nanonewton, far below what a 250 N stack or its sensor resolves; without it, a force released
#: to 0 decays through the subnormal floats (5e-324) instead of reaching 0.
FORCE_FLOOR = 1e-9
#: the smallest bristle deflection ``z`` (normalised, |z| <= 1) kept; below it ``z`` is 0: at rest
#: it relaxes to exactly 0 (after about 25 min of hold) rather than into the subnormal floats
Z_FLOOR = 1e-12
#: below this true speed (rad/s) ``true_damping`` reports the damping reference instead of tau/phidot
TRUE_DAMPING_V_MIN = 1e-2

DEFAULT_REFERENCE: dict[str, Any] = {"profile": "constant", "value": 3.0}


class ExcitationBusy(ValueError):
    """:meth:`Rig.set_excitation` refused a change: :data:`MAX_BLENDS` earlier ones are still
    blending in."""


def blends_in_progress(traj: Trajectory) -> int:
    """How many cross-fades (:class:`~sim.excitation.Blend`) are nested in ``traj``: the
    excitation changes still taking effect in it (after ``simplify``)."""
    n = 0
    while isinstance(traj, Blend):
        n += 1
        traj = traj.old
    return n


@dataclass(frozen=True)
class RigParams:
    """Physical and sensor parameters of the simulated rig.

    The controller inverts eq. 23 with the same Table I parameters the plant uses; the plant adds
    Stribeck friction and pre-sliding (:mod:`sim.friction`), the piezo lag and the sensors. Each
    non-ideal effect can be switched off; :meth:`ideal` switches them all off.

    Parameters
    ----------
    K : float
        Spring stiffness, Nm/rad (eq. 22), >= 0. 30 Nm/rad: a plausible value for the CompAct's
        series spring; with the hand's 0.3-1 rad excursions the spring dominates the transmission
        torque, so ``K`` times the encoder step (0.046 Nm) is a real error source of eq. 22.
    spring_error : float
        Relative error of the nominal ``K`` the rig uses in eq. 22: the true spring is
        ``K (1 + spring_error)``, > -1. 0 (default): the rig knows its spring exactly.
    C_p, C_a, mu_p, mu_a : float
        Eq. 23's friction parameters, Nms/rad, m s/rad, Nm, m (Table I). ``mu_a > 0``.
    stiction : float
        Stribeck excess, static friction ``(1 + stiction)`` times Coulomb's, >= 0; 0 disables.
    v_stribeck : float
        Stribeck velocity, rad/s, > 0.
    presliding : float
        Pre-sliding displacement ``delta`` of the bristle state, rad, >= 0; 0 makes friction
        memoryless, ``(mu_p + mu_a F_n) r(v) sign(v)``: exactly eq. 23 when ``stiction = 0``.
    relax_time : float
        s, > 0. Time constant with which a stuck (held) friction torque relaxes.
    F_max : float
        Largest normal force the piezo stack produces, N, > 0 (the paper tests 0-230 N).
    force_lag : float
        Time constant of the piezo force tracking, s, >= 0; 0 = the command is met at once.
    encoder_bits : int
        Encoder resolution, ``2 pi / 2^bits`` rad per count; 0 = ideal angle sensor.
    torque_noise : float
        Standard deviation of the torque sensor's Gaussian noise, Nm, >= 0.
    spike_rate : float
        Mean rate of torque-sensor spikes, 1/s, >= 0 (0: off).
    spike_amplitude : float
        Size of a spike, Nm (random sign), >= 0.
    velocity_tau : float
        Time constant of the velocity differentiator, s, >= 0; 0 = the true velocity is measured.
    model_error_C_p, model_error_C_a, model_error_mu_p, model_error_mu_a : float
        Relative errors of the damping controller's friction model, each > -1: the controller
        inverts eq. 23 (eq. 25) with ``C_p (1 + model_error_C_p)`` etc. while the plant has
        ``C_p``. 0 (default): the controller's model is exact (:mod:`sim.control`; the damping the
        rig then renders is :func:`sim.control.rendered_damping`, not the reference).

    Notes
    -----
    The defaults of ``stiction``, ``v_stribeck`` and ``presliding`` were chosen so that, with the
    velocity filter, quantisation and noise, (i) batch LS of eq. 23 on constant-force runs leaves a
    model NRMSE (eq. 30) of about 7 % (harmonic 0.5 rad at 0.5 Hz) to 11 % (manual motion) at 0, 55,
    135 and 230 N (the real rig: 13.7-22.8 %, Table II), and (ii) under damping control with
    ``D_d = 3`` the torque-velocity trend line has slope about 2.98 and NRMSE about 2.5 % (the real
    rig: 3.02 and 2.74 %, Sec. III-C-1). More stiction raises (i) little and (ii) a lot.
    """

    K: float = 30.0
    spring_error: float = 0.0
    C_p: float = friction.C_P
    C_a: float = friction.C_A
    mu_p: float = friction.MU_P
    mu_a: float = friction.MU_A
    stiction: float = 1.0
    v_stribeck: float = 0.05
    presliding: float = 5e-5
    relax_time: float = 2.0
    F_max: float = 250.0
    force_lag: float = 0.003
    encoder_bits: int = 12
    torque_noise: float = 0.015
    spike_rate: float = 0.0
    spike_amplitude: float = 2.0
    velocity_tau: float = 0.01
    model_error_C_p: float = 0.0
    model_error_C_a: float = 0.0
    model_error_mu_p: float = 0.0
    model_error_mu_a: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{f.name}: must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"{f.name}: must be finite, got {value!r}")
            if f.name == "encoder_bits":
                if value != int(value) or not 0 <= value <= 31:
                    raise ValueError(f"encoder_bits: must be an integer in [0, 31], got {value}")
                object.__setattr__(self, f.name, int(value))
            else:
                object.__setattr__(self, f.name, float(value))
        for name in ("spring_error", *(f"model_error_{n}" for n in FRICTION_NAMES)):
            if getattr(self, name) <= -1:
                raise ValueError(f"{name}: must be > -1, got {getattr(self, name)}")
        for name in ("mu_a", "v_stribeck", "relax_time", "F_max"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        for name in (
            "K", "C_p", "C_a", "mu_p", "stiction", "presliding", "force_lag",
            "torque_noise", "spike_rate", "spike_amplitude", "velocity_tau",
        ):  # fmt: skip
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)}")

    @classmethod
    def ideal(cls, **changes: Any) -> RigParams:
        """The rig eq. 23 describes: no Stribeck, pre-sliding, lag, noise, quantisation or filter.

        With it, wherever the force is not clamped, ``true_torque == damping_ref * true_velocity``.
        """
        base = dict(
            stiction=0.0,
            presliding=0.0,
            force_lag=0.0,
            encoder_bits=0,
            torque_noise=0.0,
            spike_rate=0.0,
            velocity_tau=0.0,
        )
        base.update(changes)
        return cls(**base)

    def replace(self, **changes: Any) -> RigParams:
        """A copy with ``changes`` applied and validated; unknown names raise ValueError."""
        for key in changes:
            if key not in _PARAM_FIELDS:
                raise ValueError(f"{key}: not a RigParams field")
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RigParams:
        """From a dict of fields; missing fields take their defaults, unknown ones raise."""
        return cls().replace(**d)


_PARAM_FIELDS = frozenset(f.name for f in fields(RigParams))


@dataclass(frozen=True, slots=True)
class RigSample:
    """One sample of every joint. Arrays have shape ``(J,)``.

    Measured (what the rig reports): ``position`` (encoder, rad), ``velocity`` (differentiator,
    rad/s), ``torque`` (dissipation torque ``tau_d`` of eq. 22 from the measured signals, Nm),
    ``normal_force`` (the piezo force ``F_n`` acting on the plates, N; not noisy),
    ``damping_ref`` (the reference ``D_d``, Nms/rad).

    Ground truth: ``true_position`` (rad), ``true_velocity`` (rad/s), ``true_torque`` (the damper's
    torque, Nm), ``true_damping`` (equivalent viscous damping ``true_torque / true_velocity``,
    Nms/rad, or ``damping_ref`` where ``|true_velocity| < TRUE_DAMPING_V_MIN``), ``saturated``
    (the controller clamped the desired force of eq. 25 at 0 or ``F_max``: the rig cannot produce
    ``damping_ref`` there, cf. eq. 27).
    """

    seq: int
    t: float
    position: FloatArray
    velocity: FloatArray
    torque: FloatArray
    normal_force: FloatArray
    damping_ref: FloatArray
    true_position: FloatArray
    true_velocity: FloatArray
    true_torque: FloatArray
    true_damping: FloatArray
    saturated: BoolArray


#: the per-joint signals of a sample, in order
SIGNALS = tuple(f.name for f in fields(RigSample))[2:]


@dataclass(frozen=True)
class SimResult:
    """A run of the rig: ``t``, ``seq`` of shape ``(T,)`` and every signal of
    :class:`RigSample` with shape ``(T, J)``; ``params`` and ``rate`` of the rig that made it."""

    t: FloatArray
    seq: npt.NDArray[np.int64]
    position: FloatArray
    velocity: FloatArray
    torque: FloatArray
    normal_force: FloatArray
    damping_ref: FloatArray
    true_position: FloatArray
    true_velocity: FloatArray
    true_torque: FloatArray
    true_damping: FloatArray
    saturated: BoolArray
    params: RigParams
    rate: float
    #: eq. 25's parameters at each sample, ``(T, J, 4)`` (order of ``FRICTION_NAMES``), where
    #: the rig ran its learning controller (:meth:`Rig.set_closed_loop`); None otherwise
    law_params: FloatArray | None = None


class _State(NamedTuple):
    diff: DiffState
    force: FloatArray
    z: FloatArray
    #: the damping reference followed at the sample before (None at power-up)
    damping: FloatArray | None = None
    #: the learning controller's state (:meth:`DampingController.get_state`), None without one
    ctrl: dict[str, FloatArray] | None = None


@dataclass
class _Block:
    k0: int
    rows: dict[str, np.ndarray]
    state0: _State
    state_end: _State
    #: the rig's learning controller, to replay its learning in :meth:`state_before`
    learner: DampingController | None = None

    @property
    def stop(self) -> int:
        return self.k0 + self.rows["torque"].shape[0]

    def state_before(self, k: int) -> _State:
        """Engine state just before sample ``k`` (``k0 <= k <= stop``)."""
        if k == self.k0:
            return self.state0
        r, i = self.rows, k - self.k0 - 1
        if i == 0:
            d0 = self.state0.diff
            diff = DiffState(r["position"][0], d0.u1, r["velocity"][0], d0.y1)
        else:
            diff = DiffState(
                r["position"][i], r["position"][i - 1], r["velocity"][i], r["velocity"][i - 1]
            )
        ctrl = self.state0.ctrl
        if self.learner is not None and "_learn" in r:
            self.learner.set_state(ctrl if ctrl is not None else self.learner.fresh_state())
            for m in range(i + 1):  # the learning of samples k0 .. k - 1, replayed
                if r["_learn"][m]:
                    self.learner.learn(r["velocity"][m], r["torque"][m], r["normal_force"][m])
            ctrl = self.learner.get_state()
        return _State(diff, r["normal_force"][i], r["_z"][i], r["damping_ref"][i], ctrl)


class Rig:
    """The simulated rig, advanced one sample at a time (:meth:`step`) or in batches (:meth:`run`).

    Parameters
    ----------
    params : RigParams, optional
        Physics and sensors (default :class:`RigParams()`).
    joints : int
        Number of independent joints J (each its own hand and sensor noise streams).
    seed : int
        Seed of every random stream; joint ``j``'s streams depend only on ``(seed, j)``.
    rate : float
        Sample rate, Hz (the paper's 1 kHz).
    excitation : Excitation or dict, optional
        Initial hand motion (default :class:`Excitation()`, manual).
    reference : Profile or dict, optional
        Initial damping reference for every joint (a ``"joint"`` key restricts it; the other joints
        then get the default, constant 3 Nms/rad).
    force : float or array_like, optional
        Start in constant-force mode (see :meth:`set_force`).
    closed_loop : bool, optional
        The damping controller (:class:`sim.control.DampingController`): None (default) is eq.
        25 open loop with nothing learned (all in blocks, the fastest); False is the same law
        with the learning controller identifying the friction parameters alongside, True uses
        what it identified (closed loop). Switch live with :meth:`set_closed_loop`.
    max_slew : float
        Fastest change of the damping reference followed, Nms/rad per second (``inf``: none):
        a new profile is approached through :func:`sim.profiles.slew_limit`, so a step becomes
        a ramp (the device's ``--max-slew``, ``docs/safety.md``).
    """

    def __init__(
        self,
        params: RigParams | None = None,
        joints: int = 1,
        seed: int = 0,
        rate: float = 1000.0,
        excitation: Excitation | Mapping[str, Any] | None = None,
        reference: Profile | Mapping[str, Any] | None = None,
        force: npt.ArrayLike | None = None,
        closed_loop: bool | None = None,
        *,
        max_slew: float = math.inf,
    ) -> None:
        self.params = params if params is not None else RigParams()
        if not isinstance(self.params, RigParams):
            raise ValueError(f"params: expected RigParams, got {type(self.params).__name__}")
        if isinstance(joints, bool) or not isinstance(joints, int | np.integer) or joints < 1:
            raise ValueError(f"joints: must be an integer >= 1, got {joints!r}")
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"seed: must be an integer >= 0, got {seed!r}")
        if (
            isinstance(rate, bool)
            or not isinstance(rate, int | float)
            or not (math.isfinite(rate) and rate > 0)
        ):
            raise ValueError(f"rate: must be a finite number > 0, got {rate!r}")
        self.joints = int(joints)
        self.seed = int(seed)
        self.rate = float(rate)
        self.dt = 1.0 / self.rate
        if isinstance(max_slew, bool) or not isinstance(max_slew, int | float) or not max_slew > 0:
            raise ValueError(f"max_slew: must be a number > 0 (inf: no limit), got {max_slew!r}")
        self.max_slew = float(max_slew)
        p = self.params
        self._diff = Differentiator(p.velocity_tau, self.dt) if p.velocity_tau > 0 else None
        self._lag = lag_coefficient(p.force_lag, self.dt)
        self._controller = DampingController(ControllerParams.of_rig(p))
        #: the learning controller (made at the first closed_loop setting that is not None)
        self._learner: DampingController | None = None
        j = self.joints
        self._noise_rngs = [
            np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(i, 0)))
            for i in range(j)
        ]
        self._hand_seeds = [np.random.SeedSequence(self.seed, spawn_key=(i, 1)) for i in range(j)]
        self._noise_cache: dict[int, tuple[FloatArray, FloatArray, FloatArray]] = {}
        self._noise_next = 0
        self._seq = 0
        #: the first sample whose settings and noise the engine keeps (see :meth:`_ensure`)
        self._keep_from = 0
        self._block: _Block | None = None
        #: the block just before ``_block`` (contiguous), kept so that :meth:`rewind` can go
        #: back into it; the settings and noise it was computed with are kept as long
        self._prev: _Block | None = None
        self._resume: _State | None = None
        # timelines of live settings: (first sample, setting)
        self._excitation = as_excitation(excitation)
        zero = np.zeros(j)
        start = np.full(j, self._excitation.offset)
        first = start_motion(self._excitation, 0.0, start, zero, self._spawn_hand_rngs)
        self._hand: list[tuple[int, Trajectory]] = [(0, first)]
        all_joints = np.arange(j)
        self._refs: list[tuple[int, Profile, npt.NDArray[np.intp]]] = [
            (0, as_profile(DEFAULT_REFERENCE), all_joints)
        ]
        if reference is not None:
            self.set_reference(reference)
        self._forces: list[tuple[int, FloatArray | None]] = [(0, None)]
        if force is not None:
            self.set_force(force)
        self._loops: list[tuple[int, bool | None]] = [(0, None)]
        if closed_loop is not None:
            self.set_closed_loop(closed_loop)

    # ---------------------------------------------------------------- live settings

    @property
    def seq(self) -> int:
        """Sequence number of the next sample."""
        return self._seq

    @property
    def t(self) -> float:
        """Time of the next sample, s."""
        return self._seq / self.rate

    @property
    def excitation(self) -> Excitation:
        return self._excitation

    @property
    def references(self) -> tuple[Profile, ...]:
        """The damping reference each joint follows from the next sample on."""
        out: list[Profile | None] = [None] * self.joints
        for _, prof, idx in self._refs:
            for i in idx:
                out[i] = prof
        return tuple(out)  # type: ignore[arg-type]

    @property
    def force(self) -> FloatArray | None:
        """The constant normal force (J,) in force mode, None under damping control."""
        return self._forces[-1][1]

    def set_reference(self, profile: Profile | Mapping[str, Any], joint: int | None = None) -> None:
        """Follow ``profile`` from the next sample on; its time restarts at 0 there.

        Applies to ``joint`` if given, else to the profile's ``joint`` if set, else to every joint.
        """
        prof = as_profile(profile)
        if joint is not None and prof.joint is not None and joint != prof.joint:
            raise ValueError(
                f"joint: argument {joint} contradicts the profile's joint {prof.joint}"
            )
        target = joint if joint is not None else prof.joint
        if target is None:
            idx = np.arange(self.joints)
        else:
            if isinstance(target, bool) or not isinstance(target, int | np.integer):
                raise ValueError(f"joint: must be an integer, got {target!r}")
            if not 0 <= target < self.joints:
                raise ValueError(f"joint: must be in [0, {self.joints - 1}], got {target}")
            idx = np.array([int(target)])
        self._invalidate()
        self._refs.append((self._seq, prof, idx))

    def set_excitation(self, excitation: Excitation | Mapping[str, Any]) -> None:
        """Change the hand motion from the next sample on, smoothly (``excitation.blend`` s).

        Raises
        ------
        ValueError
            An invalid excitation; :class:`ExcitationBusy` (a ValueError) when
            :data:`MAX_BLENDS` earlier changes are still blending in: nothing is changed, try
            again later.
        """
        exc = as_excitation(excitation)
        n = self._seq
        t = np.array([n / self.rate])
        current = self._hand_at(n)
        if self._hand[-1][0] == n and isinstance(current, Blend):
            current = current.old  # replaced before it took effect
        current = current.simplify(float(t[0]))  # (finished blends are dropped: the same motion)
        depth = blends_in_progress(current)
        if depth >= MAX_BLENDS:
            raise ExcitationBusy(
                f"excitation: {depth} changes are still blending in (at most {MAX_BLENDS}); "
                "try again when the oldest has taken effect"
            )
        self._invalidate()
        phi, vel = self._hand_eval(n, t)
        new = start_motion(exc, float(t[0]), phi[0], vel[0], self._spawn_hand_rngs)
        self._hand = [e for e in self._hand if e[0] < n]
        self._hand.append((n, Blend(current, new, float(t[0]), exc.blend)))
        self._excitation = exc

    def set_force(self, value: npt.ArrayLike | None) -> None:
        """Constant-force mode from the next sample on, bypassing the damping controller.

        ``value`` (N, scalar or shape ``(J,)``) is clamped to ``[0, F_max]`` (``saturated`` where it
        had to be); the piezo lag still applies. ``None`` returns to damping control. For the
        identification experiments of Tables I and II.
        """
        if value is None:
            f = None
        else:
            f = np.array(np.broadcast_to(np.asarray(value, dtype=np.float64), (self.joints,)))
            if not np.all(np.isfinite(f)):
                raise ValueError(f"force: must be finite, got {value!r}")
        self._invalidate()
        self._forces = [e for e in self._forces if e[0] < self._seq]
        self._forces.append((self._seq, f))

    def set_closed_loop(self, on: bool) -> None:
        """Closed-loop damping control (True) or eq. 25 open loop (False) from the next sample
        on; the controller's learning runs in both from the first call on (see the
        ``closed_loop`` parameter)."""
        if not isinstance(on, bool | np.bool_):
            raise ValueError(f"closed_loop: must be True or False, got {on!r}")
        if self._learner is None:
            p = self.params
            self._learner = DampingController(
                ControllerParams.of_rig(p, rate=self.rate, delay=2.0 * p.velocity_tau),
                self.joints,
            )
        self._invalidate()
        self._loops = [e for e in self._loops if e[0] < self._seq]
        self._loops.append((self._seq, bool(on)))

    @property
    def closed_loop(self) -> bool | None:
        """The controller's mode from the next sample on (None: open loop, learning nothing)."""
        return self._loops[-1][1]

    @property
    def controller(self) -> DampingController | None:
        """The learning controller, in the state after the last sample computed ahead (None
        before :meth:`set_closed_loop`); for its :attr:`~DampingController.status`."""
        return self._learner

    def controller_status(self) -> list[str]:
        """Per joint, what the damping controller does: ``open loop (eq. 25)`` without a
        learning controller, else its :attr:`~sim.control.DampingController.status`."""
        if self._learner is None or self.closed_loop is None:
            return ["open loop (eq. 25)"] * self.joints
        self._learner.with_loop(bool(self.closed_loop))
        return self._learner.status

    # ---------------------------------------------------------------- stepping

    def step(self) -> RigSample:
        """The next sample (advances one sample period)."""
        block = self._ensure()
        i = self._seq - block.k0
        r = block.rows
        sample = RigSample(
            self._seq, self._seq / self.rate, *(r[name][i].copy() for name in SIGNALS)
        )
        self._seq += 1
        return sample

    def computed_ahead(self) -> int:
        """Samples from the next one on that are computed already (0: the next :meth:`step` or
        :meth:`run` computes a block of :data:`BLOCK`)."""
        b = self._block
        return b.stop - self._seq if b is not None and b.k0 <= self._seq < b.stop else 0

    def rewind(self, seq: int) -> None:
        """Go back to sample ``seq`` of the samples computed last, so that they come again.

        For a real-time loop that runs the rig ahead of its deadlines: a live change (a
        reference, an excitation) that must apply from the next sample not yet published
        rewinds to it first. Samples before ``seq`` stay as they were; the later ones are the
        same as before unless a setting changes. ``seq`` must be within the last two blocks
        computed (at least :data:`BLOCK` samples back), and not before a setting changed.
        """
        b, p = self._block, self._prev
        if isinstance(seq, bool) or not isinstance(seq, int | np.integer):
            raise ValueError(f"seq: must be an integer, got {seq!r}")
        if b is not None and p is not None and p.k0 <= seq < b.k0 <= self._seq:
            self._block, self._prev = p, None  # the later block is computed again from p's end
        elif b is None or not b.k0 <= seq <= self._seq:
            lo = "-" if b is None else (p or b).k0
            raise ValueError(f"seq: {seq} is not within the samples computed last ({lo}..)")
        self._seq = int(seq)

    def run(self, n: int) -> SimResult:
        """The next ``n`` samples as arrays (same values as ``n`` calls of :meth:`step`)."""
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
            raise ValueError(f"n: must be an integer >= 0, got {n!r}")
        chunks: dict[str, list[np.ndarray]] = {name: [] for name in SIGNALS}
        laws: list[np.ndarray | None] = []
        k0 = self._seq
        end = k0 + int(n)
        while self._seq < end:
            block = self._ensure()
            i0 = self._seq - block.k0
            i1 = min(block.stop, end) - block.k0
            for name in SIGNALS:
                chunks[name].append(block.rows[name][i0:i1])
            laws.append(block.rows["_law"][i0:i1] if "_law" in block.rows else None)
            self._seq += i1 - i0
        seq = np.arange(k0, end, dtype=np.int64)
        j = self.joints
        arrays = {
            name: (
                np.concatenate(c) if c else np.empty((0, j), bool if name == "saturated" else float)
            )
            for name, c in chunks.items()
        }
        law = None
        if any(x is not None for x in laws):
            nominal = ControllerParams.of_rig(self.params).nominal
            law = np.concatenate([
                x if x is not None else np.broadcast_to(nominal, (c.shape[0], j, 4))
                for x, c in zip(laws, chunks["velocity"], strict=True)
            ])  # fmt: skip
        return SimResult(
            t=seq / self.rate, seq=seq, params=self.params, rate=self.rate, law_params=law,
            **arrays,
        )  # fmt: skip

    # ---------------------------------------------------------------- engine

    def _spawn_hand_rngs(self) -> list[np.random.Generator]:
        return [np.random.default_rng(ss.spawn(1)[0]) for ss in self._hand_seeds]

    def _invalidate(self) -> None:
        """Forget the samples computed past the current one (a setting changes from here)."""
        b = self._block
        if b is not None and self._seq < b.stop:
            self._resume = b.state_before(self._seq)
            self._block = self._prev = None

    def _ensure(self) -> _Block:
        b = self._block
        if b is not None and b.k0 <= self._seq < b.stop:
            return b
        state = b.state_end if b is not None else self._resume
        # b, if any, ends where the new block starts: kept, with what it needs (see rewind)
        self._keep_from = b.k0 if b is not None else self._seq
        self._block, self._prev = self._compute(self._seq, BLOCK, state), b
        self._resume = None
        return self._block

    def _hand_at(self, k: int) -> Trajectory:
        return [traj for k_start, traj in self._hand if k_start <= k][-1]

    def _hand_eval(self, k0: int, t: FloatArray) -> tuple[FloatArray, FloatArray]:
        n = t.shape[0]
        starts = [k for k, _ in self._hand]
        parts = []
        for e, (k_start, traj) in enumerate(self._hand):
            lo = max(k_start - k0, 0)
            hi = min(starts[e + 1] - k0, n) if e + 1 < len(starts) else n
            if hi > lo:
                parts.append(traj.evaluate(t[lo:hi]))
        if len(parts) == 1:
            return parts[0]
        return np.concatenate([p for p, _ in parts]), np.concatenate([v for _, v in parts])

    def _reference(self, k0: int, n: int) -> FloatArray:
        d = np.empty((n, self.joints))
        for k_start, prof, idx in self._refs:
            lo = max(k_start - k0, 0)
            if lo < n:
                tp = (np.arange(k0 + lo, k0 + n) - k_start) / self.rate
                d[lo:, idx] = prof.value(tp)[:, None]
        return d

    def _command(self, k0: int, n: int, d: FloatArray, v_meas: FloatArray) -> FloatArray:
        raw = np.empty((n, self.joints))
        starts = [k for k, _ in self._forces]
        for e, (k_start, f) in enumerate(self._forces):
            lo = max(k_start - k0, 0)
            hi = min(starts[e + 1] - k0, n) if e + 1 < len(starts) else n
            if hi <= lo:
                continue
            if f is None:
                raw[lo:hi] = self._controller.raw(d[lo:hi], v_meas[lo:hi])
            else:
                raw[lo:hi] = f
        return raw

    def _noise(self, k0: int, n: int) -> FloatArray:
        p = self.params
        out = np.zeros((n, self.joints))
        if p.torque_noise == 0 and p.spike_rate == 0:
            return out
        b0, b1 = k0 // NOISE_BLOCK, (k0 + n - 1) // NOISE_BLOCK
        while self._noise_next <= b1:  # every joint's stream draws its blocks in order
            draws = [
                (g.standard_normal(NOISE_BLOCK), g.random(NOISE_BLOCK), g.random(NOISE_BLOCK))
                for g in self._noise_rngs
            ]
            self._noise_cache[self._noise_next] = tuple(  # type: ignore[assignment]
                np.stack([d[i] for d in draws], axis=1) for i in range(3)
            )
            self._noise_next += 1
        for b in [b for b in self._noise_cache if b < self._keep_from // NOISE_BLOCK]:
            del self._noise_cache[b]
        gauss, u_spike, u_sign = (
            np.concatenate([self._noise_cache[b][i] for b in range(b0, b1 + 1)]) for i in range(3)
        )
        s = k0 - b0 * NOISE_BLOCK
        gauss, u_spike, u_sign = gauss[s : s + n], u_spike[s : s + n], u_sign[s : s + n]
        out = p.torque_noise * gauss
        if p.spike_rate > 0:
            spike = np.where(u_sign < 0.5, -p.spike_amplitude, p.spike_amplitude)
            out = out + np.where(u_spike < p.spike_rate * self.dt, spike, 0.0)
        return out

    def _prune(self, k0: int) -> None:
        """Drop settings superseded before sample ``k0`` and trajectory pieces before it."""
        t0 = k0 / self.rate
        live = [e for e in self._hand if e[0] <= k0]
        self._hand = [e for e in self._hand if e[0] > k0]
        if live:
            self._hand.insert(0, (live[-1][0], live[-1][1].simplify(t0)))
        for _, traj in self._hand:
            traj.forget_before(t0)
        forces = [e for e in self._forces if e[0] <= k0]
        self._forces = forces[-1:] + [e for e in self._forces if e[0] > k0]
        loops = [e for e in self._loops if e[0] <= k0]
        self._loops = loops[-1:] + [e for e in self._loops if e[0] > k0]
        covered: set[int] = set()
        keep = []
        for entry in reversed(self._refs):
            k_start, _, idx = entry
            if k_start > k0:
                keep.append(entry)
                continue
            new = set(idx.tolist()) - covered
            if new:
                keep.append(entry)
                covered |= new
        self._refs = keep[::-1]

    def _compute(self, k0: int, n: int, state: _State | None) -> _Block:
        """Samples ``k0 .. k0 + n - 1`` from the engine state just before ``k0``."""
        p = self.params
        self._prune(self._keep_from)  # (<= k0: the block before is kept, see _ensure)
        k = np.arange(k0, k0 + n)
        t = k / self.rate
        phi, vel = self._hand_eval(k0, t)
        enc = quantise(phi, p.encoder_bits)
        if state is None:  # power-up: filter at rest at the first reading, plates released
            zero = np.zeros(self.joints)
            diff0 = DiffState(enc[0].copy(), enc[0].copy(), zero, zero.copy())
            state = _State(diff0, zero.copy(), zero.copy())
        # measured velocity
        if self._diff is not None:
            v_meas, diff_end = self._diff.run(enc, state.diff)
        else:
            v_meas = vel.copy()
            d0 = state.diff
            u2 = enc[-2] if n > 1 else d0.u1
            y2 = v_meas[-2] if n > 1 else d0.y1
            diff_end = DiffState(enc[-1].copy(), u2.copy(), v_meas[-1].copy(), y2.copy())
        # damping controller (eq. 25) or constant force, clamped; piezo lag
        d_ref = self._reference(k0, n)
        if not math.isinf(self.max_slew):
            prev = d_ref[0] if state.damping is None else state.damping
            d_ref = slew_limit(prev, d_ref, self.max_slew * self.dt)
        raw = self._command(k0, n, d_ref, v_meas)
        # friction state: normalised bristle deflection z
        if p.presliding > 0:
            a_z, b_z = friction.presliding_step(
                vel, self.dt, p.presliding, p.relax_time, p.stiction, p.v_stribeck
            )
            z = np.empty_like(vel)
            zi = state.z
            for i in range(n):
                zi = a_z[i] * zi + b_z[i]
                z[i] = zi
            z[np.abs(z) < Z_FLOOR] = 0.0
        else:
            z = friction.stribeck_ratio(vel, p.stiction, p.v_stribeck) * np.sign(vel)
        noise = self._noise(k0, n)
        loop = self._loop_rows(k0, n)
        extra: dict[str, np.ndarray] = {}
        ctrl_end = state.ctrl
        if self._learner is not None and any(x is not None for x in loop):
            raw, ctrl_end, extra = self._learning_block(
                k0, n, d_ref, v_meas, raw, loop, state, phi, enc, vel, z, noise
            )
        saturated = (raw < 0.0) | (raw > p.F_max)
        cmd = np.minimum(np.maximum(raw, 0.0), p.F_max)
        if self._lag == 1.0:
            force = cmd
        else:
            force = np.empty_like(cmd)
            a, f = self._lag, state.force
            for i in range(n):
                f = f + a * (cmd[i] - f)
                force[i] = f
            force[np.abs(force) < FORCE_FLOOR] = 0.0  # once a block (the next starts from it)
        # the damper's torque and the sensors
        tau_c = (p.mu_p + p.mu_a * force) * z + (p.C_p + p.C_a * force) * vel
        tau_t = (p.K * (1.0 + p.spring_error)) * phi + tau_c + noise
        torque = tau_t - p.K * enc
        moving = np.abs(vel) >= TRUE_DAMPING_V_MIN
        true_damping = np.where(moving, tau_c / np.where(moving, vel, 1.0), d_ref)
        rows = dict(
            position=enc,
            velocity=v_meas,
            torque=torque,
            normal_force=force,
            damping_ref=d_ref,
            true_position=phi,
            true_velocity=vel,
            true_torque=tau_c,
            true_damping=true_damping,
            saturated=saturated,
            _z=z,
            **extra,
        )
        end = _State(diff_end, force[-1].copy(), z[-1].copy(), d_ref[-1].copy(), ctrl_end)
        return _Block(k0, rows, state, end, self._learner)

    def _loop_rows(self, k0: int, n: int) -> list[bool | None]:
        """The controller mode (:meth:`set_closed_loop`) of samples ``k0 .. k0 + n - 1``."""
        out: list[bool | None] = [None] * n
        for k_start, on in self._loops:
            lo = max(k_start - k0, 0)
            if lo < n:
                out[lo:] = [on] * (n - lo)
        return out

    def _learning_block(
        self,
        k0: int,
        n: int,
        d_ref: FloatArray,
        v_meas: FloatArray,
        raw: FloatArray,
        loop: list[bool | None],
        state: _State,
        phi: FloatArray,
        enc: FloatArray,
        vel: FloatArray,
        z: FloatArray,
        noise: FloatArray,
    ) -> tuple[FloatArray, dict[str, FloatArray], dict[str, np.ndarray]]:
        """The block sample by sample with the learning controller: at sample ``k`` it
        commands eq. 25 at ``v_m[k]`` with what it learned from the samples before, then learns
        from sample ``k``'s measured velocity, torque and force (the same arithmetic as
        :meth:`_compute`'s, so the rows it returns are the ones that block computes).

        Returns the raw commands, the controller's state after the block, and the rows
        ``_learn`` (n,) (learning on) and ``_law`` (n, J, 4) (eq. 25's parameters at each
        sample: :func:`sim.control.rendered_damping`'s ``law_params``).
        """
        p, ctrl = self.params, self._learner
        assert ctrl is not None
        ctrl.set_state(state.ctrl if state.ctrl is not None else ctrl.fresh_state())
        controlled = np.zeros(n, dtype=bool)
        starts = [k for k, _ in self._forces]
        for e, (k_start, f) in enumerate(self._forces):
            lo = max(k_start - k0, 0)
            hi = min(starts[e + 1] - k0, n) if e + 1 < len(starts) else n
            if hi > lo and f is None:
                controlled[lo:hi] = True
        raw = raw.copy()
        learn = np.array([x is not None for x in loop])
        closed = np.array([bool(x) for x in loop])
        law = np.empty((n, self.joints, 4))
        st, c = ctrl._state, ctrl.params
        _learning_loop(
            d_ref, v_meas, raw, controlled, learn, closed, state.force.copy(), self._lag,
            p.F_max, FORCE_FLOOR, p.mu_p, p.mu_a, p.C_p, p.C_a, p.K * (1.0 + p.spring_error),
            p.K, phi, enc, vel, z, noise, law, ctrl.params.nominal,
            st["A"], st["b"], st["x"], st["count"], st["e2"], st["e2_nom"], st["rejected"],
            st["buf"], st["pos"], 1.0 / c.prior**2, ctrl._lam, c.noise, c.v_min, c.reject,
            c.memory * c.rate, c.bound, ctrl._warmup, st["law"],
        )  # fmt: skip
        ctrl.with_loop(bool(closed[-1]))
        return raw, ctrl.get_state(), {"_learn": learn, "_law": law}


@numba.njit(cache=True)
def _learning_loop(
    d_ref,
    v_meas,
    raw,
    controlled,
    learn,
    closed,
    f,
    a,
    f_max,
    floor,
    mu_p,
    mu_a,
    c_p,
    c_a,
    k_spring,
    k,
    phi,
    enc,
    vel,
    z,
    noise,
    law_out,
    th0,
    A,
    b,
    x,
    count,
    e2,
    e2_nom,
    rejected,
    buf,
    pos,
    a0,
    lam,
    sigma,
    v_min,
    reject,
    stuck_after,
    bound,
    warmup,
    law,
):  # pragma: no cover - compiled
    """:meth:`Rig._learning_block`'s loop (see there), compiled: eq. 25 with the controller's
    parameters, the clamp, the piezo lag, the torque the sensors read, and the learning."""
    n, jn = raw.shape
    use = np.zeros(jn, dtype=np.bool_)
    vs = np.empty(jn)
    ts = np.empty(jn)
    fs = np.empty(jn)
    for i in range(n):
        for j in range(jn):
            for m in range(4):
                law_out[i, j, m] = law[j, m] if (learn[i] and closed[i]) else th0[m]
            if learn[i] and controlled[i]:
                av = abs(v_meas[i, j])
                cp, ca, mp, ma = (
                    law_out[i, j, 0],
                    law_out[i, j, 1],
                    law_out[i, j, 2],
                    law_out[i, j, 3],
                )
                raw[i, j] = (d_ref[i, j] * av - cp * av - mp) / (ca * av + ma)
            cmd = min(max(raw[i, j], 0.0), f_max)
            f[j] = cmd if a == 1.0 else f[j] + a * (cmd - f[j])
            fl = f[j] if (a == 1.0 or abs(f[j]) >= floor) else 0.0
            tau_c = (mu_p + mu_a * fl) * z[i, j] + (c_p + c_a * fl) * vel[i, j]
            vs[j] = v_meas[i, j]
            ts[j] = (k_spring * phi[i, j] + tau_c + noise[i, j]) - k * enc[i, j]
            fs[j] = fl
        if learn[i]:
            _learn_kernel(
                vs,
                ts,
                fs,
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
                sigma,
                v_min,
                f_max,
                reject,
                stuck_after,
                bound,
                warmup,
                law,
                use,
            )


def simulate(
    duration: float,
    joints: int = 1,
    seed: int = 0,
    excitation: Excitation | Mapping[str, Any] | None = None,
    reference: Profile | Mapping[str, Any] | None = None,
    params: RigParams | None = None,
    force: npt.ArrayLike | None = None,
    rate: float = 1000.0,
    closed_loop: bool | None = None,
) -> SimResult:
    """Run a fresh :class:`Rig` for ``duration`` s (``round(duration * rate)`` samples)."""
    if (
        isinstance(duration, bool)
        or not isinstance(duration, int | float)
        or not (math.isfinite(duration) and duration >= 0)
    ):
        raise ValueError(f"duration: must be a finite number >= 0, got {duration!r}")
    rig = Rig(params, joints, seed, rate, excitation, reference, force, closed_loop)
    return rig.run(round(duration * rate))
