"""CDR codec of ``sensor_msgs/msg/JointState``, ``std_msgs/msg/Float64MultiArray`` and
``std_msgs/msg/Float64``, no I/O.

ROS 2 serializes messages as OMG CDR (XCDR1, plain: what ``rmw_fastrtps``, ``rmw_cyclonedds``
and ``rmw_zenoh`` put on the wire and what ``ros2 bag`` stores): a 4-byte encapsulation header
(``00 01`` little-endian CDR, then two option bytes), then the fields in declaration order, each
aligned to its own size counted from the end of the header; a string is a ``uint32`` length
(with its NUL) and the bytes with the NUL; a sequence a ``uint32`` count and its elements.
``JointState`` is::

    std_msgs/Header header      int32 stamp.sec, uint32 stamp.nanosec, string frame_id
    string[]  name
    float64[] position
    float64[] velocity
    float64[] effort

:func:`decode_joint_state` decodes one payload; :func:`decode_joint_states` decodes many,
vectorised with numpy over the payloads that share a layout (same length, same frame_id, names
and counts: a robot's ``/joint_states`` almost always), the others one by one. Both are checked
byte for byte against ``rosbags``' deserializer in ``tests/test_ros_cdr.py``; the encoders
(:func:`encode_joint_state`, :func:`encode_float64_multi_array`) against its serializer.
Payloads that are not plain little-endian CDR (big-endian, XCDR2, parameter lists) raise
:class:`EncodingRefused`: their layout differs, and nothing is guessed.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

#: the encapsulation header of plain little-endian CDR with no options
CDR_LE = b"\x00\x01\x00\x00"
#: encapsulation identifiers (first two header bytes) that are not plain little-endian CDR:
#: the RTPS 2.5 values (Fast DDS) and the DDS-XTypes 1.3 ones
REFUSED = {
    0x0000: "plain CDR, big-endian",
    0x0002: "parameter-list CDR (PL_CDR), big-endian",
    0x0003: "parameter-list CDR (PL_CDR), little-endian",
    0x0006: "XCDR2, big-endian",
    0x0007: "XCDR2, little-endian",
    0x0008: "delimited XCDR2, big-endian",
    0x0009: "delimited XCDR2, little-endian",
    0x000A: "parameter-list XCDR2, big-endian",
    0x000B: "parameter-list XCDR2, little-endian",
    0x0010: "XCDR2, big-endian",
    0x0011: "XCDR2, little-endian",
    0x0012: "parameter-list XCDR2, big-endian",
    0x0013: "parameter-list XCDR2, little-endian",
    0x0014: "delimited XCDR2, big-endian",
    0x0015: "delimited XCDR2, little-endian",
}
#: at most this many names or values in one JointState (a sanity bound on a corrupt count)
MAX_ELEMENTS = 1 << 20


class CdrError(ValueError):
    """A payload that cannot be decoded: the message names the field."""


class EncodingRefused(CdrError):
    """A payload in another CDR flavour than plain little-endian (big-endian, XCDR2, ...)."""


def check_encapsulation(data: bytes | memoryview) -> None:
    """Raise :class:`CdrError` unless ``data`` starts with plain little-endian CDR's header."""
    if len(data) < 4:
        raise CdrError(f"payload of {len(data)} bytes: shorter than the 4-byte CDR header")
    if data[0] == 0 and data[1] == 1:
        return
    ident = (data[0] << 8) | data[1]
    what = REFUSED.get(ident)
    if what is None:
        raise CdrError(f"unknown CDR encapsulation 0x{ident:04x}")
    raise EncodingRefused(
        f"CDR encapsulation 0x{ident:04x} ({what}); vdamp reads plain little-endian CDR "
        "(0x0001), what ROS 2 publishes and records by default"
    )


@dataclass(frozen=True)
class JointState:
    """One decoded ``sensor_msgs/msg/JointState``."""

    sec: int
    nanosec: int
    frame_id: str
    name: tuple[str, ...]
    position: FloatArray
    velocity: FloatArray
    effort: FloatArray

    @property
    def stamp_ns(self) -> int:
        return self.sec * 1_000_000_000 + self.nanosec


@dataclass(frozen=True)
class Layout:
    """Where the parts of a JointState payload are, for the vectorised decoder: byte offsets
    of the three float64 arrays (``None`` when empty) and their lengths."""

    size: int
    name: tuple[str, ...]
    frame_id: str
    arrays: tuple[tuple[int, int], tuple[int, int], tuple[int, int]]  # (offset, count) each


