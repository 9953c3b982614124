"""The wire's encoders: one estimate encoder, and the block encoders of the services' 1 kHz paths.

An estimate is written by one definition, :func:`estimate_payload`: the fields in
:data:`ESTIMATE_ORDER` (``"v"`` first, ``error`` when given, then the extra fields), the numbers
as orjson writes them (floats shortest-exact: ``0.000076``, ``1e16``). ``Estimate.to_json``, the
estimator service (:func:`estimate_payload_arrays`, the same function) and the other callers
go through it; :func:`estimate_payloads` is its block form for T estimates at once (the same
fields, its row template generated from :data:`ESTIMATE_ORDER`, the same numbers from one
orjson call per field), checked equal to it row by row (``tests/test_wire_golden.py``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import msgspec
import numpy as np
import orjson

from vdamp_dash.wire.bounds import WIRE_VERSION

#: the fields of an estimate payload, in the order they are written (the extra fields follow)
ESTIMATE_ORDER = (
    "v",
    "seq",
    "stamp_ns",
    "damping",
    "torque_est",
    "forgetting",
    "weights",
    "damping_std",
    "updated",
    "config_rev",
    "error",
)

_ORJSON_NUMPY = orjson.OPT_SERIALIZE_NUMPY


def _tolist(obj: Any) -> Any:
    """orjson's fallback: arrays it does not write itself (not C-contiguous, other dtypes)."""
    if isinstance(obj, np.ndarray | np.generic):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serializable")


def estimate_payload(
    seq: int,
    stamp_ns: int,
    damping: Any,
    torque_est: Any,
    forgetting: Any,
    weights: Any,
    damping_std: Any,
    updated: Any,
    config_rev: int,
    error: Any = None,
    extra: Mapping[str, Any] | None = None,
) -> bytes:
    """The payload of one estimate: the wire's one estimate encoder.

    The arrays may be numpy arrays (written by orjson straight from them: no lists in between)
    or lists; ``error`` is left out when None, ``extra`` (further fields) follows. Unchecked:
    a non-finite float comes out as ``null``, which no decoder accepts, so callers check their
    numbers first (``Estimate`` does at construction).
    """
    d = {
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
    }
    if error is None:  # (deleted, not added when given: an 11th key would resize the dict)
        del d["error"]
    if extra:
        d.update(extra)
    try:
        return orjson.dumps(d, option=_ORJSON_NUMPY, default=_tolist)
    except orjson.JSONEncodeError:  # an integer beyond 64 bits (an extra field may hold one):
        return _fast_encode(d, enc_hook=_tolist)  # msgspec writes it, and floats alike


#: :func:`estimate_payload` by the name the estimator service calls it (arrays)
estimate_payload_arrays = estimate_payload

_fast_encode = msgspec.json.encode


def _row_template() -> bytes:
    """One estimate payload with its fields' texts to be put in with ``%``: the fields of
    :data:`ESTIMATE_ORDER`, the integers ``%d``, the arrays ``[%b]`` (``[[%b]]`` the weights)."""
    parts = []
    for name in ESTIMATE_ORDER:
        if name == "v":
            text = b"%d" % WIRE_VERSION
        elif name in ("seq", "stamp_ns", "config_rev"):
            text = b"%d"
        else:
            text = b"[[%b]]" if name == "weights" else b"[%b]"
        parts.append(b'"%s":%s' % (name.encode(), text))
    return b"{" + b",".join(parts) + b"}"


#: one estimate payload with its fields' texts put in (the bytes of estimate_payload)
_ESTIMATE_ROW = _row_template()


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
    return _sample_encode(fields_)


_sample_encode = msgspec.json.Encoder().encode
