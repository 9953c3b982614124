"""Validation helpers of the wire (hand-written, fast on one message) and the payload parser.

Every check raises :class:`WireError`, whose message starts with the offending field.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import fields
from types import MappingProxyType
from typing import Any, NoReturn

import numpy as np
import numpy.typing as npt

from vdamp_dash.wire.bounds import (
    INT64_MAX,
    MAX_DEPTH,
    MAX_JOINTS,
    MAX_ORDER,
    MAX_PAYLOAD_BYTES,
    WIRE_VERSION,
)

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


class WireError(ValueError):
    """A payload, key expression or message that breaks the wire contract.

    The message starts with the offending field (``"velocity[2]: must be a number, got
    boolean"``), or ``payload`` / ``key`` when the problem is not one field.
    """


def valid_text(text: str) -> str:
    """``text`` as valid Unicode: lone surrogates (what JSON's ``"\\ud800"`` escape decodes to,
    which no UTF-8 text can hold) written as their escapes (``\\ud800``)."""
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return text.encode("utf-8", "backslashreplace").decode("utf-8")
    return text


def _fail(name: str, reason: str) -> NoReturn:
    # (the name may be a payload's key: the message must stay valid Unicode wherever it goes)
    raise WireError(valid_text(f"{name}: {reason}"))


def _typename(x: object) -> str:
    if x is None:
        return "null"
    if isinstance(x, bool | np.bool_):
        return "boolean"
    if isinstance(x, int | np.integer):
        return "integer"
    if isinstance(x, float | np.floating):
        return "number"
    if isinstance(x, str):
        return "string"
    if isinstance(x, list | tuple | np.ndarray):
        return "array"
    if isinstance(x, Mapping):
        return "object"
    return type(x).__name__


def valid_boot(x: object) -> bool:
    """Whether ``x`` is a valid ``boot`` field: a string of at most 64 characters, or a
    64-bit integer."""
    if type(x) is int:
        return -INT64_MAX - 1 <= x <= INT64_MAX
    return isinstance(x, str) and len(x) <= 64


def _show(x: object) -> str:
    """A value as a message shows it: JSON's spelling of true, false and null (it came from
    JSON), Python's repr of the rest, at most 40 characters."""
    if x is None or isinstance(x, bool | np.bool_):
        return "null" if x is None else "true" if x else "false"
    if isinstance(x, list | tuple | Mapping):  # (nested values too)
        try:
            text = json.dumps(x, default=repr, ensure_ascii=False)
        except (TypeError, ValueError):  # keys that are not strings, a cycle
            text = repr(x)
    else:
        text = repr(x)
    return text if len(text) <= 40 else text[:37] + "..."


def _got(x: object) -> str:
    """``"boolean true"``, ``"string 'x'"``, ``"null"``: the type and value a message names."""
    return "null" if x is None else f"{_typename(x)} {_show(x)}"


def _is_number(x: object) -> bool:
    """True for int and float (and numpy scalars), False for bool."""
    return isinstance(x, int | float | np.integer | np.floating) and not isinstance(
        x, bool | np.bool_
    )


def _range_reason(x: float, lo: float, hi: float, lo_open: bool = False) -> str:
    if isinstance(x, float) and not math.isfinite(x):
        return f"must be finite, got {x!r}"
    interval = f"({lo:g}, {hi:g}]" if lo_open else f"[{lo:g}, {hi:g}]"
    return f"must be in {interval}, got {x!r}"


def _integer(name: str, x: Any, lo: int = 0, hi: int = INT64_MAX) -> int:
    if type(x) is not int:
        if isinstance(x, int | np.integer) and not isinstance(x, bool | np.bool_):
            x = int(x)
        else:
            _fail(name, f"must be an integer, got {_got(x)}")
    if not lo <= x <= hi:
        _fail(name, f"must be in [{lo}, {hi}], got {x}")
    return x


def _number(name: str, x: Any, lo: float, hi: float, lo_open: bool = False) -> float:
    """A finite float in ``[lo, hi]`` (or ``(lo, hi]``); ints are accepted, bools are not."""
    t = type(x)
    if t is not float and t is not int and not _is_number(x):
        _fail(name, f"must be a number, got {_got(x)}")
    try:
        value = float(x)
    except OverflowError:
        _fail(name, f"must be finite, got an integer of {len(str(x))} digits")
    if (lo < value if lo_open else lo <= value) and value <= hi and math.isfinite(value):
        return value
    _fail(name, _range_reason(value, lo, hi, lo_open))