class _Cursor:
    """Reads CDR from ``data`` at ``pos``; alignment counted from the end of the header."""

    def __init__(self, data: bytes | memoryview) -> None:
        self.data = data
        self.pos = 4

    def align(self, n: int) -> None:
        self.pos += (-(self.pos - 4)) % n

    def need(self, n: int, field: str) -> None:
        if self.pos + n > len(self.data):
            raise CdrError(
                f"truncated in {field}: needs {n} bytes at offset {self.pos}, "
                f"the payload has {len(self.data)}"
            )

    def u32(self, field: str) -> int:
        self.align(4)
        self.need(4, field)
        (v,) = struct.unpack_from("<I", self.data, self.pos)
        self.pos += 4
        return v

    def i32(self, field: str) -> int:
        self.align(4)
        self.need(4, field)
        (v,) = struct.unpack_from("<i", self.data, self.pos)
        self.pos += 4
        return v

    def count(self, field: str) -> int:
        n = self.u32(f"{field} (its length)")
        if n > MAX_ELEMENTS:
            raise CdrError(f"{field}: length {n:,} beyond {MAX_ELEMENTS:,}")
        return n

    def string(self, field: str) -> str:
        n = self.u32(f"{field} (its length)")
        if n == 0:  # (not what a serializer writes, but harmless)
            return ""
        self.need(n, field)
        raw = bytes(self.data[self.pos : self.pos + n])
        self.pos += n
        if raw[-1] != 0:
            raise CdrError(f"{field}: string not NUL-terminated")
        try:
            return raw[:-1].decode("utf-8")
        except UnicodeDecodeError:
            raise CdrError(f"{field}: not UTF-8") from None

    def doubles(self, field: str) -> tuple[int, int]:
        """(offset, count) of a float64 sequence, the cursor moved past it."""
        n = self.count(field)
        if n == 0:
            return 0, 0
        self.align(8)
        self.need(8 * n, field)
        start = self.pos
        self.pos += 8 * n
        return start, n


_FIELDS = ("position", "velocity", "effort")
#: the arrays a message needs for the estimate (a missing position is carried as NaN)
NEEDED = ("velocity", "effort")


def layout_of(data: bytes | memoryview) -> Layout:
    """The :class:`Layout` of one JointState payload (raises :class:`CdrError`)."""
    check_encapsulation(data)
    c = _Cursor(data)
    c.i32("header.stamp.sec")
    c.u32("header.stamp.nanosec")
    frame_id = c.string("header.frame_id")
    names = tuple(c.string(f"name[{k}]") for k in range(c.count("name")))
    arrays = tuple(c.doubles(f) for f in _FIELDS)
    return Layout(len(data), names, frame_id, arrays)  # type: ignore[arg-type]


def _values(data: bytes | memoryview, part: tuple[int, int]) -> FloatArray:
    off, n = part
    return np.frombuffer(data, dtype="<f8", count=n, offset=off).astype(np.float64)


def decode_joint_state(data: bytes | memoryview) -> JointState:
    """Decode one CDR payload of ``sensor_msgs/msg/JointState`` (raises :class:`CdrError`)."""
    lay = layout_of(data)
    sec, nanosec = struct.unpack_from("<iI", data, 4)
    pos, vel, eff = (_values(data, p) for p in lay.arrays)
    return JointState(sec, nanosec, lay.frame_id, lay.name, pos, vel, eff)


@dataclass
class Decoded:
    """Many JointStates decoded at once, for the joints asked for (columns in that order).

    ``ok[i]`` is False for a message skipped, ``reason[i]`` then says why (naming the field);
    ``position`` is NaN where a message has no position for a joint (it is not needed).
    """

    stamp_ns: npt.NDArray[np.int64]
    position: FloatArray
    velocity: FloatArray
    effort: FloatArray
    ok: npt.NDArray[np.bool_]
    reason: list[str | None]


