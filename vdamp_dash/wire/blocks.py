"""The services' 1 kHz paths: fast reading of one payload, and block encoders."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import msgspec
import numpy as np
import orjson

from vdamp_dash.wire.bounds import WIRE_VERSION
from vdamp_dash.wire.messages import _bytes_of, decode_estimate, decode_sample
from vdamp_dash.wire.structs import _UNSET, estimate_fields, sample_fields


@dataclass
class SampleFields:
    """A decoded sample as plain lists (what :func:`read_sample` returns; no numpy arrays)."""

    seq: int
    stamp_ns: int
    position: Any
    velocity: Any
    torque: Any
    normal_force: Any = None
    damping_ref: Any = None
    true_velocity: Any = None
    true_torque: Any = None
    true_damping: Any = None
    saturated: Any = None
    boot: str | None = None

    @property
    def joints(self) -> int:
        return len(self.velocity)


@dataclass
class EstimateFields:
    """A decoded estimate as plain lists (what :func:`read_estimate` returns)."""

    seq: int
    stamp_ns: int
    damping: Any
    torque_est: Any
    forgetting: Any
    weights: Any
    damping_std: Any
    updated: Any
    config_rev: int
    error: Any = None


def _boot_of(extra: Mapping[str, Any]) -> str | None:
    boot = extra.get("boot")
    if isinstance(boot, str):
        return boot
    if isinstance(boot, int) and not isinstance(boot, bool):
        return str(boot)
    return None


def read_sample(payload: Any) -> SampleFields:
    """Decode a sample payload with exactly :func:`decode_sample`'s verdict, fast.

    Raises
    ------
    WireError
        Whenever :func:`decode_sample` would, with its message.
    """
    data = payload if type(payload) is bytes else _bytes_of(payload)
    f = sample_fields(data)
    if f is not None:  # (SAMPLE_STRUCT_FIELDS)
        u = _UNSET
        return SampleFields(
            f[0],
            f[1],
            f[2],
            f[3],
            f[4],
            None if f[6] is u else f[6],
            None if f[7] is u else f[7],
            None if f[8] is u else f[8],
            None if f[9] is u else f[9],
            None if f[10] is u else f[10],
            None if f[11] is u else f[11],
            None if f[12] is u else f[12],
        )
    m = decode_sample(data)
    return SampleFields(
        m.seq,
        m.stamp_ns,
        m.position,
        m.velocity,
        m.torque,
        m.normal_force,
        m.damping_ref,
        m.true_velocity,
        m.true_torque,
        m.true_damping,
        m.saturated,
        _boot_of(m.extra),
    )


def read_estimate(payload: Any) -> EstimateFields:
    """Decode an estimate payload with exactly :func:`decode_estimate`'s verdict, fast."""
    data = payload if type(payload) is bytes else _bytes_of(payload)
    f = estimate_fields(data)
    if f is not None:  # (ESTIMATE_STRUCT_FIELDS)
        return EstimateFields(*f[:9], None if f[10] is _UNSET else f[10])
    m = decode_estimate(data)
    return EstimateFields(
        m.seq,
        m.stamp_ns,
        m.damping,
        m.torque_est,
        m.forgetting,
        m.weights,
        m.damping_std,
        m.updated,
        m.config_rev,
        m.error,
    )


class _EstimateOut(msgspec.Struct):
    """An estimate payload's fields in the wire's order (encoded faster than a dict)."""

    v: int
    seq: int
    stamp_ns: int
    damping: list
    torque_est: list
    forgetting: list
    weights: list
    damping_std: list
    updated: list
    config_rev: int
    error: list


_fast_encode = msgspec.json.Encoder().encode


def estimate_payload(
    seq: int,
    stamp_ns: int,
    damping: list,
    torque_est: list,
    forgetting: list,
    weights: list,
    damping_std: list,
    updated: list,
    config_rev: int,
    error: list,
) -> bytes:
    """The payload of one estimate from plain lists, unchecked: the fields, order and numbers of
    :meth:`Estimate.to_json` (floats shortest-exact; a non-finite float comes out as ``null``,
    which no decoder accepts, so callers check their numbers first)."""
    return _fast_encode(
        _EstimateOut(
            WIRE_VERSION,
            seq,
            stamp_ns,
            damping,
            torque_est,
            forgetting,
            weights,
            damping_std,
            updated,
            config_rev,
            error,
        )
    )


_ORJSON_NUMPY = orjson.OPT_SERIALIZE_NUMPY


def _tolist(obj: Any) -> Any:
    """orjson's fallback: arrays it does not write itself (not C-contiguous, other dtypes)."""
    if isinstance(obj, np.ndarray | np.generic):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serializable")