def _check_numbers(name: str, values: list[Any], lo: float, hi: float) -> None:
    """Check every entry is a number in ``[lo, hi]`` (this also rejects NaN and infinities)."""
    for i, x in enumerate(values):
        t = type(x)
        if t is float or t is int:  # exact types: bool is a subclass of int and is excluded
            if lo <= x <= hi:
                continue
            _fail(f"{name}[{i}]", _range_reason(x, lo, hi))
        if not _is_number(x):
            _fail(f"{name}[{i}]", f"must be a number, got {_got(x)}")
        if not lo <= float(x) <= hi:
            _fail(f"{name}[{i}]", _range_reason(float(x), lo, hi))


def _as_list(name: str, value: Any, what: str, ndim: int = 1) -> list[Any]:
    if type(value) is list:
        return value
    if isinstance(value, np.ndarray):
        if value.ndim != ndim:
            _fail(name, f"must be {what}, got an array of shape {value.shape}")
        return value.tolist()
    if isinstance(value, list | tuple):
        return list(value)
    _fail(name, f"must be {what}, got {_got(value)}")


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


def _vector(name: str, value: Any, lo: float, hi: float) -> FloatArray:
    """A read-only float64 array of shape (J,) from a list or array of numbers in [lo, hi]."""
    values = value if type(value) is list else _as_list(name, value, "an array of numbers")
    if not 0 < len(values) <= MAX_JOINTS:
        _fail(name, f"must have 1 to {MAX_JOINTS} entries (one per joint), got {len(values)}")
    _check_numbers(name, values, lo, hi)
    return _frozen(np.array(values, dtype=np.float64))


def _bools(name: str, value: Any) -> BoolArray:
    """A read-only bool array of shape (J,) from a list or array of booleans."""
    values = _as_list(name, value, "an array of booleans, one per joint")
    if not 0 < len(values) <= MAX_JOINTS:
        _fail(name, f"must have 1 to {MAX_JOINTS} entries (one per joint), got {len(values)}")
    for i, x in enumerate(values):
        if x is not True and x is not False and not isinstance(x, np.bool_):
            _fail(f"{name}[{i}]", f"must be a boolean, got {_got(x)}")
    return _frozen(np.array(values, dtype=np.bool_))


def _matrix(name: str, value: Any, lo: float, hi: float) -> FloatArray:
    """A read-only float64 array of shape (J, n), 1 <= n <= MAX_ORDER, from J lists of n."""
    rows = _as_list(name, value, "an array (one per joint) of arrays of numbers", ndim=2)
    if not 0 < len(rows) <= MAX_JOINTS:
        _fail(name, f"must have 1 to {MAX_JOINTS} entries (one per joint), got {len(rows)}")
    width = -1
    for i, row in enumerate(rows):
        row = _as_list(f"{name}[{i}]", row, "an array of numbers")
        if width < 0:
            width = len(row)
            if not 0 < width <= MAX_ORDER:
                _fail(f"{name}[0]", f"must have 1 to {MAX_ORDER} entries, got {width}")
        elif len(row) != width:
            _fail(f"{name}[{i}]", f"has {len(row)} entries but {name}[0] has {width}")
        _check_numbers(f"{name}[{i}]", row, lo, hi)
    return _frozen(np.array(rows, dtype=np.float64).reshape(len(rows), width))


def _text(name: str, value: str) -> str:
    """``value`` if it can be written as UTF-8 (JSON's ``"\\ud800"`` escapes decode to lone
    surrogates, which cannot)."""
    if not value.isascii():
        try:
            value.encode("utf-8")
        except UnicodeEncodeError:
            _fail(name, "must be valid Unicode text (it holds a lone surrogate)")
    return value


def _member(name: str, key: str) -> str:
    """``name.key`` for a plain key, ``name['odd key']`` for any other, so messages stay readable."""
    return f"{name}.{key}" if key.isidentifier() else f"{name}[{key!r}]"


def _free_json(name: str, value: Any, depth: int) -> Any:
    """Check a free-form JSON value (unknown fields, ``params``); ``depth`` is its nesting level.

    Returns the value with numpy arrays and scalars turned into lists and Python numbers.
    """
    t = type(value)
    if t is int or t is bool or value is None:
        return value
    if t is str:
        return _text(name, value)
    if t is float:
        if not math.isfinite(value):
            _fail(name, f"must be finite, got {value!r}")
        return value
    if isinstance(value, np.ndarray | np.generic):
        return _free_json(name, value.tolist(), depth)
    if isinstance(value, list | tuple | Mapping):
        if depth > MAX_DEPTH:
            _fail(name, f"nested deeper than {MAX_DEPTH} levels")
        if isinstance(value, Mapping):
            out = {}
            for k, v in value.items():
                if not isinstance(k, str):
                    _fail(name, f"object keys must be strings, got {_show(k)}")
                out[_text(name, k)] = _free_json(_member(name, k), v, depth + 1)
            return out
        return [_free_json(f"{name}[{i}]", v, depth + 1) for i, v in enumerate(value)]
    for base in (bool, int, float, str):  # subclasses (IntEnum, StrEnum, ...)
        if isinstance(value, base):
            return _free_json(name, base(value), depth)
    _fail(name, f"must be a JSON value, got {type(value).__name__}")


