"""The msgspec Structs of the sample and the estimate: the wire's bounds, checked in C."""

from __future__ import annotations

from typing import Annotated, Any, Literal

import msgspec

from vdamp_dash.wire.bounds import (
    INT64_MAX,
    LIMIT_DAMPING,
    LIMIT_ESTIMATE,
    LIMIT_FORCE,
    LIMIT_MOTION,
    MAX_JOINTS,
    MAX_ORDER,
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


def _fast_vector(lo: float, hi: float) -> Any:
    return Annotated[list[Annotated[float, _Meta(ge=lo, le=hi)]], _Jn]


_Motion = _fast_vector(-LIMIT_MOTION, LIMIT_MOTION)
_Bools = Annotated[list[bool], _Jn]


class _FastSample(msgspec.Struct, forbid_unknown_fields=True):
    """The wire's sample with the wire's bounds (checked in C); unknown fields other than
    ``boot`` make the full decoder decide."""

    seq: _Int
    stamp_ns: _Int
    position: _Motion
    velocity: _Motion
    torque: _Motion
    v: Literal[1] = 1
    normal_force: _fast_vector(-LIMIT_FORCE, LIMIT_FORCE) | _Unset = _UNSET  # type: ignore[valid-type]
    damping_ref: _fast_vector(0.0, LIMIT_DAMPING) | _Unset = _UNSET  # type: ignore[valid-type]
    true_velocity: _Motion | _Unset = _UNSET  # type: ignore[valid-type]
    true_torque: _Motion | _Unset = _UNSET  # type: ignore[valid-type]
    true_damping: _Motion | _Unset = _UNSET  # type: ignore[valid-type]
    saturated: _Bools | _Unset = _UNSET  # type: ignore[valid-type]
    boot: Annotated[str, _Meta(max_length=64)] | _Unset = _UNSET


_Est = _fast_vector(-LIMIT_ESTIMATE, LIMIT_ESTIMATE)


class _FastEstimate(msgspec.Struct, forbid_unknown_fields=True):
    seq: _Int
    stamp_ns: _Int
    damping: _Est  # type: ignore[valid-type]
    torque_est: _Est  # type: ignore[valid-type]
    forgetting: _fast_vector(0.0, 1.0)  # type: ignore[valid-type]
    weights: Annotated[
        list[
            Annotated[
                list[Annotated[float, _Meta(ge=-LIMIT_ESTIMATE, le=LIMIT_ESTIMATE)]],
                _Meta(min_length=1, max_length=MAX_ORDER),
            ]
        ],
        _Jn,
    ]
    damping_std: _fast_vector(0.0, LIMIT_ESTIMATE)  # type: ignore[valid-type]
    updated: _Bools  # type: ignore[valid-type]
    config_rev: _Int
    v: Literal[1] = 1
    error: _Est | _Unset = _UNSET  # type: ignore[valid-type]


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
