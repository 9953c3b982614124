"""The msgspec Structs of the sample and the estimate: the wire's bounds, checked in C."""

from __future__ import annotations

from typing import Annotated, Any, Literal

import msgspec

from vdamp_dash.wire.bounds import (
    ESTIMATE_BOUNDS,
    ESTIMATE_OPEN_LOW,
    INT64_MAX,
    MAX_JOINTS,
    MAX_ORDER,
    MAX_PAYLOAD_BYTES,
    SAMPLE_BOUNDS,
)

# --------------------------------------------------------------------------------------------
# Fast paths: the services' 1 kHz decoding and encoding, with exactly the rules above
# --------------------------------------------------------------------------------------------
#
# ``Sample.from_dict`` builds numpy arrays and checks every field in Python: about 40 µs for
# one joint, a millisecond for a hundred. The estimator service, the re-estimator and the
# reports decode with typed msgspec decoders instead, whose constraints (types, bounds, array
# lengths) are the ones above and run in C. Whatever such a decoder does not accept at once
# (an extra field other than ``boot``, a length mismatch, a value out of range, bad JSON) goes
# to the full decoder, which has the last word and names the offending field, so the verdict is
# always the wire's (``tests/test_replay_decode.py`` checks this on generated payloads).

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
    except _FAST_ERRORS:
        return None


_SAMPLE_OPTIONAL = (*(n for n in SAMPLE_BOUNDS if n not in SAMPLE_REQUIRED_ARRAYS), "saturated")


def sample_struct(data: Any) -> Any:
    """The typed struct of a sample payload, or None when the full decoder must decide (what
    the struct cannot check: the arrays' lengths, ``boot`` as UTF-8, the payload's size)."""
    s = typed(_sample_decoder, data)
    if s is None:
        return None
    j = len(s.position)
    if len(s.velocity) != j or len(s.torque) != j:
        return None
    for name in _SAMPLE_OPTIONAL:
        x = getattr(s, name)
        if x is not _UNSET and len(x) != j:
            return None
    if s.boot is not _UNSET and not s.boot.isascii():
        try:
            s.boot.encode("utf-8")
        except UnicodeEncodeError:  # a lone surrogate: the wire rejects it
            return None
    return s


def estimate_struct(data: Any) -> Any:
    """The typed struct of an estimate payload, or None (see :func:`sample_struct`)."""
    e = typed(_estimate_decoder, data)
    if e is None:
        return None
    j = len(e.damping)
    n = len(e.weights[0])
    for x in (e.torque_est, e.forgetting, e.weights, e.damping_std, e.updated):
        if len(x) != j:
            return None
    for row in e.weights:
        if len(row) != n:
            return None
    if e.error is not _UNSET and len(e.error) != j:
        return None
    return e
