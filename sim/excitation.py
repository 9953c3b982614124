"""The hand that moves the link: excitation parameters and the trajectories they produce.

In the paper's experiments the motor is held still and the link is moved by hand (Sec. III-C). The
hand is modelled as a stiff position source: ``phi(t)`` is prescribed kinematically and is ``C^2``
(position, velocity and acceleration continuous) through every change of motion, so the damper
torque is a function of the prescribed motion only.

Kinds of motion (:class:`Excitation` ``kind``):

``"manual"``
    Band-limited random motion like a hand's: a chain of minimum-jerk strokes (quintic, rest to
    rest) between random targets ``offset +- amplitude * U(0.5, 1.5)``, reversing side with
    probability 0.85. Each stroke lasts half a period of a frequency drawn log-uniformly in
    ``[f_min, f_max]``, lengthened if needed so its peak velocity ``1.875 d / T`` stays below
    ``v_max``. After a stroke, with probability ``pause_probability``, the hand pauses 0.1-0.5 s.
``"sine"``
    ``offset + amplitude sin(2 pi frequency t + phase)``.
``"chirp"``
    ``offset + amplitude sin(theta(t))`` with a smooth frequency sweep
    ``f(t) = f_min + (f_max - f_min) (1 - cos(pi t / sweep)) / 2`` (up in ``sweep`` s, then down, ...).
``"hold"``
    The hand stops (within ``blend`` s) and holds the link still.

Periodic holds (any kind but ``"hold"``): with ``hold_duration > 0`` the hand stops and holds the link
exactly still for ``hold_duration`` s in every period of ``hold_every`` s (a hold ends each period);
it decelerates over ``blend`` s before each hold and resumes from the held position after it.

Changing the excitation while running never makes the position jump: the new motion restarts from
the current position (sine and chirp phase-matched to it) and the two are cross-faded over
``blend`` s with a quintic smoothstep.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

KINDS = ("manual", "sine", "chirp", "hold")
#: largest value of each bounded field (rad, Hz, rad/s, s); |offset| <= OFFSET_MAX rad. With
#: these a sine's velocity is at most 2 pi 20 Hz 10 rad = 1257 rad/s, and the torque at the
#: highest damping (100 N m s/rad) about 1.3e5 N m: within the wire's bounds (1e6).
_MAX = {
    "amplitude": 10.0,
    "frequency": 20.0,
    "f_min": 20.0,
    "f_max": 20.0,
    "v_max": 100.0,
    "sweep": 1e6,
    "hold_duration": 1e6,
    "hold_every": 1e6,
    "blend": 60.0,
}
OFFSET_MAX = 100.0


@dataclass(frozen=True)
class Excitation:
    """Parameters of the hand motion (see the module docstring for what each kind does).

    Parameters
    ----------
    kind : str
        ``"manual"``, ``"sine"``, ``"chirp"`` or ``"hold"``.
    amplitude : float
        rad, in [0, 10]. Sine/chirp amplitude; manual: typical stroke end, targets at
        ``amplitude * U(0.5, 1.5)`` either side of ``offset``.
    frequency : float
        Hz, in (0, 20]. Sine frequency.
    f_min, f_max : float
        Hz, ``0 < f_min <= f_max <= 20``. Manual: band of the strokes (a stroke lasts ``1 / (2 f)``);
        chirp: the sweep's bottom and top.
    sweep : float
        s, > 0. Chirp: time to sweep from ``f_min`` to ``f_max``.
    v_max : float
        rad/s, in (0, 100]. Manual: cap on each stroke's peak velocity.
    pause_probability : float
        In [0, 1]. Manual: probability of a short pause (0.1-0.5 s) after a stroke.
    offset : float
        rad, in [-100, 100]. Centre of the motion; where the link starts and ``"hold"`` holds at start.
    hold_duration : float
        s, >= 0. Periodic holds: time held exactly still in each ``hold_every``; 0 disables.
    hold_every : float
        s. Period of the holds; must exceed ``hold_duration + 2 * blend`` when holds are on.
    blend : float
        s, >= 0.01. Duration of the smooth transitions (live changes, stopping, resuming).
    """

    kind: str = "manual"
    amplitude: float = 0.6
    frequency: float = 0.5
    f_min: float = 0.2
    f_max: float = 2.0
    sweep: float = 20.0
    v_max: float = 2.0
    pause_probability: float = 0.1
    offset: float = 0.0
    hold_duration: float = 0.0
    hold_every: float = 10.0
    blend: float = 0.5

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind: must be one of {KINDS}, got {self.kind!r}")
        for f in fields(self):
            if f.name == "kind":
                continue
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{f.name}: must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"{f.name}: must be finite, got {value!r}")
            object.__setattr__(self, f.name, float(value))
        for name in ("frequency", "f_min", "sweep", "v_max"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        # upper bounds: a hand's motion, with room to spare; far beyond (an amplitude and offset
        # of 1e308 were accepted once) the rig's state overflows and no later change recovers it
        for name, hi in _MAX.items():
            if getattr(self, name) > hi:
                raise ValueError(f"{name}: must be at most {hi:g}, got {getattr(self, name)}")
        if self.amplitude < 0:
            raise ValueError(f"amplitude: must be >= 0, got {self.amplitude}")
        if abs(self.offset) > OFFSET_MAX:
            raise ValueError(
                f"offset: must be in [-{OFFSET_MAX:g}, {OFFSET_MAX:g}], got {self.offset}"
            )
        if self.f_max < self.f_min:
            raise ValueError(f"f_max: must be >= f_min ({self.f_min}), got {self.f_max}")
        if not 0.0 <= self.pause_probability <= 1.0:
            raise ValueError(f"pause_probability: must be in [0, 1], got {self.pause_probability}")
        if self.blend < 0.01:
            raise ValueError(f"blend: must be >= 0.01 s, got {self.blend}")
        if self.hold_duration < 0:
            raise ValueError(f"hold_duration: must be >= 0, got {self.hold_duration}")
        if self.hold_duration > 0 and self.hold_every <= self.hold_duration + 2 * self.blend:
            raise ValueError(
                f"hold_every: must exceed hold_duration + 2 * blend (the hold and a "
                f"transition before and after it: {self.hold_duration:g} + 2 * "
                f"{self.blend:g} = {self.hold_duration + 2 * self.blend:g} s), "
                f"got {self.hold_every:g}"
            )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Excitation:
        """From a dict of fields; missing fields take their defaults, unknown ones raise."""
        if not isinstance(d, Mapping):
            raise ValueError(f"excitation: expected a dict, got {type(d).__name__}")
        for key in d:
            if key not in _FIELDS:
                raise ValueError(f"{key}: not an Excitation field")
        return cls(**d)


_FIELDS = frozenset(f.name for f in fields(Excitation))


def as_excitation(e: Excitation | Mapping[str, Any] | None) -> Excitation:
    if e is None:
        return Excitation()
    if isinstance(e, Excitation):
        return e
    return Excitation.from_dict(e)


# --------------------------------------------------------------------------------------------
# Trajectories: pure functions of time (with deterministic, lazily filled caches), shape (n, J).


def smoothstep(u: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Quintic smoothstep ``s = 10u^3 - 15u^4 + 6u^5`` on [0, 1] and ``ds/du = 30u^2 (1-u)^2``.

    ``s, s', s''`` are 0 at ``u = 0`` and ``1, 0, 0`` at ``u = 1`` (the minimum-jerk profile).
    """
    u = np.minimum(np.maximum(u, 0.0), 1.0)
    u2 = u * u
    s = u2 * u * (10.0 + u * (-15.0 + 6.0 * u))
    w = u * (1.0 - u)
    return s, 30.0 * w * w


