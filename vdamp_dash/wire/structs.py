"""The msgspec Structs of the messages: the wire's bounds, checked in C.

The sample, the estimate, the reference (one Struct per profile, a tagged union on
``"profile"``), the config and the status, each built from the bounds tables (:mod:`vdamp_dash.wire.bounds`,
``estimator.params.BOUNDS``, ``sim.profiles``). The decoders of :mod:`vdamp_dash.wire.messages`
try a payload's Struct first; the JSON Schemas take their bounds from them.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal, Union

import msgspec

from sim import profiles as sim_profiles
from vdamp_dash.wire.bounds import (
    CONFIG_FIELDS,
    ESTIMATE_BOUNDS,
    ESTIMATE_OPEN_LOW,
    INT64_MAX,
    MAX_JOINTS,
    MAX_NAME,
    MAX_ORDER,
    MAX_PAYLOAD_BYTES,
    MAX_STEPS,
    SAMPLE_BOUNDS,
    STATUS_BOUNDS,
    VARIANTS,
)
from vdamp_dash.wire.keys import _DEVICE_RE

# ``Sample.from_dict`` builds numpy arrays and checks every field in Python: about 40 µs for
# one joint, a millisecond for a hundred. The Structs' constraints (types, bounds, array lengths)
# are the same rules and run in C. Whatever a Struct does not accept at once (an extra field
# other than ``boot``, a length mismatch, a value out of range, bad JSON) goes to the
# validators, which have the last word and name the offending field, so the verdict is always
# the wire's (``tests/test_replay_decode.py`` and ``tests/test_wire_golden.py`` check this).

_Meta = msgspec.Meta
_Int = Annotated[int, _Meta(ge=0, le=INT64_MAX)]
_Jn = _Meta(min_length=1, max_length=MAX_JOINTS)
_UNSET = msgspec.UNSET
_Unset = msgspec.UnsetType


def _fast_vector(name: str, table: dict[str, tuple[float, float]]) -> Any:
    """``list[float]`` of 1 to :data:`MAX_JOINTS` entries within ``table[name]``."""
    lo, hi = table[name]
    bound = _Meta(gt=lo, le=hi) if name in ESTIMATE_OPEN_LOW else _Meta(ge=lo, le=hi)
    return Annotated[list[Annotated[float, bound]], _Jn]


_Bools = Annotated[list[bool], _Jn]
#: the sample's required arrays (the others are optional)
SAMPLE_REQUIRED_ARRAYS = ("position", "velocity", "torque")

#: The wire's sample with the wire's bounds (checked in C); unknown fields other than ``boot``
#: make the full decoder decide.
_FastSample = msgspec.defstruct(
    "_FastSample",
    [
        ("seq", _Int),
        ("stamp_ns", _Int),
        *[(n, _fast_vector(n, SAMPLE_BOUNDS)) for n in SAMPLE_REQUIRED_ARRAYS],
        ("v", Literal[1], 1),
        *[
            (n, _fast_vector(n, SAMPLE_BOUNDS) | _Unset, _UNSET)
            for n in SAMPLE_BOUNDS
            if n not in SAMPLE_REQUIRED_ARRAYS
        ],
        ("saturated", _Bools | _Unset, _UNSET),
        ("boot", Annotated[str, _Meta(max_length=64)] | _Unset, _UNSET),
    ],
    forbid_unknown_fields=True,
    module=__name__,
)

_weight = ESTIMATE_BOUNDS["weights"]
#: The wire's estimate with the wire's bounds (checked in C).
_FastEstimate = msgspec.defstruct(
    "_FastEstimate",
    [
        ("seq", _Int),
        ("stamp_ns", _Int),
        *[(n, _fast_vector(n, ESTIMATE_BOUNDS)) for n in ("damping", "torque_est", "forgetting")],
        (
            "weights",
            Annotated[
                list[
                    Annotated[
                        list[Annotated[float, _Meta(ge=_weight[0], le=_weight[1])]],
                        _Meta(min_length=1, max_length=MAX_ORDER),
                    ]
                ],
                _Jn,
            ],
        ),
        ("damping_std", _fast_vector("damping_std", ESTIMATE_BOUNDS)),
        ("updated", _Bools),
        ("config_rev", _Int),
        ("v", Literal[1], 1),
        ("error", _fast_vector("error", ESTIMATE_BOUNDS) | _Unset, _UNSET),
    ],
    forbid_unknown_fields=True,
    module=__name__,
)


_sample_decoder = msgspec.json.Decoder(_FastSample)
_estimate_decoder = msgspec.json.Decoder(_FastEstimate)
_FAST_ERRORS = (msgspec.ValidationError, msgspec.DecodeError)
#: what the typed decoders raise for a payload they leave to the full decoder
FAST_ERRORS = _FAST_ERRORS
#: an optional field left out, in what the typed decoders return
UNSET = _UNSET


def fast_sample_decoder() -> msgspec.json.Decoder:
    """The typed decoder behind :func:`read_sample` (for callers that batch): it returns a
    struct with the sample's fields (optional ones :data:`UNSET` when left out), or raises one
    of :data:`FAST_ERRORS`; lengths, ``boot`` encoding and payload size are the caller's to
    check, as :func:`read_sample` does."""
    return _sample_decoder


def fast_estimate_decoder() -> msgspec.json.Decoder:
    """The typed decoder behind :func:`read_estimate` (see :func:`fast_sample_decoder`)."""
    return _estimate_decoder


def typed(decoder: msgspec.json.Decoder, data: Any) -> Any:
    """The struct of a typed decoder, or None: the payload needs the full decoder."""
    if type(data) is not bytes or len(data) > MAX_PAYLOAD_BYTES:
        return None
    try:
        return decoder.decode(data)
    except (*_FAST_ERRORS, RecursionError):
        return None


_astuple = msgspec.structs.astuple
#: the fields of a typed sample, in the order :func:`sample_fields` gives them
SAMPLE_STRUCT_FIELDS: tuple[str, ...] = _FastSample.__struct_fields__
#: the fields of a typed estimate, in the order :func:`estimate_fields` gives them
ESTIMATE_STRUCT_FIELDS: tuple[str, ...] = _FastEstimate.__struct_fields__
assert SAMPLE_STRUCT_FIELDS == (  # (the order the checks below and the readers unpack)
    "seq", "stamp_ns", *SAMPLE_REQUIRED_ARRAYS, "v",
    *(n for n in SAMPLE_BOUNDS if n not in SAMPLE_REQUIRED_ARRAYS), "saturated", "boot",
)  # fmt: skip
assert ESTIMATE_STRUCT_FIELDS == (
    "seq", "stamp_ns", "damping", "torque_est", "forgetting", "weights", "damping_std",
    "updated", "config_rev", "v", "error",
)  # fmt: skip


def sample_fields(data: Any) -> tuple[Any, ...] | None:
    """The fields of a sample payload as a tuple in :data:`SAMPLE_STRUCT_FIELDS` order (optional
    ones :data:`UNSET` when left out), or None when the full decoder must decide: what the
    Struct cannot check (the arrays' lengths, ``boot`` as UTF-8, the payload's size) is
    checked here."""
    if type(data) is not bytes or len(data) > MAX_PAYLOAD_BYTES:
        return None
    try:
        f = _astuple(_sample_decoder.decode(data))
    except (*_FAST_ERRORS, RecursionError):
        return None
    j = len(f[2])
    if len(f[3]) != j or len(f[4]) != j:
        return None
    for x in f[6:12]:  # the optional arrays and ``saturated``
        if x is not _UNSET and len(x) != j:
            return None
    boot = f[12]
    if boot is not _UNSET and not boot.isascii():
        try:
            boot.encode("utf-8")
        except UnicodeEncodeError:  # a lone surrogate: the wire rejects it
            return None
    return f


def estimate_fields(data: Any) -> tuple[Any, ...] | None:
    """The fields of an estimate payload as a tuple in :data:`ESTIMATE_STRUCT_FIELDS` order,
    or None (see :func:`sample_fields`)."""
    if type(data) is not bytes or len(data) > MAX_PAYLOAD_BYTES:
        return None
    try:
        f = _astuple(_estimate_decoder.decode(data))
    except (*_FAST_ERRORS, RecursionError):
        return None
    j = len(f[2])
    weights = f[5]
    if len(f[3]) != j or len(f[4]) != j or len(weights) != j or len(f[6]) != j:
        return None
    if len(f[7]) != j or (f[10] is not _UNSET and len(f[10]) != j):
        return None
    n = len(weights[0])
    for row in weights:
        if len(row) != n:
            return None
    return f


def sample_struct(data: Any) -> Any:
    """The typed struct of a sample payload, or None when the full decoder must decide (the
    checks of :func:`sample_fields`, which the services' readers use)."""
    return typed(_sample_decoder, data) if sample_fields(data) is not None else None


def estimate_struct(data: Any) -> Any:
    """The typed struct of an estimate payload, or None (see :func:`sample_struct`)."""
    return typed(_estimate_decoder, data) if estimate_fields(data) is not None else None


def untyped(data: Any) -> Any:
    """The JSON value of ``data`` (bytes within the size limit), or None: the full decoder must
    decide (a non-standard literal, a lone surrogate, bad JSON: it names the problem)."""
    if type(data) is not bytes or len(data) > MAX_PAYLOAD_BYTES:
        return None
    try:
        return _untyped_decoder.decode(data)
    except (*_FAST_ERRORS, RecursionError):  # (nested too deep: the validators say so)
        return None


_untyped_decoder = msgspec.json.Decoder()


def _bounded(lo: float, hi: float, lo_open: bool) -> Any:
    low = {"gt": lo} if lo_open else {"ge": lo}
    return Annotated[float, _Meta(**low, **({} if hi == math.inf else {"le": hi}))]


def _profile_type(kind: str) -> Any:
    if kind == "dampings":
        value = _bounded(*sim_profiles.VALUE_BOUNDS["damping"])
        return Annotated[list[value], _Meta(min_length=1, max_length=MAX_STEPS)]
    return _bounded(*sim_profiles.VALUE_BOUNDS[kind])


_Joint = Annotated[int, _Meta(ge=0, le=MAX_JOINTS - 1)]
#: one Struct per reference profile, tagged by ``"profile"`` (the parameters of
#: ``sim.profiles.PARAMS`` with its bounds); the damping's range over the whole profile is the
#: validators' (``sim.profiles.damping_range``)
REFERENCE_STRUCTS: dict[str, type] = {
    name: msgspec.defstruct(
        f"_Reference_{name}",
        [
            ("v", Literal[1], 1),
            ("joint", _Joint | _Unset, _UNSET),
            *[
                (key, _profile_type(kind))
                if required
                else (key, _profile_type(kind) | _Unset, _UNSET)
                for key, (kind, required) in spec.items()
            ],
        ],
        tag_field="profile",
        tag=name,
        kw_only=True,
        forbid_unknown_fields=True,
        module=__name__,
    )
    for name, spec in sim_profiles.PARAMS.items()
}
#: the typed decoder of each profile's Struct
REFERENCE_DECODERS: dict[str, msgspec.json.Decoder] = {
    name: msgspec.json.Decoder(struct) for name, struct in REFERENCE_STRUCTS.items()
}
#: a reference: the tagged union of :data:`REFERENCE_STRUCTS`
ReferenceStruct = Union[tuple(REFERENCE_STRUCTS.values())]  # noqa: UP007


def _config_type(what: str, lo: float, hi: float, lo_open: bool) -> Any:
    if what == "variant":
        return Literal[VARIANTS]  # type: ignore[valid-type]
    if what == "int":
        return Annotated[int, _Meta(ge=int(lo), le=int(hi))]
    return _bounded(lo, hi, lo_open)


#: a config: any of the estimator's parameters (``estimator.params.BOUNDS``) and ``reset``
ConfigStruct = msgspec.defstruct(
    "_Config",
    [
        ("v", Literal[1], 1),
        ("reset", bool, False),
        *[(name, _config_type(*spec) | _Unset, _UNSET) for name, spec in CONFIG_FIELDS.items()],
    ],
    kw_only=True,
    forbid_unknown_fields=True,
    module=__name__,
)


def converted(obj: Any, struct: Any) -> Any:
    """``obj`` (a decoded JSON value) as ``struct``, or None: the validators must decide."""
    try:
        return msgspec.convert(obj, struct)
    except msgspec.ValidationError:
        return None


_Name = Annotated[str, _Meta(min_length=1, max_length=MAX_NAME)]
#: a status: a service's health (free-form ``params``; extra fields make the validators decide,
#: which carry them through)
StatusStruct = msgspec.defstruct(
    "_Status",
    [
        ("v", Literal[1], 1),
        ("service", _Name),
        ("device", Annotated[str, _Meta(pattern=f"^{_DEVICE_RE.pattern}$")]),
        ("stamp_ns", _Int),
        ("pid", _Int),
        ("rate_hz", _bounded(*STATUS_BOUNDS["rate_hz"], False)),
        ("counts", dict[_Name, _Int]),
        ("uptime_s", _bounded(*STATUS_BOUNDS["uptime_s"], False)),
        ("latency_ms", dict[_Name, _bounded(*STATUS_BOUNDS["latency_ms"], False)] | _Unset, _UNSET),
        ("params", dict[str, Any] | _Unset, _UNSET),
        ("last_error", str | None, None),
    ],
    kw_only=True,
    forbid_unknown_fields=True,
    module=__name__,
)

_status_decoder = msgspec.json.Decoder(StatusStruct)


def status_struct(data: Any) -> Any:
    """The typed struct of a status payload, or None: the validators must decide (``params``
    is the caller's to check for depth)."""
    return typed(_status_decoder, data)
