"""The vdamp wire contract, version 1: key expressions, payloads, encode and decode.

Every process (the simulator, a real actuator's controller, the estimator service, the dashboard,
the recorder and the replayer) speaks through this module; ``docs/wire.md`` is its description
for implementers in other languages, and ``vdamp_dash/schemas/*.json`` are its JSON Schemas
(draft 2020-12), which the MCAP recorder embeds.

Key expressions, for a device ``D`` (one actuator unit, or one robot with ``J`` joints):

==============================  ===========  ===================================================
key expression                  kind         published by
==============================  ===========  ===================================================
``vdamp/D/sample``              sample       the actuator, at its sample rate (1 kHz)
``vdamp/D/estimate``            estimate     the estimator service, one per sample
``vdamp/D/reference``           reference    anyone (dashboard); obeyed by the actuator
``vdamp/D/estimator/config``    config       anyone (dashboard); obeyed by the estimator
``vdamp/D/status``              status       every service, about once a second
==============================  ===========  ===================================================

Payloads are UTF-8 JSON objects (Zenoh encoding ``application/json``). Array fields hold one entry
per joint. Encoders always write ``"v": 1``; decoders accept its absence and reject other
versions. Decoding is hand-written validation (no ``jsonschema`` at run time: it runs at 1 kHz)
and raises :class:`WireError`, whose message starts with the offending field.

Examples
--------
>>> s = Sample(seq=0, stamp_ns=1_700_000_000_000_000_000, position=[0.1], velocity=[0.5],
...            torque=[-2.0])
>>> decode_sample(s.to_json()) == s
True
>>> device_of("vdamp/rig1/estimator/config"), kind_of("vdamp/rig1/estimator/config")
('rig1', 'config')
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from functools import cache
from importlib import resources
from types import MappingProxyType
from typing import Annotated, Any, Literal, NoReturn

import msgspec
import numpy as np
import numpy.typing as npt
import orjson

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: the version of this contract, written as ``"v"`` in every payload
WIRE_VERSION = 1
#: the Zenoh encoding of every payload (``zenoh.Encoding.APPLICATION_JSON``)
ENCODING = "application/json"
#: MCAP channel message encoding and schema encoding of the recorded payloads
MCAP_MESSAGE_ENCODING = "json"
MCAP_SCHEMA_ENCODING = "jsonschema"

#: payloads longer than this are rejected before they are parsed
MAX_PAYLOAD_BYTES = 1 << 20
#: the deepest nesting of objects and arrays, counting the payload object itself as level 1
MAX_DEPTH = 8
#: the most joints a device may have (length of every array field)
MAX_JOINTS = 256
#: the most coefficients per joint in ``Estimate.weights`` (``EstimatorParams.order``)
MAX_ORDER = 8
#: bound on ``|position|`` (rad), ``|velocity|`` (rad/s), ``|torque|`` (N m) and ground truth
LIMIT_MOTION = 1e6
#: bound on ``|normal_force|`` (N)
LIMIT_FORCE = 1e5
#: damping references and ``damping_ref`` are in ``[0, LIMIT_DAMPING]`` (N m s/rad)
LIMIT_DAMPING = 100.0
#: bound on every number of an estimate (a diverging estimator is shown, not hidden)
LIMIT_ESTIMATE = 1e12
#: bound on frequencies of reference profiles (Hz): half the 1 kHz sample rate
LIMIT_FREQUENCY = 500.0
#: bound on periods and durations of reference profiles (s)
LIMIT_DURATION = 1e6
#: ``seq``, ``stamp_ns`` and other integers fit a signed 64-bit integer
INT64_MAX = 2**63 - 1


class WireError(ValueError):
    """A payload, key expression or message that breaks the wire contract.

    The message starts with the offending field (``"velocity[2]: must be a number, got
    boolean"``), or ``payload`` / ``key`` when the problem is not one field.
    """


# --------------------------------------------------------------------------------------------
# Key expressions
# --------------------------------------------------------------------------------------------

PREFIX = "vdamp"
#: the message kinds, in data-flow order
KINDS: tuple[str, ...] = ("sample", "estimate", "reference", "config", "status")
_SUFFIX: dict[str, str] = {
    "sample": "sample",
    "estimate": "estimate",
    "reference": "reference",
    "config": "estimator/config",
    "status": "status",
}
_KIND_OF_SUFFIX: dict[str, str] = {v: k for k, v in _SUFFIX.items()}

#: every vdamp key expression (what the recorder subscribes to)
ALL = "vdamp/**"
ALL_SAMPLES = "vdamp/*/sample"
ALL_ESTIMATES = "vdamp/*/estimate"
ALL_REFERENCES = "vdamp/*/reference"
ALL_CONFIGS = "vdamp/*/estimator/config"
ALL_STATUS = "vdamp/*/status"

_DEVICE_RE = re.compile(r"[A-Za-z0-9_.-]{1,64}")


def check_device(device: str) -> str:
    """Return ``device`` if it is a valid device name, else raise :class:`WireError`.

    A device name is one key chunk of 1 to 64 characters from ``[A-Za-z0-9_.-]``.
    """
    if not isinstance(device, str) or not _DEVICE_RE.fullmatch(device):
        raise WireError(
            f"device: must be 1 to 64 characters from [A-Za-z0-9_.-], got {_show(device)}"
        )
    return device


def key(kind: str, device: str) -> str:
    """The key expression on which messages of ``kind`` about ``device`` are published."""
    try:
        suffix = _SUFFIX[kind]
    except KeyError:
        raise WireError(f"kind: must be one of {KINDS}, got {_show(kind)}") from None
    return f"{PREFIX}/{check_device(device)}/{suffix}"


def sample_key(device: str) -> str:
    """``vdamp/<device>/sample``."""
    return key("sample", device)


def estimate_key(device: str) -> str:
    """``vdamp/<device>/estimate``."""
    return key("estimate", device)


def reference_key(device: str) -> str:
    """``vdamp/<device>/reference``."""
    return key("reference", device)


def config_key(device: str) -> str:
    """``vdamp/<device>/estimator/config``."""
    return key("config", device)


def status_key(device: str) -> str:
    """``vdamp/<device>/status``."""
    return key("status", device)


def parse_key(keyexpr: object) -> tuple[str, str]:
    """Split a vdamp key expression into ``(device, kind)``.

    Parameters
    ----------
    keyexpr : str or zenoh.KeyExpr
        A concrete key expression such as ``"vdamp/rig1/sample"``.

    Raises
    ------
    WireError
        If ``keyexpr`` is not one of the five vdamp key expressions.
    """
    text = str(keyexpr)
    parts = text.split("/", 2)
    if len(parts) == 3 and parts[0] == PREFIX and parts[2] in _KIND_OF_SUFFIX:
        if _DEVICE_RE.fullmatch(parts[1]):
            return parts[1], _KIND_OF_SUFFIX[parts[2]]
    raise WireError(
        f"key: {_show(text)} is not vdamp/<device>/"
        "{sample,estimate,reference,estimator/config,status}"
    )


def device_of(keyexpr: object) -> str:
    """The device of a vdamp key expression: ``device_of("vdamp/rig1/sample") == "rig1"``."""
    return parse_key(keyexpr)[0]


def kind_of(keyexpr: object) -> str:
    """The message kind of a vdamp key expression, one of :data:`KINDS`."""
    return parse_key(keyexpr)[1]


# --------------------------------------------------------------------------------------------
# JSON Schemas
# --------------------------------------------------------------------------------------------

#: MCAP schema names
SCHEMA_NAMES: dict[str, str] = {kind: f"vdamp.v{WIRE_VERSION}.{kind}" for kind in KINDS}


@cache
def schema_bytes(kind: str) -> bytes:
    """The JSON Schema (draft 2020-12) of ``kind``, as the bytes of the shipped file."""
    if kind not in _SUFFIX:
        raise WireError(f"kind: must be one of {KINDS}, got {_show(kind)}")
    return (resources.files("vdamp_dash") / "schemas" / f"{kind}.json").read_bytes()


def load_schema(kind: str) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of ``kind`` as a fresh dict."""
    return json.loads(schema_bytes(kind))


# --------------------------------------------------------------------------------------------
# Validation helpers (hand-written: they run at 1 kHz)
# --------------------------------------------------------------------------------------------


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


def _check_joints(msg: Sample | Estimate, joints: int | None, first: str) -> None:
    if joints is not None and msg.joints != joints:
        _fail(first, f"expected {joints} joints, got {msg.joints}")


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


# --------------------------------------------------------------------------------------------
# Messages
# --------------------------------------------------------------------------------------------

_M, _F, _D = LIMIT_MOTION, LIMIT_FORCE, LIMIT_DAMPING
#: the float array fields of a sample: name -> (low, high)
_SAMPLE_VECTORS: dict[str, tuple[float, float]] = {
    "position": (-_M, _M),
    "velocity": (-_M, _M),
    "torque": (-_M, _M),
    "normal_force": (-_F, _F),
    "damping_ref": (0.0, _D),
    "true_velocity": (-_M, _M),
    "true_torque": (-_M, _M),
    "true_damping": (-_M, _M),
}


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

_E = LIMIT_ESTIMATE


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
        damping = _vector("damping", self.damping, -_E, _E)
        put(self, "damping", damping)
        joints = damping.shape[0]
        for name, lo in (("torque_est", -_E), ("damping_std", 0.0), ("error", -_E)):
            value = getattr(self, name)
            if value is not None or name != "error":
                arr = _vector(name, value, lo, _E)
                _same_length(name, arr, joints, "damping")
                put(self, name, arr)
        forgetting = _vector("forgetting", self.forgetting, 0.0, 1.0)
        for i, lam in enumerate(forgetting.tolist()):
            if lam <= 0.0:
                _fail(f"forgetting[{i}]", f"must be in (0, 1], got {lam!r}")
        _same_length("forgetting", forgetting, joints, "damping")
        put(self, "forgetting", forgetting)
        weights = _matrix("weights", self.weights, -_E, _E)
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
        """The payload: compact UTF-8 JSON."""
        return _dumps(self.to_dict())

    @classmethod
    def from_dict(cls, obj: Mapping[str, Any], joints: int | None = None) -> Estimate:
        """Validate a decoded JSON object; unknown fields go to ``extra``."""
        ours, other = _split("estimate", obj, _ESTIMATE_FIELDS, _ESTIMATE_REQUIRED, open_=True)
        msg = cls(**ours, extra=other)
        _check_joints(msg, joints, "damping")
        return msg


_ESTIMATE_FIELDS = frozenset(f.name for f in fields(Estimate)) - {"extra"}
_ESTIMATE_REQUIRED = tuple(f.name for f in fields(Estimate) if f.name not in ("error", "extra"))

#: parameters of each reference profile: name -> (kind of value, required). Kinds: "damping",
#: a damping in [0, 100] N m s/rad; "signed", an amplitude in [-100, 100]; "frequency", in
#: [0, 500] Hz; "duration", in (0, 1e6] s; "dampings", a list of 1 to 1000 damping values.
PROFILES: dict[str, dict[str, tuple[str, bool]]] = {
    "constant": {"value": ("damping", True)},
    "eq31": {
        "a0": ("damping", False),
        "a1": ("signed", False),
        "f1": ("frequency", False),
        "a2": ("signed", False),
        "f2": ("frequency", False),
    },
    "steps": {"values": ("dampings", True), "period": ("duration", True)},
    "sine": {
        "mean": ("damping", True),
        "amplitude": ("signed", True),
        "frequency": ("frequency", True),
    },
    "ramp": {"start": ("damping", True), "end": ("damping", True), "duration": ("duration", True)},
}
#: the paper's eq. 31, used by the actuator for the eq31 parameters left out
EQ31_DEFAULTS: dict[str, float] = {"a0": 1.0, "a1": 1.4, "f1": 0.05, "a2": 1.7, "f2": 0.1}
MAX_STEPS = 1000


def _profile_value(name: str, what: str, x: Any) -> float | tuple[float, ...]:
    if what == "damping":
        return _number(name, x, 0.0, LIMIT_DAMPING)
    if what == "signed":
        return _number(name, x, -LIMIT_DAMPING, LIMIT_DAMPING)
    if what == "frequency":
        return _number(name, x, 0.0, LIMIT_FREQUENCY)
    if what == "duration":
        return _number(name, x, 0.0, LIMIT_DURATION, lo_open=True)
    values = _as_list(name, x, "an array of damping values")
    if not 0 < len(values) <= MAX_STEPS:
        _fail(name, f"must have 1 to {MAX_STEPS} entries, got {len(values)}")
    _check_numbers(name, values, 0.0, LIMIT_DAMPING)
    return tuple(float(v) for v in values)


def _profile_range(profile: str, p: Mapping[str, Any]) -> None:
    """Check the damping stays within [0, 100] over the whole profile (as ``sim.profiles`` does).

    eq31 is :math:`D_d(t) = a_0 + a_1 \\sin^2(f_1 \\pi t) + a_2 \\sin^2(f_2 \\pi t)`, the sine
    :math:`D_d(t) = \\bar D + A \\sin(2 \\pi f t)`; the other profiles only take values that
    were checked one by one.
    """
    if profile == "eq31":
        q = {**EQ31_DEFAULTS, **p}
        terms = [q[a] if q[f] > 0 else 0.0 for a, f in (("a1", "f1"), ("a2", "f2"))]
        lo = q["a0"] + sum(min(0.0, t) for t in terms)
        hi = q["a0"] + sum(max(0.0, t) for t in terms)
        names = "a0, a1, a2"
    elif profile == "sine":
        a = abs(p["amplitude"]) if p["frequency"] > 0 else 0.0
        lo, hi = p["mean"] - a, p["mean"] + a
        names = "amplitude"
    else:
        return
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

    Examples
    --------
    >>> Reference.from_dict({"profile": "constant", "value": 4.2}).to_json()
    b'{"v":1,"profile":"constant","value":4.2}'
    """

    profile: str
    params: Mapping[str, Any] = field(default_factory=dict)
    joint: int | None = None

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
        return d

    def to_json(self) -> bytes:
        """The payload: compact UTF-8 JSON."""
        return _dumps(self.to_dict())

    @classmethod
    def from_dict(cls, obj: Mapping[str, Any]) -> Reference:
        """Validate a decoded JSON object (a profile dict, optionally with ``joint`` and ``v``)."""
        if not isinstance(obj, Mapping):
            _fail("payload", f"a reference must be a JSON object, got {_typename(obj)}")
        _check_version(obj)
        if "profile" not in obj:
            _fail("profile", "required field of a reference is missing")
        params = {k: v for k, v in obj.items() if k not in ("v", "profile", "joint")}
        joint = obj.get("joint")
        if "joint" in obj and joint is None:
            _fail("joint", "must not be null (leave it out to apply the profile to every joint)")
        return cls(obj["profile"], params, joint)


# name -> (type, low, high, low open); type "int", "float" or "variant"
CONFIG_FIELDS: dict[str, tuple[str, float, float, bool]] = {
    "order": ("int", 1, MAX_ORDER, False),
    "lambda_min": ("float", 0.0, 1.0, True),
    "lambda_c": ("float", 0.0, 1.0, True),
    "rho": ("float", 0.0, math.inf, False),
    "delta": ("float", 0.0, 0.01, False),
    "p0": ("float", 0.0, 1e12, True),  # (estimator.params.P0_MAX and the others: why)
    "w0": ("float", -1e6, 1e6, False),
    "sigma0": ("float", 0.0, 1e12, True),
    "variant": ("variant", 0, 0, False),
    "v_hold": ("float", 0.0, math.inf, False),
    "p_max": ("float", 0.0, math.inf, True),
    "outlier": ("float", 0.0, math.inf, False),
    "v_max": ("float", 0.0, math.inf, True),
    "tau_max": ("float", 0.0, math.inf, True),
    "band_offset": ("float", 0.0, math.inf, False),
    "band_floor": ("float", 0.0, 1.0, False),
    "band_v_min": ("float", 0.0, math.inf, True),
}
#: values of the ``variant`` field (``estimator.params.VARIANTS``)
VARIANTS = ("paper", "robust")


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


def _member(name: str, key: str) -> str:
    """``name.key`` for a plain key, ``name['odd key']`` for any other, so messages stay readable."""
    return f"{name}.{key}" if key.isidentifier() else f"{name}[{key!r}]"


def _counts(name: str, value: Any, what: str, limit: float) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        _fail(name, f"must be an object, got {_typename(value)}")
    out: dict[str, Any] = {}
    for k, v in value.items():
        if not isinstance(k, str) or not 0 < len(k) <= 64:
            _fail(name, f"keys must be strings of 1 to 64 characters, got {_show(k)}")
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
        if not isinstance(self.service, str) or not 0 < len(self.service) <= 64:
            _fail("service", f"must be a string of 1 to 64 characters, got {_show(self.service)}")
        _text("service", self.service)
        check_device(self.device)
        put(self, "stamp_ns", _integer("stamp_ns", self.stamp_ns))
        put(self, "pid", _integer("pid", self.pid))
        put(self, "rate_hz", _number("rate_hz", self.rate_hz, 0.0, 1e9))
        put(self, "uptime_s", _number("uptime_s", self.uptime_s, 0.0, 1e12))
        put(self, "counts", _counts("counts", self.counts, "int", 0))
        if self.latency_ms is not None:
            put(self, "latency_ms", _counts("latency_ms", self.latency_ms, "float", 1e9))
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
    return Sample.from_dict(parse_payload(payload), joints)


def decode_estimate(payload: Any, joints: int | None = None) -> Estimate:
    """Decode and validate a ``vdamp/D/estimate`` payload (see :func:`decode_sample`)."""
    return Estimate.from_dict(parse_payload(payload), joints)


def decode_reference(payload: Any) -> Reference:
    """Decode and validate a ``vdamp/D/reference`` payload."""
    return Reference.from_dict(parse_payload(payload))


def decode_config(payload: Any) -> Config:
    """Decode and validate a ``vdamp/D/estimator/config`` payload."""
    return Config.from_dict(parse_payload(payload))


def decode_status(payload: Any) -> Status:
    """Decode and validate a ``vdamp/D/status`` payload."""
    return Status.from_dict(parse_payload(payload))


def decode(kind: str, payload: Any) -> Message:
    """Decode and validate a payload of ``kind`` (one of :data:`KINDS`)."""
    try:
        cls = MESSAGE_TYPES[kind]
    except KeyError:
        raise WireError(f"kind: must be one of {KINDS}, got {_show(kind)}") from None
    return cls.from_dict(parse_payload(payload))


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


def _bytes_of(payload: Any) -> Any:
    if type(payload) is bytes:
        return payload
    if hasattr(payload, "to_bytes") and not isinstance(payload, int):  # zenoh.ZBytes
        return payload.to_bytes()
    return payload


def _boot_of(extra: Mapping[str, Any]) -> str | None:
    boot = extra.get("boot")
    if isinstance(boot, str):
        return boot
    if isinstance(boot, int) and not isinstance(boot, bool):
        return str(boot)
    return None


def _typed(decoder: msgspec.json.Decoder, data: Any) -> Any:
    """The struct of a typed decoder, or None: the payload needs the full decoder."""
    if type(data) is not bytes or len(data) > MAX_PAYLOAD_BYTES:
        return None
    try:
        return decoder.decode(data)
    except _FAST_ERRORS:
        return None


def read_sample(payload: Any) -> SampleFields:
    """Decode a sample payload with exactly :func:`decode_sample`'s verdict, fast.

    Raises
    ------
    WireError
        Whenever :func:`decode_sample` would, with its message.
    """
    data = _bytes_of(payload)
    s = _typed(_sample_decoder, data)
    if s is not None:
        # the struct's lengths and boot, as the full decoder checks them
        j = len(s.position)
        ok = len(s.velocity) == j and len(s.torque) == j
        opt = [
            s.normal_force,
            s.damping_ref,
            s.true_velocity,
            s.true_torque,
            s.true_damping,
            s.saturated,
        ]
        for i, x in enumerate(opt):
            if x is _UNSET:
                opt[i] = None
            elif len(x) != j:
                ok = False
        boot = s.boot
        if boot is _UNSET:
            boot = None
        elif ok:
            try:
                boot.encode("utf-8")
            except UnicodeEncodeError:  # a lone surrogate: the wire rejects it
                ok = False
        if ok:
            return SampleFields(s.seq, s.stamp_ns, s.position, s.velocity, s.torque, *opt, boot)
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
    data = _bytes_of(payload)
    e = _typed(_estimate_decoder, data)
    if e is not None:
        # the struct's lengths, as the full decoder checks them
        j = len(e.damping)
        n = len(e.weights[0])
        ok = all(
            len(x) == j for x in (e.torque_est, e.forgetting, e.weights, e.damping_std, e.updated)
        )
        ok = ok and all(len(row) == n for row in e.weights) and min(e.forgetting) > 0.0
        ok = ok and (e.error is _UNSET or len(e.error) == j)
        if ok:
            return EstimateFields(
                e.seq,
                e.stamp_ns,
                e.damping,
                e.torque_est,
                e.forgetting,
                e.weights,
                e.damping_std,
                e.updated,
                e.config_rev,
                None if e.error is _UNSET else e.error,
            )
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