def _extra(known: frozenset[str], extra: Mapping[str, Any]) -> Mapping[str, Any]:
    """Validate unknown fields carried through a message."""
    if not extra:
        return _EMPTY
    out = {}
    for k, v in extra.items():
        if not isinstance(k, str):
            _fail("extra", f"field names must be strings, got {_show(k)}")
        if k in known or k == "v":
            _fail(k, "is a field of the message, not an extra field")
        out[_text("extra", k)] = _free_json(k, v, 2)
    return MappingProxyType(out)


_EMPTY: Mapping[str, Any] = MappingProxyType({})


def _same_length(name: str, arr: np.ndarray | None, joints: int, first: str) -> None:
    if arr is not None and arr.shape[0] != joints:
        _fail(name, f"has {arr.shape[0]} entries but {first} has {joints} (one per joint)")


def _check_version(obj: Mapping[str, Any]) -> None:
    v = obj.get("v", WIRE_VERSION)
    if type(v) is not int or v != WIRE_VERSION:
        _fail("v", f"unsupported wire version {_show(v)}; this vdamp speaks version {WIRE_VERSION}")


_NULLABLE = frozenset({"last_error"})


def _split(
    kind: str, obj: Any, known: frozenset[str], required: tuple[str, ...], open_: bool
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Split a decoded object into (known fields, unknown fields)."""
    if not isinstance(obj, Mapping):
        _fail("payload", f"a {kind} must be a JSON object, got {_typename(obj)}")
    _check_version(obj)
    ours: dict[str, Any] = {}
    other: dict[str, Any] = {}
    for k, v in obj.items():
        if k in known:
            if v is None and k not in _NULLABLE:
                _fail(k, "must not be null (leave optional fields out instead)")
            ours[k] = v
        elif k != "v":
            if not open_:
                _fail(str(k), f"unknown field of a {kind}")
            other[k] = v
    for name in required:
        if name not in ours:
            _fail(name, f"required field of a {kind} is missing")
    return ours, other


def _messages_equal(a: object, b: object) -> bool:
    if type(a) is not type(b):
        return NotImplemented
    for f in fields(a):  # type: ignore[arg-type]
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not (isinstance(x, np.ndarray) and isinstance(y, np.ndarray)):
                return False
            if not np.array_equal(x, y):
                return False
        elif x != y:
            return False
    return True


_ENCODER = json.JSONEncoder(separators=(",", ":"), ensure_ascii=False, allow_nan=False)


def _dumps(obj: dict[str, Any]) -> bytes:
    return _ENCODER.encode(obj).encode("utf-8")


# Python's json reads the non-standard literals NaN, Infinity and -Infinity (and 1e999 overflows
# to inf); they are let through here so that the field validators, which reject every non-finite
# number, can name the field that holds them.
_DECODER = json.JSONDecoder()


def parse_payload(payload: Any) -> Any:
    """Parse a payload into a JSON value, with the checks every kind shares.

    Parameters
    ----------
    payload : bytes, bytearray, memoryview, zenoh.ZBytes or str
        The payload as received.

    Raises
    ------
    WireError
        If it is larger than :data:`MAX_PAYLOAD_BYTES` (checked before parsing), not UTF-8, not
        JSON, or nested deep enough to exhaust the parser (non-finite numbers are rejected by
        the field validators, which name the field).
    """
    if isinstance(payload, bytes | bytearray):
        data = payload
    elif isinstance(payload, memoryview):
        data = payload.tobytes()
    elif isinstance(payload, str):
        data = payload.encode("utf-8", "surrogatepass")
    elif hasattr(payload, "to_bytes") and not isinstance(payload, int):  # zenoh.ZBytes
        data = payload.to_bytes()
    else:
        _fail("payload", f"must be bytes, got {type(payload).__name__}")
    if len(data) > MAX_PAYLOAD_BYTES:
        _fail("payload", f"{len(data)} bytes, more than the limit of {MAX_PAYLOAD_BYTES}")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        _fail("payload", f"not UTF-8 ({exc.reason} at byte {exc.start})")
    try:
        return _DECODER.decode(text)
    except RecursionError:
        _fail("payload", f"nested deeper than {MAX_DEPTH} levels")
    except ValueError as exc:  # JSONDecodeError, and integers of more than 4300 digits
        if isinstance(exc, json.JSONDecodeError):
            _fail("payload", f"not JSON ({exc})")
        # (Python's own limit: its advice to raise it means nothing to a device's author)
        _fail("payload", "an integer of more than 4300 digits (no field can hold one)")