def estimate_payload_arrays(
    seq: int,
    stamp_ns: int,
    damping: np.ndarray,
    torque_est: np.ndarray,
    forgetting: np.ndarray,
    weights: np.ndarray,
    damping_std: np.ndarray,
    updated: np.ndarray,
    config_rev: int,
    error: np.ndarray,
) -> bytes:
    """:func:`estimate_payload` from numpy arrays, written by orjson straight from the arrays
    (no lists in between: 4x faster at J = 100). The same bytes: orjson and msgspec both write
    floats shortest-exact, with the same notation. Unchecked as well (NaN comes out ``null``)."""
    return orjson.dumps(
        {
            "v": WIRE_VERSION,
            "seq": seq,
            "stamp_ns": stamp_ns,
            "damping": damping,
            "torque_est": torque_est,
            "forgetting": forgetting,
            "weights": weights,
            "damping_std": damping_std,
            "updated": updated,
            "config_rev": config_rev,
            "error": error,
        },
        option=_ORJSON_NUMPY,
        default=_tolist,
    )


#: one estimate payload with its fields' texts put in (the bytes of estimate_payload)
_ESTIMATE_ROW = (
    b'{"v":%d,"seq":%%d,"stamp_ns":%%d,"damping":[%%b],"torque_est":[%%b],'
    b'"forgetting":[%%b],"weights":[[%%b]],"damping_std":[%%b],"updated":[%%b],'
    b'"config_rev":%%d,"error":[%%b]}' % WIRE_VERSION
)


def _rows_text(a: np.ndarray) -> list[bytes]:
    """The JSON text inside each row of ``a`` (T rows): ``[[1.5,2],[3,4]]`` gives ``1.5,2`` and
    ``3,4``. One orjson call for the whole array; numbers hold no brackets, so the separator
    between rows, ``],[`` (``]],[[`` one level deeper), occurs nowhere else."""
    if a.ndim > 1 and a.shape[1] == 1:  # one joint: the same text from a flatter array, which
        a = a.reshape(a.shape[0], *a.shape[2:])  # orjson writes faster (one list, not T)
    depth = a.ndim
    text = orjson.dumps(a, option=_ORJSON_NUMPY, default=_tolist)
    if depth == 1:
        return text[1:-1].split(b",")
    return text[depth:-depth].split(b"]" * (depth - 1) + b",[" + b"[" * (depth - 2))


def estimate_payloads(
    seq: Sequence[int],
    stamp_ns: Sequence[int],
    damping: np.ndarray,
    torque_est: np.ndarray,
    forgetting: np.ndarray,
    weights: np.ndarray,
    damping_std: np.ndarray,
    updated: np.ndarray,
    config_rev: int,
    error: np.ndarray,
) -> list[bytes]:
    """The payloads of a block of T estimates (ints, arrays (T, J) and weights (T, J, n)): for
    each row the bytes of :func:`estimate_payload`, at a fraction of the cost of T calls (one
    orjson call per field, then one ``%`` per row). Unchecked as well."""
    if len(seq) == 0:
        return []
    cols = [_rows_text(a) for a in (damping, torque_est, forgetting, weights, damping_std, updated)]
    err = _rows_text(error)
    if type(seq) is np.ndarray:
        seq = seq.tolist()
    if type(stamp_ns) is np.ndarray:
        stamp_ns = stamp_ns.tolist()
    rev = int(config_rev)
    row = _ESTIMATE_ROW
    return [
        row % (q, t, d, te, f, w, sd, u, rev, e)
        for q, t, d, te, f, w, sd, u, e in zip(seq, stamp_ns, *cols, err, strict=True)
    ]


def sample_payloads(
    seq0: int, stamps_ns: Sequence[int], fields_: Mapping[str, np.ndarray], boot: str | None
) -> list[bytes]:
    """The payloads of a block of n samples, ``seq0`` to ``seq0 + n - 1``: for each row the bytes
    :func:`sample_payload` writes for ``{"v", "seq", "stamp_ns", *fields_, "boot"}`` in that
    order (``fields_`` maps names to arrays (n, J), in wire order), one orjson call per field as
    :func:`estimate_payloads`. Unchecked as well."""
    n = len(stamps_ns)
    if n == 0:
        return []
    head = b'{"v":%d,"seq":%%d,"stamp_ns":%%d' % WIRE_VERSION
    body = b"".join(b',"%s":[%%b]' % name.encode() for name in fields_)
    tail = b"}" if boot is None else b',"boot":' + orjson.dumps(boot).replace(b"%", b"%%") + b"}"
    row = head + body + tail
    stamps = stamps_ns.tolist() if type(stamps_ns) is np.ndarray else stamps_ns
    cols = [_rows_text(np.asarray(a)) for a in fields_.values()]
    return [row % values for values in zip(range(seq0, seq0 + n), stamps, *cols, strict=True)]


def sample_payload(fields_: Mapping[str, Any]) -> bytes:
    """The payload of a sample from a dict of plain values in wire order, unchecked (see
    :func:`estimate_payload`); ``DevicePublisher`` checks the numbers first."""
    return _fast_encode(fields_)