class Trajectory:
    """``phi(t), phidot(t)`` of J joints; ``evaluate`` needs non-decreasing start times."""

    def evaluate(self, t: FloatArray) -> tuple[FloatArray, FloatArray]:
        raise NotImplementedError

    def forget_before(self, t: float) -> None:
        """Drop cached pieces that end before ``t`` (never evaluated again)."""

    def simplify(self, t: float) -> Trajectory:
        """An equivalent trajectory for times >= ``t``."""
        return self


class Still(Trajectory):
    """The link held still at ``position`` (J,)."""

    def __init__(self, position: FloatArray) -> None:
        self.position = np.array(position, dtype=np.float64)

    def evaluate(self, t: FloatArray) -> tuple[FloatArray, FloatArray]:
        n = t.shape[0]
        phi = np.broadcast_to(self.position, (n, self.position.shape[0])).copy()
        return phi, np.zeros_like(phi)


class Blend(Trajectory):
    """Cross-fade from ``old`` to ``new`` over ``[t0, t0 + duration]`` with :func:`smoothstep`.

    ``phi = phi_old + s (phi_new - phi_old)``; ``C^2`` because ``s', s''`` vanish at both ends.
    """

    def __init__(self, old: Trajectory, new: Trajectory, t0: float, duration: float) -> None:
        self.old, self.new, self.t0, self.duration = old, new, float(t0), float(duration)
        self.t1 = self.t0 + self.duration

    def evaluate(self, t: FloatArray) -> tuple[FloatArray, FloatArray]:
        i0 = int(np.searchsorted(t, self.t0, side="left"))
        i1 = int(np.searchsorted(t, self.t1, side="left"))
        parts_p, parts_v = [], []
        if i0 > 0:
            p, v = self.old.evaluate(t[:i0])
            parts_p.append(p)
            parts_v.append(v)
        if i1 > i0:
            tb = t[i0:i1]
            po, vo = self.old.evaluate(tb)
            pn, vn = self.new.evaluate(tb)
            s, ds = smoothstep((tb - self.t0) / self.duration)
            s, ds = s[:, None], ds[:, None] / self.duration
            dp = pn - po
            parts_p.append(po + s * dp)
            parts_v.append(vo + s * (vn - vo) + ds * dp)
        if i1 < t.shape[0]:
            p, v = self.new.evaluate(t[i1:])
            parts_p.append(p)
            parts_v.append(v)
        if len(parts_p) == 1:
            return parts_p[0], parts_v[0]
        return np.concatenate(parts_p), np.concatenate(parts_v)

    def forget_before(self, t: float) -> None:
        self.old.forget_before(t)
        self.new.forget_before(t)

    def simplify(self, t: float) -> Trajectory:
        if t >= self.t1:
            return self.new.simplify(t)
        self.old = self.old.simplify(t)
        self.new = self.new.simplify(t)
        return self


