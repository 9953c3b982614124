"""The five message kinds as frozen dataclasses, validated at construction, and their decoders."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Any

import msgspec
import numpy as np

from sim import profiles as sim_profiles
from vdamp_dash.wire.bounds import (
    CONFIG_FIELDS,
    ESTIMATE_BOUNDS,
    LIMIT_DAMPING,
    LIMIT_LEASE,
    MAX_DEPTH,
    MAX_JOINTS,
    MAX_NAME,
    MAX_OWNER,
    MAX_PAYLOAD_BYTES,
    MAX_STEPS,
    SAMPLE_BOUNDS,
    STATUS_BOUNDS,
    VARIANTS,
    WIRE_VERSION,
)
from vdamp_dash.wire.check import (
    _EMPTY,
    BoolArray,
    FloatArray,
    WireError,
    _as_list,
    _bools,
    _check_numbers,
    _check_version,
    _dumps,
    _extra,
    _fail,
    _free_json,
    _frozen,
    _got,
    _integer,
    _matrix,
    _member,
    _messages_equal,
    _number,
    _same_length,
    _show,
    _split,
    _text,
    _typename,
    _vector,
    parse_payload,
    valid_boot,
)
from vdamp_dash.wire.encoders import estimate_payload
from vdamp_dash.wire.keys import KINDS, check_device, parse_key
from vdamp_dash.wire.structs import (
    FAST_ERRORS,
    REFERENCE_DECODERS,
    REFERENCE_STRUCTS,
    UNSET,
    ConfigStruct,
    converted,
    estimate_fields,
    fast_sample_decoder,
    status_struct,
    untyped,
)


def _check_joints(msg: Sample | Estimate, joints: int | None, first: str) -> None:
    if joints is not None and msg.joints != joints:
        _fail(first, f"expected {joints} joints, got {msg.joints}")


_SAMPLE_VECTORS = SAMPLE_BOUNDS


@dataclass(frozen=True, eq=False)
class Sample:
    """One sample of a device's joints, on ``vdamp/D/sample``.

    Parameters
    ----------
    seq : int
        Sample counter, >= 0, increasing by one per sample (a gap means lost samples).
    stamp_ns : int
        Time of the sample, ns since the Unix epoch (or since the start of a recording), >= 0.
    position : array_like, shape (J,)
        Joint angle ``phi``, rad.
    velocity : array_like, shape (J,)
        Joint velocity ``phidot``, rad/s.
    torque : array_like, shape (J,)
        The dissipation torque ``tau``, N m.
    normal_force : array_like, shape (J,), optional
        Normal force of the friction damper, N.
    damping_ref : array_like, shape (J,), optional
        Damping the damping controller is tracking, N m s/rad, in [0, 100].
    true_velocity, true_torque, true_damping : array_like, shape (J,), optional
        Ground truth, published by the simulator only (rad/s, N m, N m s/rad).
    saturated : array_like of bool, shape (J,), optional
        Simulator only: whether the actuator saturated at this sample.
    extra : mapping, optional
        Further fields, carried through unchanged.
    """

    seq: int
    stamp_ns: int
    position: FloatArray
    velocity: FloatArray
    torque: FloatArray
    normal_force: FloatArray | None = None
    damping_ref: FloatArray | None = None
    true_velocity: FloatArray | None = None
    true_torque: FloatArray | None = None
    true_damping: FloatArray | None = None
    saturated: BoolArray | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    __eq__ = _messages_equal
    __hash__ = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        put = object.__setattr__
        put(self, "seq", _integer("seq", self.seq))
        put(self, "stamp_ns", _integer("stamp_ns", self.stamp_ns))
        joints = -1
        for name, lo, hi, required in _SAMPLE_SPEC:
            value = getattr(self, name)
            if value is None and not required:
                continue
            arr = _vector(name, value, lo, hi)
            put(self, name, arr)
            if joints < 0:
                joints = arr.shape[0]
            elif arr.shape[0] != joints:
                _same_length(name, arr, joints, "position")
        if self.saturated is not None:
            put(self, "saturated", _bools("saturated", self.saturated))
            _same_length("saturated", self.saturated, joints, "position")
        put(self, "extra", _extra(_SAMPLE_FIELDS, self.extra))
        if "boot" in self.extra:
            boot = self.extra["boot"]
            if not valid_boot(boot):
                _fail(
                    "boot",
                    "must be a string of at most 64 characters or a 64-bit integer, got "
                    + _show(boot),
                )

    @property
    def joints(self) -> int:
        """``J``, the number of joints."""
        return self.position.shape[0]

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of this sample (with ``"v": 1``)."""
        d: dict[str, Any] = {"v": WIRE_VERSION, "seq": self.seq, "stamp_ns": self.stamp_ns}
        for name in _SAMPLE_VECTORS:
            arr = getattr(self, name)
            if arr is not None:
                d[name] = arr.tolist()
        if self.saturated is not None:
            d["saturated"] = self.saturated.tolist()
        d.update(self.extra)
        return d

    def to_json(self) -> bytes:
        """The payload: compact UTF-8 JSON."""
        return _dumps(self.to_dict())

    @classmethod
    def from_dict(cls, obj: Mapping[str, Any], joints: int | None = None) -> Sample:
        """Validate a decoded JSON object; unknown fields go to ``extra``."""
        ours, other = _split("sample", obj, _SAMPLE_FIELDS, _SAMPLE_REQUIRED, open_=True)
        msg = cls(**ours, extra=other)
        _check_joints(msg, joints, "position")
        return msg