def _pick(
    lay: Layout, joints: Sequence[str], need: Sequence[str] = NEEDED
) -> tuple[list[int] | None, str | None, list[list[int] | None]]:
    """Name indices of ``joints`` in ``lay`` and the reason the message is unusable (or None:
    every array of ``need`` fits the names), and per array the element indices (None: that
    array does not fit the names)."""
    index = {n: k for k, n in enumerate(lay.name)}
    if len(index) != len(lay.name):
        dup = next(n for n in lay.name if lay.name.count(n) > 1)
        return None, f"name: {dup!r} appears twice", [None, None, None]
    missing = [j for j in joints if j not in index]
    if missing:
        return None, f"name: no joint {missing[0]!r} (names: {', '.join(lay.name)})", [None] * 3
    cols = [index[j] for j in joints]
    per: list[list[int] | None] = []
    reason = None
    for field, (_, n) in zip(_FIELDS, lay.arrays, strict=True):
        if n == len(lay.name):
            per.append(cols)
            continue
        per.append(None)
        if field in need and reason is None:
            reason = (
                f"{field}: missing (empty)"
                if n == 0
                else f"{field}: {n} values for {len(lay.name)} names"
            )
    return cols, reason, per


def decode_joint_states(
    payloads: Sequence[bytes], joints: Sequence[str], need: Sequence[str] = NEEDED
) -> Decoded:
    """Decode ``payloads`` (JointState CDR), the columns of ``joints`` (by name, in every
    message: the order of names may change between messages).

    A message is skipped (``ok`` False, with its reason) when it cannot be decoded, lacks one of
    ``joints``, has an array of ``need`` (default velocity and effort) that is empty or not as
    long as its names, or a non-finite value of one of ``joints`` in such an array. Raises
    :class:`EncodingRefused` at the first payload in another CDR flavour.

    Payloads of one length are decoded together when their bytes other than the stamp and the
    three arrays' values equal those of the first of them (same frame_id, names, counts and
    padding): numpy views on a (messages, bytes) array. Any other is decoded alone.
    """
    N, J = len(payloads), len(joints)
    stamp = np.zeros(N, dtype=np.int64)
    out = {f: np.full((N, J), np.nan) for f in _FIELDS}
    ok = np.zeros(N, dtype=bool)
    reason: list[str | None] = [None] * N
    sizes = np.fromiter(map(len, payloads), dtype=np.int64, count=N)
    for size in np.unique(sizes).tolist():
        idx = np.flatnonzero(sizes == size)
        rest = _decode_group(payloads, idx, joints, need, stamp, out, ok, reason)
        for i in rest:
            _decode_one(payloads[i], i, joints, need, stamp, out, ok, reason)
    for f in need:
        with np.errstate(invalid="ignore"):
            bad = ok & ~np.isfinite(out[f]).all(axis=1)
        for i in np.flatnonzero(bad).tolist():
            j = int(np.flatnonzero(~np.isfinite(out[f][i]))[0])
            reason[i] = f"{f}: {out[f][i, j]} for joint {joints[j]!r}"
            ok[i] = False
    pos = out["position"]
    pos[~np.isfinite(pos)] = np.nan
    return Decoded(stamp, pos, out["velocity"], out["effort"], ok, reason)


def _decode_group(payloads, idx, joints, need, stamp, out, ok, reason) -> list[int]:
    """Decode the payloads ``idx`` (one length) that share the first one's layout; returns
    those left to decode one by one."""
    first = payloads[int(idx[0])]
    try:
        lay = layout_of(first)
    except EncodingRefused:
        raise
    except CdrError:
        return idx.tolist()
    cols, why, per = _pick(lay, joints, need)
    if len(idx) < 8 or cols is None:
        return idx.tolist()
    blob = b"".join(payloads if len(idx) == len(payloads) else [payloads[i] for i in idx.tolist()])
    rows = np.frombuffer(blob, dtype=np.uint8).reshape(len(idx), lay.size)
    # the bytes that must equal the first payload's: all but the stamp and the arrays' values
    varying = sorted([(4, 12), *((off, off + 8 * n) for off, n in lay.arrays if n)])
    same = np.ones(len(idx), dtype=bool)
    start = 0
    for lo, hi in [*varying, (lay.size, lay.size)]:
        if lo > start:
            same &= (rows[:, start:lo] == rows[0, start:lo]).all(axis=1)
        start = max(start, hi)
    take = idx[same]
    sub = rows[same]
    sec = sub[:, 4:8].copy().view("<i4")[:, 0].astype(np.int64)
    nsec = sub[:, 8:12].copy().view("<u4")[:, 0].astype(np.int64)
    stamp[take] = sec * 1_000_000_000 + nsec
    for f, (off, n), c in zip(_FIELDS, lay.arrays, per, strict=True):
        if c is not None and n:
            vals = sub[:, off : off + 8 * n].copy().view("<f8")
            out[f][take] = vals[:, c]
    if why is None:
        ok[take] = True
    else:
        for i in take.tolist():
            reason[i] = why
    return idx[~same].tolist()