def _phase_at(x: FloatArray, v: FloatArray) -> FloatArray:
    """Phase ``theta`` with ``sin(theta) = clip(x)`` on the branch whose ``cos`` has the sign of ``v``."""
    s = np.arcsin(np.clip(x, -1.0, 1.0))
    return np.where(v < 0, np.pi - s, s)


class Sine(Trajectory):
    """``offset + A sin(2 pi f (t - t0) + phase)``, phase (J,)."""

    def __init__(self, exc: Excitation, t0: float, phase: FloatArray) -> None:
        self.offset, self.amp = exc.offset, exc.amplitude
        self.omega = 2.0 * math.pi * exc.frequency
        self.t0, self.phase = float(t0), np.asarray(phase, dtype=np.float64)

    def evaluate(self, t: FloatArray) -> tuple[FloatArray, FloatArray]:
        th = self.omega * (t - self.t0)[:, None] + self.phase
        return self.offset + self.amp * np.sin(th), (self.amp * self.omega) * np.cos(th)


class Chirp(Trajectory):
    """``offset + A sin(theta)``, ``theta' = 2 pi f(t)`` with the raised-cosine sweep of the module doc.

    .. math:: \\theta(\\tau) = \\theta_0 + 2\\pi\\left[f_{min}\\tau + \\frac{\\Delta f}{2}
              \\left(\\tau - \\frac{S}{\\pi}\\sin\\frac{\\pi\\tau}{S}\\right)\\right]
    """

    def __init__(self, exc: Excitation, t0: float, phase: FloatArray) -> None:
        self.offset, self.amp = exc.offset, exc.amplitude
        self.f0, self.df, self.sweep = exc.f_min, exc.f_max - exc.f_min, exc.sweep
        self.t0, self.phase = float(t0), np.asarray(phase, dtype=np.float64)

    def evaluate(self, t: FloatArray) -> tuple[FloatArray, FloatArray]:
        tau = t - self.t0
        w = math.pi / self.sweep
        cyc = 2.0 * math.pi * (self.f0 * tau + 0.5 * self.df * (tau - np.sin(w * tau) / w))
        f = self.f0 + 0.5 * self.df * (1.0 - np.cos(w * tau))
        th = cyc[:, None] + self.phase
        return self.offset + self.amp * np.sin(th), (self.amp * 2.0 * math.pi) * f[
            :, None
        ] * np.cos(th)