_SAMPLE_FIELDS = frozenset(f.name for f in fields(Sample)) - {"extra"}
_SAMPLE_REQUIRED = ("seq", "stamp_ns", "position", "velocity", "torque")
_SAMPLE_SPEC = tuple(
    (name, lo, hi, name in _SAMPLE_REQUIRED) for name, (lo, hi) in _SAMPLE_VECTORS.items()
)

_EB = ESTIMATE_BOUNDS


@dataclass(frozen=True, eq=False)
class Estimate:
    """The estimator's answer to one sample, on ``vdamp/D/estimate``.

    Parameters
    ----------
    seq, stamp_ns : int
        Those of the sample this estimate answers.
    damping : array_like, shape (J,)
        Estimated damping, N m s/rad.
    torque_est : array_like, shape (J,)
        Torque predicted by the updated model for this sample, N m.
    forgetting : array_like, shape (J,)
        Forgetting factor ``lambda`` used at this sample, in (0, 1].
    weights : array_like, shape (J, n)
        Polynomial coefficients ``w`` per joint, ``1 <= n <= 8``.
    damping_std : array_like, shape (J,)
        1-sigma uncertainty of ``damping``, N m s/rad, >= 0.
    updated : array_like of bool, shape (J,)
        Whether the sample updated the estimator (False: held, rejected or outlier).
    config_rev : int
        Revision of the estimator configuration, >= 0; increases with every accepted config.
    error : array_like, shape (J,), optional
        A-priori prediction error ``tau - v^T w(k-1)``, N m.
    extra : mapping, optional
        Further fields, carried through unchanged.
    """

    seq: int
    stamp_ns: int
    damping: FloatArray
    torque_est: FloatArray
    forgetting: FloatArray
    weights: FloatArray
    damping_std: FloatArray
    updated: BoolArray
    config_rev: int
    error: FloatArray | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    __eq__ = _messages_equal
    __hash__ = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        put = object.__setattr__
        put(self, "seq", _integer("seq", self.seq))
        put(self, "stamp_ns", _integer("stamp_ns", self.stamp_ns))
        put(self, "config_rev", _integer("config_rev", self.config_rev))
        damping = _vector("damping", self.damping, *_EB["damping"])
        put(self, "damping", damping)
        joints = damping.shape[0]
        for name in ("torque_est", "damping_std", "error"):
            value = getattr(self, name)
            if value is not None or name != "error":
                arr = _vector(name, value, *_EB[name])
                _same_length(name, arr, joints, "damping")
                put(self, name, arr)
        forgetting = _vector("forgetting", self.forgetting, *_EB["forgetting"])
        for i, lam in enumerate(forgetting.tolist()):
            if lam <= _EB["forgetting"][0]:  # (the low bound is open: ESTIMATE_OPEN_LOW)
                _fail(f"forgetting[{i}]", f"must be in (0, 1], got {lam!r}")
        _same_length("forgetting", forgetting, joints, "damping")
        put(self, "forgetting", forgetting)
        weights = _matrix("weights", self.weights, *_EB["weights"])
        _same_length("weights", weights, joints, "damping")
        put(self, "weights", weights)
        updated = _bools("updated", self.updated)
        _same_length("updated", updated, joints, "damping")
        put(self, "updated", updated)
        put(self, "extra", _extra(_ESTIMATE_FIELDS, self.extra))

    @property
    def joints(self) -> int:
        """``J``, the number of joints."""
        return self.damping.shape[0]

    @property
    def order(self) -> int:
        """``n``, the number of coefficients per joint."""
        return self.weights.shape[1]

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of this estimate (with ``"v": 1``)."""
        d: dict[str, Any] = {
            "v": WIRE_VERSION,
            "seq": self.seq,
            "stamp_ns": self.stamp_ns,
            "damping": self.damping.tolist(),
            "torque_est": self.torque_est.tolist(),
            "forgetting": self.forgetting.tolist(),
            "weights": self.weights.tolist(),
            "damping_std": self.damping_std.tolist(),
            "updated": self.updated.tolist(),
            "config_rev": self.config_rev,
        }
        if self.error is not None:
            d["error"] = self.error.tolist()
        d.update(self.extra)
        return d

    def to_json(self) -> bytes:
        """The payload: compact UTF-8 JSON, by the wire's one estimate encoder
        (:func:`~vdamp_dash.wire.encoders.estimate_payload`: the bytes the estimator service
        publishes)."""
        return estimate_payload(
            self.seq,
            self.stamp_ns,
            self.damping,
            self.torque_est,
            self.forgetting,
            self.weights,
            self.damping_std,
            self.updated,
            self.config_rev,
            self.error,
            self.extra,
        )

    @classmethod
    def from_dict(cls, obj: Mapping[str, Any], joints: int | None = None) -> Estimate:
        """Validate a decoded JSON object; unknown fields go to ``extra``."""
        ours, other = _split("estimate", obj, _ESTIMATE_FIELDS, _ESTIMATE_REQUIRED, open_=True)
        msg = cls(**ours, extra=other)
        _check_joints(msg, joints, "damping")
        return msg


_ESTIMATE_FIELDS = frozenset(f.name for f in fields(Estimate)) - {"extra"}
_ESTIMATE_REQUIRED = tuple(f.name for f in fields(Estimate) if f.name not in ("error", "extra"))

#: parameters of each reference profile: name -> (kind of value, required), the simulator's
#: (``sim.profiles.PARAMS``). Kinds: "damping", a damping in [0, 100] N m s/rad; "signed", an
#: amplitude in [-100, 100]; "frequency", in [0, 500] Hz; "duration", in (0, 1e6] s;
#: "dampings", a list of 1 to 1000 damping values (``sim.profiles.VALUE_BOUNDS``).
PROFILES: dict[str, dict[str, tuple[str, bool]]] = sim_profiles.PARAMS
#: the paper's eq. 31, used by the actuator for the eq31 parameters left out
EQ31_DEFAULTS: dict[str, float] = sim_profiles.DEFAULTS["eq31"]


def _profile_value(name: str, what: str, x: Any) -> float | tuple[float, ...]:
    if what != "dampings":
        lo, hi, lo_open = sim_profiles.VALUE_BOUNDS[what]
        return _number(name, x, lo, hi, lo_open)
    values = _as_list(name, x, "an array of damping values")
    if not 0 < len(values) <= MAX_STEPS:
        _fail(name, f"must have 1 to {MAX_STEPS} entries, got {len(values)}")
    _check_numbers(name, values, *sim_profiles.VALUE_BOUNDS["damping"][:2])
    return tuple(float(v) for v in values)


#: the parameters named when a profile's damping leaves [0, 100] (the others take only values
#: checked one by one, which cannot)
_RANGE_NAMES = {"eq31": "a0, a1, a2", "sine": "amplitude"}


def _profile_range(profile: str, p: Mapping[str, Any]) -> None:
    """Check the damping stays within [0, 100] over the whole profile, by the simulator's rule
    (``sim.profiles.damping_range``).

    eq31 is :math:`D_d(t) = a_0 + a_1 \\sin^2(f_1 \\pi t) + a_2 \\sin^2(f_2 \\pi t)`, the sine
    :math:`D_d(t) = \\bar D + A \\sin(2 \\pi f t)`.
    """
    names = _RANGE_NAMES.get(profile)
    if names is None:
        return
    lo, hi = sim_profiles.damping_range(profile, p)
    if lo < 0.0 or hi > LIMIT_DAMPING:
        _fail(
            names,
            f"the damping reaches {lo if lo < 0.0 else hi:g} N m s/rad, "
            f"outside [0, {LIMIT_DAMPING:g}]",
        )


@dataclass(frozen=True)
class Reference:
    """A desired damping profile, on ``vdamp/D/reference``; the actuator's controller obeys it.

    Parameters
    ----------
    profile : str
        One of :data:`PROFILES`: ``"constant"``, ``"eq31"``, ``"steps"``, ``"sine"``, ``"ramp"``.
    params : mapping
        The profile's parameters (see :data:`PROFILES` and ``docs/wire.md``): damping values in
        N m s/rad, frequencies in Hz, durations in s. The damping must stay within [0, 100] over
        the whole profile (eq31: ``a0 + a1 sin^2(f1 pi t) + a2 sin^2(f2 pi t)``; sine:
        ``mean +- |amplitude|``), which is the rule of ``sim.profiles``.
    joint : int, optional
        Apply the profile to this joint only (0-based); None: to every joint.
    lease_s : float, optional
        Seconds the reference holds unless renewed by another reference of the same ``owner``,
        in (0, :data:`LIMIT_LEASE`]; then the device returns to its start profile
        (``docs/safety.md``). None: no lease (a device with ``--require-lease`` refuses it).
    owner : str, optional
        Who sends it, 1 to :data:`MAX_OWNER` characters: while one owner's lease runs, the
        device refuses references from any other.
    take : bool
        Take control from the owner whose lease runs (the device reports it in its status).

    Examples
    --------
    >>> Reference.from_dict({"profile": "constant", "value": 4.2}).to_json()
    b'{"v":1,"profile":"constant","value":4.2}'
    >>> Reference.from_dict(
    ...     {"profile": "constant", "value": 4.2, "lease_s": 2.0, "owner": "dash-1f3a"}
    ... ).to_json()
    b'{"v":1,"profile":"constant","value":4.2,"lease_s":2.0,"owner":"dash-1f3a"}'
    """

    profile: str
    params: Mapping[str, Any] = field(default_factory=dict)
    joint: int | None = None
    lease_s: float | None = None
    owner: str | None = None
    take: bool = False

    def __post_init__(self) -> None:
        spec = PROFILES.get(self.profile) if isinstance(self.profile, str) else None
        if spec is None:
            _fail("profile", f"must be one of {tuple(PROFILES)}, got {_show(self.profile)}")
        if not isinstance(self.params, Mapping):
            _fail("params", f"must be an object, got {_typename(self.params)}")
        out: dict[str, Any] = {}
        for name, value in self.params.items():
            if name not in spec:
                _fail(str(name), f"not a parameter of profile {self.profile!r} ({', '.join(spec)})")
            out[name] = _profile_value(name, spec[name][0], value)
        for name, (_, required) in spec.items():
            if required and name not in out:
                _fail(name, f"required parameter of profile {self.profile!r} is missing")
        _profile_range(self.profile, out)
        object.__setattr__(self, "params", MappingProxyType(out))
        if self.joint is not None:
            object.__setattr__(self, "joint", _integer("joint", self.joint, 0, MAX_JOINTS - 1))
        if self.lease_s is not None:
            object.__setattr__(
                self, "lease_s", _number("lease_s", self.lease_s, 0.0, LIMIT_LEASE, lo_open=True)
            )
        if self.owner is not None:
            if not isinstance(self.owner, str) or not 0 < len(self.owner) <= MAX_OWNER:
                _fail(
                    "owner",
                    f"must be a string of 1 to {MAX_OWNER} characters, got {_show(self.owner)}",
                )
            _text("owner", self.owner)
        if not isinstance(self.take, bool):
            _fail("take", f"must be true or false, got {_typename(self.take)}")

    def profile_dict(self) -> dict[str, Any]:
        """The simulator's profile dict, ``{"profile": ..., **params}`` (without ``joint``)."""
        d: dict[str, Any] = {"profile": self.profile}
        for name, value in self.params.items():
            d[name] = list(value) if isinstance(value, tuple) else value
        return d

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of this reference (with ``"v": 1``)."""
        d = {"v": WIRE_VERSION, **self.profile_dict()}
        if self.joint is not None:
            d["joint"] = self.joint
        if self.lease_s is not None:
            d["lease_s"] = self.lease_s
        if self.owner is not None:
            d["owner"] = self.owner
        if self.take:
            d["take"] = True
        return d

    def to_json(self) -> bytes:
        """The payload: compact UTF-8 JSON."""
        return _dumps(self.to_dict())

    @classmethod
    def from_dict(cls, obj: Mapping[str, Any]) -> Reference:
        """Validate a decoded JSON object (a profile dict, optionally with ``joint``,
        ``lease_s``, ``owner``, ``take`` and ``v``)."""
        if not isinstance(obj, Mapping):
            _fail("payload", f"a reference must be a JSON object, got {_typename(obj)}")
        _check_version(obj)
        if "profile" not in obj:
            _fail("profile", "required field of a reference is missing")
        params = {k: v for k, v in obj.items() if k not in _REFERENCE_FIELDS}
        joint = obj.get("joint")
        if "joint" in obj and joint is None:
            _fail("joint", "must not be null (leave it out to apply the profile to every joint)")
        for name in ("lease_s", "owner", "take"):
            if name in obj and obj[name] is None:
                _fail(name, "must not be null (leave it out)")
        return cls(
            obj["profile"],
            params,
            joint,
            obj.get("lease_s"),
            obj.get("owner"),
            obj.get("take", False),
        )


#: the fields of a reference that are not the profile's parameters
_REFERENCE_FIELDS = frozenset({"v", "profile", "joint", "lease_s", "owner", "take"})


def _config_value(name: str, x: Any) -> int | float | str:
    what, lo, hi, lo_open = CONFIG_FIELDS[name]
    if what == "int":
        return _integer(name, x, int(lo), int(hi))
    if what == "variant":
        if x not in VARIANTS or not isinstance(x, str):
            _fail(name, f"must be one of {VARIANTS}, got {_show(x)}")
        return x
    return _number(name, x, lo, hi, lo_open)


@dataclass(frozen=True)
class Config:
    """A change of the estimator's parameters and/or a reset, on ``vdamp/D/estimator/config``.

    Parameters
    ----------
    params : mapping
        Any subset of the :class:`estimator.EstimatorParams` fields (:data:`CONFIG_FIELDS`),
        each validated with the same ranges; unknown names are rejected.
    reset : bool
        Whether to reset the estimator's state (after applying ``params``).

    Examples
    --------
    >>> Config({"lambda_min": 0.9}, reset=True).to_json()
    b'{"v":1,"lambda_min":0.9,"reset":true}'
    """

    params: Mapping[str, Any] = field(default_factory=dict)
    reset: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.params, Mapping):
            _fail("params", f"must be an object, got {_typename(self.params)}")
        out: dict[str, Any] = {}
        for name, value in self.params.items():
            if name not in CONFIG_FIELDS:
                _fail(str(name), "not an estimator parameter (see docs/wire.md, config)")
            out[name] = _config_value(name, value)
        object.__setattr__(self, "params", MappingProxyType(out))
        if self.reset is not True and self.reset is not False:
            _fail("reset", f"must be a boolean, got {_got(self.reset)}")

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of this config (with ``"v": 1``; ``reset`` only when true)."""
        d: dict[str, Any] = {"v": WIRE_VERSION, **self.params}
        if self.reset:
            d["reset"] = True
        return d

    def to_json(self) -> bytes:
        """The payload: compact UTF-8 JSON."""
        return _dumps(self.to_dict())

    @classmethod
    def from_dict(cls, obj: Mapping[str, Any]) -> Config:
        """Validate a decoded JSON object."""
        if not isinstance(obj, Mapping):
            _fail("payload", f"a config must be a JSON object, got {_typename(obj)}")
        _check_version(obj)
        params = {k: v for k, v in obj.items() if k not in ("v", "reset")}
        return cls(params, obj.get("reset", False))