def _decode_one(data, i, joints, need, stamp, out, ok, reason) -> None:
    try:
        lay = layout_of(data)
    except EncodingRefused:
        raise
    except CdrError as exc:
        reason[i] = f"malformed CDR: {exc}"
        return
    sec, nanosec = struct.unpack_from("<iI", data, 4)
    stamp[i] = sec * 1_000_000_000 + nanosec
    cols, why, per = _pick(lay, joints, need)
    if cols is None:
        reason[i] = why
        return
    for f, part, c in zip(_FIELDS, lay.arrays, per, strict=True):
        if c is not None and part[1]:
            out[f][i] = _values(data, part)[c]
    if why is None:
        ok[i] = True
    else:
        reason[i] = why


# --------------------------------------------------------------------------------------------
# Encoding
# --------------------------------------------------------------------------------------------


class _Writer:
    def __init__(self) -> None:
        self.buf = bytearray(CDR_LE)

    def align(self, n: int) -> None:
        self.buf += b"\x00" * ((-(len(self.buf) - 4)) % n)

    def u32(self, v: int) -> None:
        self.align(4)
        self.buf += struct.pack("<I", v)

    def i32(self, v: int) -> None:
        self.align(4)
        self.buf += struct.pack("<i", v)

    def string(self, s: str) -> None:
        raw = s.encode("utf-8") + b"\x00"
        self.u32(len(raw))
        self.buf += raw

    def doubles(self, values: Sequence[float] | np.ndarray) -> None:
        arr = np.asarray(values, dtype="<f8").reshape(-1)
        self.u32(arr.size)
        if arr.size:
            self.align(8)
            self.buf += arr.tobytes()


def encode_joint_state(
    stamp_ns: int,
    name: Sequence[str],
    position: Sequence[float] | np.ndarray = (),
    velocity: Sequence[float] | np.ndarray = (),
    effort: Sequence[float] | np.ndarray = (),
    frame_id: str = "",
) -> bytes:
    """The CDR payload of a JointState (``stamp_ns`` >= 0, ns since the epoch)."""
    w = _Writer()
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    w.i32(sec)
    w.u32(nanosec)
    w.string(frame_id)
    w.u32(len(name))
    for n in name:
        w.string(n)
    for values in (position, velocity, effort):
        w.doubles(values)
    return bytes(w.buf)


def encode_float64_multi_array(data: Sequence[float] | np.ndarray, label: str = "") -> bytes:
    """The CDR payload of a ``std_msgs/msg/Float64MultiArray`` holding ``data``: one dimension
    (``label``, size and stride the length of ``data``) when ``label`` is given, none otherwise;
    ``data_offset`` 0."""
    arr = np.asarray(data, dtype=np.float64).reshape(-1)
    w = _Writer()
    if label:
        w.u32(1)  # layout.dim: one MultiArrayDimension
        w.string(label)
        w.u32(arr.size)
        w.u32(arr.size)
    else:
        w.u32(0)
    w.u32(0)  # layout.data_offset
    w.doubles(arr)
    return bytes(w.buf)


def decode_float64_multi_array(data: bytes | memoryview) -> FloatArray:
    """The ``data`` of a ``std_msgs/msg/Float64MultiArray`` payload (raises CdrError)."""
    check_encapsulation(data)
    c = _Cursor(data)
    for k in range(c.count("layout.dim")):
        c.string(f"layout.dim[{k}].label")
        c.u32(f"layout.dim[{k}].size")
        c.u32(f"layout.dim[{k}].stride")
    c.u32("layout.data_offset")
    return _values(data, c.doubles("data"))


def decode_float64(data: bytes | memoryview) -> float:
    """The ``data`` of a ``std_msgs/msg/Float64`` payload (raises CdrError)."""
    check_encapsulation(data)
    c = _Cursor(data)
    c.align(8)
    c.need(8, "data")
    (v,) = struct.unpack_from("<d", data, c.pos)
    return float(v)
