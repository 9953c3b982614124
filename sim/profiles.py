"""Damping reference profiles ``D_d(t)`` for the simulated rig.

Each profile is a frozen dataclass with a vectorised ``value(t)`` (``t`` in seconds since the
profile was applied) and a JSON form that is the wire contract of the reference topic::

    {"profile": "constant", "value": 3.0}
    {"profile": "eq31", "a0": 1.0, "a1": 1.4, "f1": 0.05, "a2": 1.7, "f2": 0.1}
    {"profile": "steps", "values": [2.0, 4.0, 3.0], "period": 5.0}
    {"profile": "sine", "mean": 3.0, "amplitude": 1.0, "frequency": 0.1}
    {"profile": "ramp", "start": 1.0, "end": 5.0, "duration": 30.0}

Every form also takes an optional ``"joint"`` (int): the rig then applies the reference to that
joint only. Only the ``eq31`` keys have defaults (the paper's eq. 31); the other keys are required.
A profile whose damping leaves ``[0, D_MAX]`` anywhere in its range is rejected, and so is a
frequency above ``F_MAX``, a period or duration above ``T_MAX``, an amplitude beyond ``D_MAX``
or more than ``MAX_STEPS`` steps. These are the rules of the wire too: ``vdamp_dash.wire``
validates a reference with :data:`PARAMS`, :data:`VALUE_BOUNDS` and :func:`damping_range`.

References
----------
.. [1] N. Kashiri et al., "Real-Time Damping Estimation for Variable Impedance Actuators",
   Sec. III-C, eq. 31.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

#: largest damping a profile may ask for, Nms/rad
D_MAX = 100.0
#: largest frequency of a profile (Hz): half the 1 kHz sample rate
F_MAX = 500.0
#: longest period or duration of a profile (s)
T_MAX = 1e6
#: the most values of a steps profile
MAX_STEPS = 1000
#: what each kind of parameter may hold: kind -> (low, high, low open). A "damping" is in
#: [0, D_MAX] (implied by the range rule), a "signed" amplitude in [-D_MAX, D_MAX]; "dampings"
#: (the steps' values) is a list of 1 to MAX_STEPS dampings.
VALUE_BOUNDS: dict[str, tuple[float, float, bool]] = {
    "damping": (0.0, D_MAX, False),
    "signed": (-D_MAX, D_MAX, False),
    "frequency": (0.0, F_MAX, False),
    "duration": (0.0, T_MAX, True),
}

FloatArray = npt.NDArray[np.float64]


def _number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{name}: must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name}: must be finite, got {value!r}")
    return value


def _within(value: float, name: str, kind: str) -> None:
    """``value`` within :data:`VALUE_BOUNDS` of ``kind`` (a damping: by the range rule)."""
    if kind == "damping":
        return
    lo, hi, low_open = VALUE_BOUNDS[kind]
    if (value <= lo if low_open else value < lo) or value > hi:
        interval = f"({lo:g}, {hi:g}]" if low_open else f"[{lo:g}, {hi:g}]"  # (the wire's words)
        raise ValueError(f"{name}: must be in {interval}, got {value!r}")


def _range(lo: float, hi: float, names: str) -> None:
    if lo < 0:
        raise ValueError(f"{names}: the damping reaches {lo:g} Nms/rad, below 0")
    if hi > D_MAX:
        raise ValueError(f"{names}: the damping reaches {hi:g} Nms/rad, above {D_MAX:g}")


def _joint(value: Any) -> int | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"joint: must be an integer or null, got {value!r}")
    if value < 0:
        raise ValueError(f"joint: must be >= 0, got {value}")
    return int(value)


@dataclass(frozen=True)
class _Profile:
    """Fields and behaviour common to every profile."""

    #: apply to this joint only (None: every joint)
    joint: int | None = field(default=None, kw_only=True)

    name: ClassVar[str] = ""
    #: JSON key -> attribute name, in wire order
    keys: ClassVar[dict[str, str]] = {}
    #: JSON keys that may be omitted
    optional: ClassVar[frozenset[str]] = frozenset()
    #: JSON key -> kind of value (:data:`VALUE_BOUNDS`, or "dampings")
    kinds: ClassVar[dict[str, str]] = {}

    def __post_init__(self) -> None:
        object.__setattr__(self, "joint", _joint(self.joint))
        for key, attr in self.keys.items():
            if attr != "values":
                object.__setattr__(self, attr, _number(getattr(self, attr), key))
                _within(getattr(self, attr), key, self.kinds[key])
        self._validate()
        lo, hi = self.bounds()
        if lo < 0:
            _range(lo, hi, self._range_fields(lo))
        elif hi > D_MAX:
            _range(lo, hi, self._range_fields(hi))

    def _validate(self) -> None:  # per-profile checks beyond "finite number"
        pass

    def _range_fields(self, bad: float) -> str:
        """The field(s) to blame for the out-of-range damping ``bad``."""
        return ", ".join(self.keys)

    def bounds(self) -> tuple[float, float]:
        """Smallest and largest damping over the profile's range (Nms/rad)."""
        return self.span({key: getattr(self, attr) for key, attr in self.keys.items()})

    @staticmethod
    def span(p: Mapping[str, Any]) -> tuple[float, float]:
        """Smallest and largest damping over the range of the profile of JSON parameters ``p``
        (every key given, numbers checked)."""
        raise NotImplementedError

    def value(self, t: npt.ArrayLike) -> FloatArray:
        """Damping reference ``D_d(t)`` in Nms/rad; ``t`` in seconds since the profile was applied."""
        raise NotImplementedError

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (see the module docstring); ``"joint"`` only when set."""
        out: dict[str, Any] = {"profile": self.name}
        for key, attr in self.keys.items():
            v = getattr(self, attr)
            out[key] = list(v) if isinstance(v, tuple) else v
        if self.joint is not None:
            out["joint"] = self.joint
        return out


@dataclass(frozen=True)
class Constant(_Profile):
    """Constant damping, ``D_d(t) = level`` (JSON key ``"value"``), as in Sec. III-C-1.

    Parameters
    ----------
    level : float
        Damping in Nms/rad, in ``[0, D_MAX]``.
    """

    level: float

    name: ClassVar[str] = "constant"
    keys: ClassVar[dict[str, str]] = {"value": "level"}
    kinds: ClassVar[dict[str, str]] = {"value": "damping"}

    @staticmethod
    def span(p: Mapping[str, Any]) -> tuple[float, float]:
        return p["value"], p["value"]

    def value(self, t: npt.ArrayLike) -> FloatArray:
        return np.full(np.shape(t), self.level)


@dataclass(frozen=True)
class Eq31(_Profile):
    """The time-variant damping of the paper's eq. 31.

    .. math:: D_d(t) = a_0 + a_1 \\sin^2(f_1 \\pi t) + a_2 \\sin^2(f_2 \\pi t)

    The defaults are the paper's, ``D_d(t) = 1 + 1.4 sin^2(0.05 pi t) + 1.7 sin^2(0.1 pi t)``.
    ``f1, f2`` are in Hz-like units as printed (``sin^2(f pi t)`` has period ``1/f`` s), >= 0.
    """

    a0: float = 1.0
    a1: float = 1.4
    f1: float = 0.05
    a2: float = 1.7
    f2: float = 0.1

    name: ClassVar[str] = "eq31"
    keys: ClassVar[dict[str, str]] = {k: k for k in ("a0", "a1", "f1", "a2", "f2")}
    optional: ClassVar[frozenset[str]] = frozenset(keys)
    kinds: ClassVar[dict[str, str]] = {
        "a0": "damping",
        "a1": "signed",
        "f1": "frequency",
        "a2": "signed",
        "f2": "frequency",
    }

    def _range_fields(self, bad: float) -> str:
        if bad < 0:
            names = [k for k in ("a0", "a1", "a2") if getattr(self, k) < 0]
        else:
            names = [k for k in ("a0", "a1", "a2") if getattr(self, k) > 0]
        return ", ".join(names)

    @staticmethod
    def span(p: Mapping[str, Any]) -> tuple[float, float]:
        # sin^2 spans [0, 1]; the bound is attained or approached for f1, f2 > 0 (written
        # without min/max: the wire checks it for every reference it decodes)
        a0, a1, a2 = p["a0"], p["a1"], p["a2"]
        on1, on2 = p["f1"] > 0, p["f2"] > 0
        lo1 = a1 if on1 and a1 < 0.0 else 0.0
        lo2 = a2 if on2 and a2 < 0.0 else 0.0
        hi1 = a1 if on1 and a1 > 0.0 else 0.0
        hi2 = a2 if on2 and a2 > 0.0 else 0.0
        return a0 + lo1 + lo2, a0 + hi1 + hi2

    def value(self, t: npt.ArrayLike) -> FloatArray:
        t = np.asarray(t, dtype=np.float64)
        s1 = np.sin(self.f1 * np.pi * t)
        s2 = np.sin(self.f2 * np.pi * t)
        return self.a0 + self.a1 * s1 * s1 + self.a2 * s2 * s2


@dataclass(frozen=True)
class Steps(_Profile):
    """Piecewise-constant damping: ``values[i]`` held for ``period`` s each, cyclically.

    .. math:: D_d(t) = v_{\\lfloor t / T \\rfloor \\bmod N}
    """

    values: tuple[float, ...]
    period: float

    name: ClassVar[str] = "steps"
    keys: ClassVar[dict[str, str]] = {"values": "values", "period": "period"}
    kinds: ClassVar[dict[str, str]] = {"values": "dampings", "period": "duration"}

    def _validate(self) -> None:
        raw = self.values
        if isinstance(raw, str | bytes | Mapping) or not hasattr(raw, "__iter__"):
            raise ValueError(f"values: must be a list of numbers, got {raw!r}")
        vals = tuple(_number(v, f"values[{i}]") for i, v in enumerate(raw))
        if not vals:
            raise ValueError("values: must not be empty")
        if len(vals) > MAX_STEPS:
            raise ValueError(f"values: at most {MAX_STEPS} steps, got {len(vals)}")
        for i, v in enumerate(vals):
            _range(v, v, f"values[{i}]")
        object.__setattr__(self, "values", vals)

    @staticmethod
    def span(p: Mapping[str, Any]) -> tuple[float, float]:
        return min(p["values"]), max(p["values"])

    def value(self, t: npt.ArrayLike) -> FloatArray:
        t = np.asarray(t, dtype=np.float64)
        idx = np.floor(t / self.period).astype(np.int64) % len(self.values)
        return np.asarray(self.values, dtype=np.float64)[idx]


@dataclass(frozen=True)
class Sine(_Profile):
    """Sinusoidal damping, ``D_d(t) = mean + amplitude sin(2 pi frequency t)``, frequency in Hz."""

    mean: float
    amplitude: float
    frequency: float

    name: ClassVar[str] = "sine"
    keys: ClassVar[dict[str, str]] = {k: k for k in ("mean", "amplitude", "frequency")}
    kinds: ClassVar[dict[str, str]] = {
        "mean": "damping",
        "amplitude": "signed",
        "frequency": "frequency",
    }

    def _range_fields(self, bad: float) -> str:
        return "mean" if (self.mean < 0 or self.mean > D_MAX) else "amplitude"

    @staticmethod
    def span(p: Mapping[str, Any]) -> tuple[float, float]:
        a = abs(p["amplitude"]) if p["frequency"] > 0 else 0.0
        return p["mean"] - a, p["mean"] + a

    def value(self, t: npt.ArrayLike) -> FloatArray:
        t = np.asarray(t, dtype=np.float64)
        return self.mean + self.amplitude * np.sin(2.0 * np.pi * self.frequency * t)


@dataclass(frozen=True)
class Ramp(_Profile):
    """Linear ramp from ``start`` to ``end`` over ``duration`` s, then ``end`` held."""

    start: float
    end: float
    duration: float

    name: ClassVar[str] = "ramp"
    keys: ClassVar[dict[str, str]] = {k: k for k in ("start", "end", "duration")}
    kinds: ClassVar[dict[str, str]] = {"start": "damping", "end": "damping", "duration": "duration"}

    def _range_fields(self, bad: float) -> str:
        return "start" if bad == self.start else "end"

    @staticmethod
    def span(p: Mapping[str, Any]) -> tuple[float, float]:
        return min(p["start"], p["end"]), max(p["start"], p["end"])

    def value(self, t: npt.ArrayLike) -> FloatArray:
        t = np.asarray(t, dtype=np.float64)
        frac = np.clip(t / self.duration, 0.0, 1.0)
        return self.start + (self.end - self.start) * frac


Profile = Constant | Eq31 | Steps | Sine | Ramp

#: "profile" name -> class
PROFILES: dict[str, type[_Profile]] = {c.name: c for c in (Constant, Eq31, Steps, Sine, Ramp)}
#: the parameters of each profile: name -> JSON key -> (kind of value, required)
PARAMS: dict[str, dict[str, tuple[str, bool]]] = {
    name: {key: (c.kinds[key], key not in c.optional) for key in c.keys}
    for name, c in PROFILES.items()
}
#: the defaults of the keys that have one (the paper's eq. 31)
DEFAULTS: dict[str, dict[str, float]] = {
    name: {f.name: f.default for f in fields(c) if f.name in c.optional}
    for name, c in PROFILES.items()
}


def damping_range(name: str, params: Mapping[str, Any]) -> tuple[float, float]:
    """Smallest and largest damping of profile ``name`` with JSON parameters ``params`` (checked
    numbers; defaults for those left out) over its whole range: the range rule of the simulator
    and of the wire."""
    return PROFILES[name].span({**DEFAULTS[name], **params})


def profile_from_dict(d: Mapping[str, Any]) -> Profile:
    """Build a profile from its JSON form (see the module docstring).

    Raises
    ------
    ValueError
        Unknown ``"profile"``, unknown or missing key, wrong type, non-finite number, or a damping
        outside ``[0, D_MAX]`` anywhere in the profile's range. The message starts with the field.
    """
    if not isinstance(d, Mapping):
        raise ValueError(f"profile: expected a dict, got {type(d).__name__}")
    kind = d.get("profile")
    if kind not in PROFILES:
        raise ValueError(f"profile: must be one of {sorted(PROFILES)}, got {kind!r}")
    cls = PROFILES[kind]
    allowed = set(cls.keys) | {"profile", "joint"}
    for key in d:
        if key not in allowed:
            raise ValueError(f"{key}: unknown key for profile {kind!r}")
    kwargs: dict[str, Any] = {}
    for key, attr in cls.keys.items():
        if key in d:
            kwargs[attr] = d[key]
        elif key not in cls.optional:
            raise ValueError(f"{key}: missing (required by profile {kind!r})")
    return cls(**kwargs, joint=d.get("joint"))  # type: ignore[return-value]


def as_profile(p: Profile | Mapping[str, Any]) -> Profile:
    """A profile from a profile or its JSON form."""
    if isinstance(p, _Profile):
        return p  # type: ignore[return-value]
    return profile_from_dict(p)


def slew_limit(previous: npt.ArrayLike, target: npt.ArrayLike, max_step: float) -> FloatArray:
    """The damping followed when it may move at most ``max_step`` per sample towards ``target``.

    .. math::

        d_k = \\begin{cases} r_k & |r_k - d_{k-1}| \\le s \\\\
                             d_{k-1} + s\\,\\mathrm{sign}(r_k - d_{k-1}) & \\text{otherwise}
              \\end{cases}

    with :math:`r_k` the profile's value (``target[k]``), :math:`d_{-1}` = ``previous`` and
    :math:`s` = ``max_step`` (the device's ``--max-slew`` times the sample period). A step
    becomes a ramp of slope :math:`s` per sample; a profile that moves no faster than that is
    followed exactly (bit for bit: where the bound does not bind the value is the target's).

    Parameters
    ----------
    previous : array_like, shape (J,)
        The damping followed at the sample before the first of ``target``.
    target : array_like, shape (n, J)
        The profile's values at the next ``n`` samples.
    max_step : float
        Largest change per sample, >= 0 (``inf``: no limit, the target itself).

    Returns
    -------
    ndarray, shape (n, J)
    """
    r = np.asarray(target, dtype=np.float64)
    d = np.asarray(previous, dtype=np.float64)
    if not max_step >= 0:
        raise ValueError(f"max_step: must be >= 0, got {max_step}")
    if r.shape[0] == 0 or math.isinf(max_step):
        return r.copy()
    first_ok = np.all(np.abs(r[0] - d) <= max_step)
    if first_ok and (r.shape[0] == 1 or np.all(np.abs(np.diff(r, axis=0)) <= max_step)):
        return r.copy()  # the bound never binds
    out = np.empty_like(r)
    for k in range(r.shape[0]):
        step = r[k] - d
        d = np.where(np.abs(step) <= max_step, r[k], d + np.copysign(max_step, step))
        out[k] = d
    return out