#: well-known values of ``Status.service`` (others are allowed)
SERVICES = ("sim", "estimator", "recorder", "dashboard", "play-csv", "replay")
#: well-known keys of ``Status.counts`` (others are allowed)
COUNTS = ("received", "published", "dropped", "rejected", "duplicate", "out_of_order", "missing")
#: well-known keys of ``Status.latency_ms`` (others are allowed)
LATENCIES = ("p50", "p99", "max")


def _counts(name: str, value: Any, what: str, limit: float) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        _fail(name, f"must be an object, got {_typename(value)}")
    out: dict[str, Any] = {}
    for k, v in value.items():
        if not isinstance(k, str) or not 0 < len(k) <= MAX_NAME:
            _fail(name, f"keys must be strings of 1 to {MAX_NAME} characters, got {_show(k)}")
        _text(name, k)
        if what == "int":
            out[k] = _integer(_member(name, k), v)
        else:
            out[k] = _number(_member(name, k), v, 0.0, limit)
    return MappingProxyType(out)


@dataclass(frozen=True, eq=False)
class Status:
    """A service's health, on ``vdamp/D/status``, about once a second.

    Parameters
    ----------
    service : str
        Which service: one of :data:`SERVICES` or another non-empty string (at most 64).
    device : str
        The device ``D`` of the key expression.
    stamp_ns : int
        When this status was made, ns since the Unix epoch.
    pid : int
        Process id, >= 0.
    rate_hz : float
        Messages handled per second over the last interval, >= 0.
    counts : mapping of str to int
        Counters since start, >= 0, e.g. :data:`COUNTS`.
    uptime_s : float
        Seconds since the service started, >= 0.
    latency_ms : mapping of str to float, optional
        Latency statistics in ms, >= 0, e.g. :data:`LATENCIES`.
    params : mapping, optional
        Free-form object, e.g. the estimator's current parameters.
    last_error : str, optional
        The last error message, or None.
    extra : mapping, optional
        Further fields, carried through unchanged.
    """

    service: str
    device: str
    stamp_ns: int
    pid: int
    rate_hz: float
    counts: Mapping[str, int]
    uptime_s: float
    latency_ms: Mapping[str, float] | None = None
    params: Mapping[str, Any] | None = None
    last_error: str | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    __eq__ = _messages_equal
    __hash__ = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        put = object.__setattr__
        if not isinstance(self.service, str) or not 0 < len(self.service) <= MAX_NAME:
            _fail("service", f"must be a string of 1 to 64 characters, got {_show(self.service)}")
        _text("service", self.service)
        check_device(self.device)
        put(self, "stamp_ns", _integer("stamp_ns", self.stamp_ns))
        put(self, "pid", _integer("pid", self.pid))
        put(self, "rate_hz", _number("rate_hz", self.rate_hz, *STATUS_BOUNDS["rate_hz"]))
        put(self, "uptime_s", _number("uptime_s", self.uptime_s, *STATUS_BOUNDS["uptime_s"]))
        put(self, "counts", _counts("counts", self.counts, "int", 0))
        if self.latency_ms is not None:
            put(
                self,
                "latency_ms",
                _counts("latency_ms", self.latency_ms, "float", STATUS_BOUNDS["latency_ms"][1]),
            )
        if self.params is not None:
            if not isinstance(self.params, Mapping):
                _fail("params", f"must be an object, got {_typename(self.params)}")
            put(self, "params", MappingProxyType(_free_json("params", self.params, 2)))
        if self.last_error is not None:
            if not isinstance(self.last_error, str):
                _fail("last_error", f"must be a string or null, got {_typename(self.last_error)}")
            _text("last_error", self.last_error)
        put(self, "extra", _extra(_STATUS_FIELDS, self.extra))

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of this status (with ``"v": 1``)."""
        d: dict[str, Any] = {
            "v": WIRE_VERSION,
            "service": self.service,
            "device": self.device,
            "stamp_ns": self.stamp_ns,
            "pid": self.pid,
            "rate_hz": self.rate_hz,
            "counts": dict(self.counts),
            "uptime_s": self.uptime_s,
            "last_error": self.last_error,
        }
        if self.latency_ms is not None:
            d["latency_ms"] = dict(self.latency_ms)
        if self.params is not None:
            d["params"] = dict(self.params)
        d.update(self.extra)
        return d

    def to_json(self) -> bytes:
        """The payload: compact UTF-8 JSON."""
        return _dumps(self.to_dict())

    @classmethod
    def from_dict(cls, obj: Mapping[str, Any]) -> Status:
        """Validate a decoded JSON object; unknown fields go to ``extra``."""
        ours, other = _split("status", obj, _STATUS_FIELDS, _STATUS_REQUIRED, open_=True)
        return cls(**ours, extra=other)


_STATUS_FIELDS = frozenset(f.name for f in fields(Status)) - {"extra"}
_STATUS_REQUIRED = ("service", "device", "stamp_ns", "pid", "rate_hz", "counts", "uptime_s")

Message = Sample | Estimate | Reference | Config | Status
#: message class of each kind
MESSAGE_TYPES: dict[str, type] = {
    "sample": Sample,
    "estimate": Estimate,
    "reference": Reference,
    "config": Config,
    "status": Status,
}


# --------------------------------------------------------------------------------------------
# Decoding
# --------------------------------------------------------------------------------------------


def decode_sample(payload: Any, joints: int | None = None) -> Sample:
    """Decode and validate a ``vdamp/D/sample`` payload.

    Parameters
    ----------
    payload : bytes or zenoh.ZBytes
        The received payload.
    joints : int, optional
        If given, the number of joints the sample must have.

    Raises
    ------
    WireError
        Naming the field that breaks the contract.
    """
    msg = _sample_message(payload if type(payload) is bytes else _bytes_of(payload))
    if msg is None:  # the validators decide, and name the field
        return Sample.from_dict(parse_payload(payload), joints)
    if joints is not None:
        _check_joints(msg, joints, "position")
    return msg


_F64 = np.float64
_BOOL = np.bool_


def _sample_message(data: Any) -> Sample | None:
    """The message of a sample payload through its Struct, or None: the validators decide.

    The checks of :func:`~vdamp_dash.wire.structs.sample_fields` (the Struct's, then the arrays'
    lengths and ``boot``), made while the message is built, which is not checked again: every
    float array a row of one read-only (k, J) array (one numpy call, not k), the booleans
    read-only over their bytes, set straight into the instance's ``__dict__``. (One pass over
    the fields, not two: a tenth of the time of a sample at J = 1.)
    """
    if type(data) is not bytes or len(data) > MAX_PAYLOAD_BYTES:
        return None
    try:
        f = _as_tuple(_sample_decode(data))  # (in SAMPLE_STRUCT_FIELDS order)
    except _STRUCT_ERRORS:
        return None
    position, velocity, torque = f[2], f[3], f[4]
    j = len(position)
    if len(velocity) != j or len(torque) != j:
        return None
    flat = position + velocity + torque
    optional = f[6:11]  # normal_force to true_damping
    for x in optional:
        if x is not UNSET:
            if len(x) != j:
                return None
            flat += x
    sat, boot = f[11], f[12]
    if sat is not UNSET and len(sat) != j:
        return None
    if boot is not UNSET and not boot.isascii():
        try:
            boot.encode("utf-8")
        except UnicodeEncodeError:  # a lone surrogate: the wire rejects it
            return None
    rows = np.array(flat, _F64).reshape(-1, j)
    rows.flags.writeable = False  # (and so its rows)
    msg = object.__new__(Sample)
    d = msg.__dict__
    d["seq"] = f[0]
    d["stamp_ns"] = f[1]
    if len(rows) == len(_SAMPLE_VECTORS):
        d.update(zip(_SAMPLE_VECTORS, rows))  # noqa: B905 (as many rows; strict costs 1 us)
    else:
        it = iter(rows)
        for name, x in zip(_SAMPLE_VECTORS, f[2:5] + optional):  # noqa: B905 (the 8 arrays)
            d[name] = None if x is UNSET else next(it)
    d["saturated"] = None if sat is UNSET else _bools_of(sat)
    d["extra"] = _EMPTY if boot is UNSET else MappingProxyType({"boot": boot})
    return msg


def _bools_of(values: list[bool]) -> BoolArray:
    """A read-only bool array of a list of bools (over its bytes: faster than ``np.array``)."""
    return np.frombuffer(bytes(values), _BOOL)  # (dtype by keyword costs 0.2 us)


def decode_estimate(payload: Any, joints: int | None = None) -> Estimate:
    """Decode and validate a ``vdamp/D/estimate`` payload (see :func:`decode_sample`)."""
    f = estimate_fields(payload if type(payload) is bytes else _bytes_of(payload))
    if f is None:  # the validators decide, and name the field
        return Estimate.from_dict(parse_payload(payload), joints)
    msg = _estimate_of(f)
    if joints is not None:
        _check_joints(msg, joints, "damping")
    return msg


def _estimate_of(f: tuple[Any, ...]) -> Estimate:
    """The message of an estimate's checked fields (see :func:`_sample_message`): the float arrays
    and the weights views of one read-only array."""
    seq, stamp_ns, damping, torque_est, forgetting, weights, damping_std, updated, rev, _, err = f
    j = len(damping)
    flat = damping + torque_est + forgetting + damping_std
    k = 4
    if err is not UNSET:
        flat += err
        k = 5
    for row in weights:
        flat += row
    arr = _frozen(np.array(flat, _F64))
    vectors = arr[: k * j].reshape(k, j)
    msg = object.__new__(Estimate)
    d = msg.__dict__
    d["seq"] = seq
    d["stamp_ns"] = stamp_ns
    d["damping"] = vectors[0]
    d["torque_est"] = vectors[1]
    d["forgetting"] = vectors[2]
    d["weights"] = arr[k * j :].reshape(j, -1)
    d["damping_std"] = vectors[3]
    d["updated"] = _bools_of(updated)
    d["config_rev"] = rev
    d["error"] = vectors[4] if k == 5 else None
    d["extra"] = _EMPTY
    return msg


def _bytes_of(payload: Any) -> Any:
    """bytes for bytes and zenoh.ZBytes; anything else as it is (the full decoder takes it)."""
    if type(payload) is bytes:
        return payload
    if hasattr(payload, "to_bytes") and not isinstance(payload, int):  # zenoh.ZBytes
        return payload.to_bytes()
    return payload


_NOT_PARAMS = frozenset({"v", "profile", "joint"})
_decode_any = msgspec.json.Decoder().decode
_REPARSE_BYTES = 256
_sample_decode = fast_sample_decoder().decode
_as_tuple = msgspec.structs.astuple
#: what a Struct's decoder raises for a payload it leaves to the validators (nested too deep for
#: msgspec: RecursionError)
_STRUCT_ERRORS = (*FAST_ERRORS, RecursionError)


def decode_reference(payload: Any) -> Reference:
    """Decode and validate a ``vdamp/D/reference`` payload."""
    data = payload if type(payload) is bytes else _bytes_of(payload)
    s = None
    if type(data) is bytes and len(data) <= MAX_PAYLOAD_BYTES:  # (else the validators say it)
        try:  # (untyped first: the profile's name, and the parameters' order, which to_json keeps)
            obj = _decode_any(data)
            profile = obj.get("profile") if type(obj) is dict else None
            if type(profile) is str and profile in REFERENCE_DECODERS:
                # (the profile's own Struct: the tagged union's, ReferenceStruct, is slower;
                # parsing a short payload again costs less than converting its value, a long
                # one, a steps profile's values, more)
                if len(data) <= _REPARSE_BYTES:
                    s = REFERENCE_DECODERS[profile].decode(data)
                else:
                    s = msgspec.convert(obj, REFERENCE_STRUCTS[profile])
        except _STRUCT_ERRORS:
            pass
    if s is not None:
        params = {}
        for k in obj:
            if k not in _NOT_PARAMS:
                x = getattr(s, k)
                params[k] = tuple(x) if type(x) is list else x
        if profile in _RANGE_NAMES:  # (else the values checked one by one are the range)
            lo, hi = sim_profiles.damping_range(profile, params)
            if lo < 0.0 or hi > LIMIT_DAMPING:
                s = None  # (the validators say it, below)
        if s is not None:
            msg = object.__new__(Reference)
            d = msg.__dict__
            d["profile"] = profile
            d["params"] = MappingProxyType(params)
            d["joint"] = None if s.joint is UNSET else s.joint
            return msg
    return Reference.from_dict(parse_payload(payload))  # the validators decide, naming the field


def decode_config(payload: Any) -> Config:
    """Decode and validate a ``vdamp/D/estimator/config`` payload."""
    obj = untyped(payload if type(payload) is bytes else _bytes_of(payload))
    # (untyped first: the parameters in the payload's order, which to_json keeps)
    s = None if type(obj) is not dict else converted(obj, ConfigStruct)
    if s is None:  # the validators decide, and name the field
        return Config.from_dict(parse_payload(payload))
    msg = object.__new__(Config)
    d = msg.__dict__
    d["params"] = MappingProxyType({k: getattr(s, k) for k in obj if k != "v" and k != "reset"})
    d["reset"] = s.reset
    return msg


def decode_status(payload: Any) -> Status:
    """Decode and validate a ``vdamp/D/status`` payload."""
    s = status_struct(payload if type(payload) is bytes else _bytes_of(payload))
    if s is None or not (s.params is UNSET or _json_within(s.params, 2)):
        return Status.from_dict(parse_payload(payload))  # the validators decide, naming the field
    msg = object.__new__(Status)
    d = msg.__dict__
    d["service"] = s.service
    d["device"] = s.device
    d["stamp_ns"] = s.stamp_ns
    d["pid"] = s.pid
    d["rate_hz"] = s.rate_hz
    d["counts"] = MappingProxyType(s.counts)
    d["uptime_s"] = s.uptime_s
    d["latency_ms"] = None if s.latency_ms is UNSET else MappingProxyType(s.latency_ms)
    d["params"] = None if s.params is UNSET else MappingProxyType(s.params)
    d["last_error"] = s.last_error
    d["extra"] = _EMPTY
    return msg


def _json_within(value: Any, depth: int) -> bool:
    """Whether a decoded free-form JSON value at nesting level ``depth`` holds no array or object
    deeper than :data:`MAX_DEPTH`: the one rule of ``_free_json`` that msgspec does not apply
    to what it decodes (it refuses non-finite numbers and lone surrogates itself)."""
    t = type(value)
    if t is dict:
        values: Any = value.values()
    elif t is list:
        values = value
    else:
        return True
    if depth > MAX_DEPTH:
        return False
    for v in values:
        tv = type(v)
        if (tv is dict or tv is list) and not _json_within(v, depth + 1):
            return False
    return True


def decode(kind: str, payload: Any) -> Message:
    """Decode and validate a payload of ``kind`` (one of :data:`KINDS`)."""
    try:
        decoder = _DECODERS[kind]
    except KeyError:
        raise WireError(f"kind: must be one of {KINDS}, got {_show(kind)}") from None
    return decoder(payload)


_DECODERS = {
    "sample": decode_sample,
    "estimate": decode_estimate,
    "reference": decode_reference,
    "config": decode_config,
    "status": decode_status,
}


def decode_message(keyexpr: object, payload: Any) -> tuple[str, str, Message]:
    """Decode a payload received on a vdamp key expression (e.g. by a ``vdamp/**`` subscriber).

    Returns
    -------
    device, kind : str
        From the key expression.
    message : Sample, Estimate, Reference, Config or Status
        The decoded message; a status must name the key's device.
    """
    device, kind = parse_key(keyexpr)
    message = decode(kind, payload)
    if kind == "status" and message.device != device:  # type: ignore[union-attr]
        _fail("device", f"{message.device!r} does not match the key {str(keyexpr)!r}")  # type: ignore[union-attr]
    return device, kind, message


def encode(message: Message) -> bytes:
    """The payload of ``message``; the same as ``message.to_json()``."""
    return message.to_json()