class Manual(Trajectory):
    """Random minimum-jerk strokes and pauses, one independent stream per joint (module doc)."""

    def __init__(
        self, exc: Excitation, t0: float, start: FloatArray, rngs: list[np.random.Generator]
    ) -> None:
        self.exc = exc
        self.rngs = rngs
        start = np.asarray(start, dtype=np.float64)
        # per joint: stroke start times, durations, start and end positions; last one is a stroke?
        self.t0s: list[list[float]] = [[float(t0)] for _ in rngs]
        self.dur: list[list[float]] = [[0.0] for _ in rngs]
        self.p0: list[list[float]] = [[float(p)] for p in start]
        self.p1: list[list[float]] = [[float(p)] for p in start]
        self.moved = [False for _ in rngs]
        self._arrays: list[tuple[FloatArray, ...] | None] = [None for _ in rngs]
        for j in range(len(rngs)):  # the zero-length seed segment is replaced by a first stroke
            self._draw(j)
            for lst in (self.t0s, self.dur, self.p0, self.p1):
                del lst[j][0]

    def _draw(self, j: int) -> None:
        exc, rng = self.exc, self.rngs[j]
        u = rng.random(4)
        start = self.t0s[j][-1] + self.dur[j][-1]
        p = self.p1[j][-1]
        if self.moved[j] and u[3] < exc.pause_probability:
            dur, target, self.moved[j] = 0.1 + 0.4 * u[0], p, False
        else:
            side = 1.0 if p >= exc.offset else -1.0
            if u[2] < 0.85:
                side = -side
            target = exc.offset + side * exc.amplitude * (0.5 + u[1])
            f = exc.f_min * (exc.f_max / exc.f_min) ** u[0]
            dur = max(0.5 / f, 1.875 * abs(target - p) / exc.v_max, 0.05)
            self.moved[j] = True
        self.t0s[j].append(start)
        self.dur[j].append(dur)
        self.p0[j].append(p)
        self.p1[j].append(target)
        self._arrays[j] = None

    def _joint_arrays(self, j: int, t_end: float) -> tuple[FloatArray, ...]:
        while self.t0s[j][-1] + self.dur[j][-1] <= t_end:
            self._draw(j)
        arrays = self._arrays[j]
        if arrays is None:
            arrays = tuple(np.array(x) for x in (self.t0s[j], self.dur[j], self.p0[j], self.p1[j]))
            self._arrays[j] = arrays
        return arrays

    def evaluate(self, t: FloatArray) -> tuple[FloatArray, FloatArray]:
        n, nj = t.shape[0], len(self.rngs)
        phi = np.empty((n, nj))
        vel = np.empty((n, nj))
        if n == 0:
            return phi, vel
        # the segment of each (sample, joint), as an index into the joints' segments laid end
        # to end; then the arithmetic once on (n, J) arrays, element by element the same as
        # joint by joint (the loop costs a search per joint, not six array passes)
        t_end = float(t[-1])
        parts = [self._joint_arrays(j, t_end) for j in range(nj)]
        idx = np.empty((n, nj), dtype=np.intp)
        offset = 0
        for j, (t0s, _, _, _) in enumerate(parts):
            idx[:, j] = np.maximum(np.searchsorted(t0s, t, side="right") - 1, 0) + offset
            offset += t0s.shape[0]
        t0s, dur, p0, p1 = (np.concatenate([a[k] for a in parts])[idx] for k in range(4))
        s, ds = smoothstep((t[:, None] - t0s) / dur)
        d = p1 - p0
        np.add(p0, d * s, out=phi)
        np.divide(d * ds, dur, out=vel)
        return phi, vel

    def forget_before(self, t: float) -> None:
        for j in range(len(self.rngs)):
            k = 0
            while k < len(self.t0s[j]) - 1 and self.t0s[j][k] + self.dur[j][k] < t:
                k += 1
            if k:
                for lst in (self.t0s, self.dur, self.p0, self.p1):
                    del lst[j][:k]
                self._arrays[j] = None


MotionFactory = Callable[[float, FloatArray, FloatArray], Trajectory]


class HoldCycles(Trajectory):
    """Motion interrupted by holds: in each period ``P = hold_every`` starting at ``t0 + i P``,

    move, stop over ``blend`` s (cross-fade to the stopping point ``c_i = phi + phidot blend / 2``),
    hold ``c_i`` exactly for ``hold_duration`` s; the next period's motion restarts from ``c_i``.
    Periods are built in order, on demand, and cached, so the result is a function of time only.
    """

    def __init__(
        self, exc: Excitation, t0: float, start: FloatArray, v0: FloatArray, make: MotionFactory
    ) -> None:
        self.exc, self.t0, self.make = exc, float(t0), make
        self.period = exc.hold_every
        self._start = (np.asarray(start, dtype=np.float64), np.asarray(v0, dtype=np.float64))
        self._cycles: dict[int, tuple[Trajectory, FloatArray]] = {}
        self._first = 0

    def _cycle(self, i: int) -> Trajectory:
        while i not in self._cycles:
            k = max(self._cycles) + 1 if self._cycles else 0
            a = self.t0 + k * self.period
            if k == 0:
                motion = self.make(a, *self._start)
            else:
                c = self._cycles[k - 1][1]
                motion = Blend(Still(c), self.make(a, c, np.zeros_like(c)), a, self.exc.blend)
            b = a + self.period - self.exc.hold_duration - self.exc.blend
            p, v = motion.evaluate(np.array([b]))
            c_k = p[0] + v[0] * (0.5 * self.exc.blend)
            self._cycles[k] = (Blend(motion, Still(c_k), b, self.exc.blend), c_k)
        return self._cycles[i][0]

    def evaluate(self, t: FloatArray) -> tuple[FloatArray, FloatArray]:
        if t.shape[0] == 0:
            return Still(self._start[0]).evaluate(t)
        idx = np.maximum(np.floor((t - self.t0) / self.period).astype(np.int64), 0)
        if idx[0] == idx[-1]:
            return self._cycle(int(idx[0])).evaluate(t)
        parts_p, parts_v = [], []
        for i in range(int(idx[0]), int(idx[-1]) + 1):
            sel = slice(int(np.searchsorted(idx, i, "left")), int(np.searchsorted(idx, i, "right")))
            if sel.stop > sel.start:
                p, v = self._cycle(i).evaluate(t[sel])
                parts_p.append(p)
                parts_v.append(v)
        return np.concatenate(parts_p), np.concatenate(parts_v)

    def forget_before(self, t: float) -> None:
        i = int(math.floor((t - self.t0) / self.period))
        for k in [k for k in self._cycles if k < i - 1]:
            del self._cycles[k]
        for traj, _ in self._cycles.values():
            traj.forget_before(t)


def start_motion(
    exc: Excitation,
    t0: float,
    position: FloatArray,
    velocity: FloatArray,
    spawn_rngs: Callable[[], list[np.random.Generator]],
) -> Trajectory:
    """The trajectory of ``exc`` started at time ``t0`` from ``position, velocity`` (J,).

    Manual strokes start at rest from ``position``; sine and chirp are phase-matched to it (same
    position if within ``offset +- amplitude``, same direction as ``velocity``); ``"hold"`` stops at
    ``position + velocity * blend / 2``. Periodic holds wrap the motion in :class:`HoldCycles`.
    The caller cross-fades from the previous trajectory (:class:`Blend`), so velocity and
    acceleration mismatches are smoothed out.
    """
    position = np.asarray(position, dtype=np.float64)
    velocity = np.asarray(velocity, dtype=np.float64)
    if exc.kind == "hold":
        return Still(position + velocity * (0.5 * exc.blend))

    def make(t: float, p: FloatArray, v: FloatArray) -> Trajectory:
        if exc.kind == "manual":
            return Manual(exc, t, p, spawn_rngs())
        x = (p - exc.offset) / exc.amplitude if exc.amplitude > 0 else np.zeros_like(p)
        phase = _phase_at(x, v)
        return Sine(exc, t, phase) if exc.kind == "sine" else Chirp(exc, t, phase)

    if exc.hold_duration > 0:
        return HoldCycles(exc, t0, position, velocity, make)
    return make(t0, position, velocity)
