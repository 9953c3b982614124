"""Decoding batches of samples and estimates into columns (the dashboard's 1 kHz feed).

:func:`decode_samples` and :func:`decode_estimates` accept exactly what
:func:`vdamp_dash.wire.decode_sample` and :func:`vdamp_dash.wire.decode_estimate` accept and
reject the rest with the wire's own error. The usual batch (every payload as the vdamp
publishers write it, one J) goes through the readers' checked Struct fields
(:func:`~vdamp_dash.wire.structs.sample_fields`, the bounds checked in C); otherwise the common
case (the known fields, plain numbers, scalar extras) is checked here with a few type tests per
message and one vectorised range check per batch, its bounds from :mod:`vdamp_dash.wire.bounds`;
anything else, or anything out of range, goes through the wire's validators, which decide and
name the offending field. The dashboard decodes every sample and estimate of a 1 kHz device; through
``wire.Sample`` objects that costs about 40 µs a message, here a fifth of it.

``tests/test_dashboard_decode.py`` checks the equivalence with the wire module on generated
payloads, valid and broken. (``vdamp_dash.dashboard.decode`` re-exports this module.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from vdamp_dash.wire.bounds import (
    ESTIMATE_BOUNDS,
    INT64_MAX,
    MAX_JOINTS,
    MAX_ORDER,
    SAMPLE_BOUNDS,
)
from vdamp_dash.wire.check import WireError, parse_payload, valid_boot
from vdamp_dash.wire.messages import Estimate, Sample
from vdamp_dash.wire.structs import (
    ESTIMATE_STRUCT_FIELDS,
    SAMPLE_STRUCT_FIELDS,
    UNSET,
    estimate_fields,
    sample_fields,
)

FloatArray = npt.NDArray[np.float64]

#: sample fields the dashboard keeps, in column order
SAMPLE_COLUMNS = ("position", "velocity", "torque", "normal_force", "damping_ref")
#: estimate vector fields the dashboard keeps
ESTIMATE_COLUMNS = ("damping", "damping_std", "torque_est", "forgetting")

_NUMBERS = frozenset({float, int})
_SCALARS = frozenset({str, int, float, bool, type(None)})
_S_LIMITS = SAMPLE_BOUNDS
#: the estimate's (n, J) columns (forgetting's low bound is open: checked apart)
_E_LIMITS = {name: b for name, b in ESTIMATE_BOUNDS.items() if name != "weights"}
_W_LO, _W_HI = ESTIMATE_BOUNDS["weights"]
_S_HEAD = frozenset({"v", "seq", "stamp_ns"})
_E_HEAD = frozenset({"v", "seq", "stamp_ns", "config_rev", "weights", "updated"})


@dataclass
class SampleBlock:
    """Samples of one device with one number of joints, as columns (arrival order).

    ``fields[name]`` has shape (n, J) for each name of :data:`SAMPLE_COLUMNS` (NaN where a
    sample left an optional field out).
    """

    seq: npt.NDArray[np.int64]
    stamp_ns: npt.NDArray[np.int64]
    fields: dict[str, FloatArray]

    @property
    def joints(self) -> int:
        return self.fields["position"].shape[1]

    def __len__(self) -> int:
        return self.seq.shape[0]

    def tail(self, i: int) -> SampleBlock:
        """The samples from the ``i``-th on."""
        return SampleBlock(
            self.seq[i:], self.stamp_ns[i:], {k: v[i:] for k, v in self.fields.items()}
        )


@dataclass
class EstimateBlock:
    """Estimates of one device with one number of joints and one order, as columns.

    ``fields[name]`` has shape (n, J) for :data:`ESTIMATE_COLUMNS`; ``weights`` (n, J, order).
    """

    seq: npt.NDArray[np.int64]
    stamp_ns: npt.NDArray[np.int64]
    config_rev: npt.NDArray[np.int64]
    fields: dict[str, FloatArray]
    weights: FloatArray

    @property
    def joints(self) -> int:
        return self.weights.shape[1]

    @property
    def order(self) -> int:
        return self.weights.shape[2]

    def __len__(self) -> int:
        return self.seq.shape[0]


def _head_ok(obj: Any) -> bool:
    if type(obj) is not dict:
        return False
    v = obj.get("v", 1)
    seq, stamp = obj.get("seq"), obj.get("stamp_ns")
    return (
        type(v) is int
        and v == 1
        and type(seq) is int
        and type(stamp) is int
        and 0 <= seq <= INT64_MAX
        and 0 <= stamp <= INT64_MAX
    )


def _extra_ok(key: str, value: Any) -> bool:
    """An unknown field the wire module surely accepts (else it decides: the slow path)."""
    t = type(value)
    if t is str:
        return value.isascii() and key.isascii()
    return t in _SCALARS and key.isascii() and not (t is float and not math.isfinite(value))


def _numbers(value: Any, joints: int) -> bool:
    """A list of ``joints`` ints and floats (not bools)."""
    if type(value) is not list or len(value) != joints:
        return False
    for x in value:
        t = type(x)
        if t is not float and t is not int:
            return False
    return True


def _plain_sample(obj: Any) -> tuple[tuple[str, ...], list[list[Any]]] | None:
    """(field names, their lists) if ``obj`` is a plainly valid sample but for the ranges."""
    if not _head_ok(obj):
        return None
    pos = obj.get("position")
    if type(pos) is not list or not 0 < len(pos) <= MAX_JOINTS:
        return None
    joints = len(pos)
    names: list[str] = []
    rows: list[list[Any]] = []
    for k, val in obj.items():
        if k in _S_LIMITS:
            if not _numbers(val, joints):
                return None
            names.append(k)
            rows.append(val)
        elif k == "saturated":
            if type(val) is not list or len(val) != joints or set(map(type, val)) != {bool}:
                return None
        elif k == "boot" and not valid_boot(val):
            return None
        elif k not in _S_HEAD and not _extra_ok(k, val):
            return None
    if "velocity" not in obj or "torque" not in obj:
        return None
    return tuple(names), rows


def _plain_estimate(obj: Any) -> tuple[tuple[str, ...], list[list[Any]], list[Any]] | None:
    """(vector names, their lists, weights) if ``obj`` is plainly valid but for the ranges."""
    if not _head_ok(obj):
        return None
    rev, damping = obj.get("config_rev"), obj.get("damping")
    weights, updated = obj.get("weights"), obj.get("updated")
    if type(rev) is not int or not 0 <= rev <= INT64_MAX or type(damping) is not list:
        return None
    joints = len(damping)
    if not 0 < joints <= MAX_JOINTS or type(weights) is not list or len(weights) != joints:
        return None
    order = len(weights[0]) if type(weights[0]) is list else 0
    if not 0 < order <= MAX_ORDER or not all(_numbers(w, order) for w in weights):
        return None
    if type(updated) is not list or len(updated) != joints or set(map(type, updated)) != {bool}:
        return None
    names: list[str] = []
    rows: list[list[Any]] = []
    for k, val in obj.items():
        if k in _E_LIMITS:
            if not _numbers(val, joints):
                return None
            names.append(k)
            rows.append(val)
        elif k not in _E_HEAD and not _extra_ok(k, val):
            return None
    if len(names) < 4 + ("error" in obj):  # damping, torque_est, forgetting, damping_std
        return None
    return tuple(names), rows, weights


def _bounds(names: tuple[str, ...], limits: dict[str, tuple[float, float]]):
    lo = np.array([[limits[n][0]] for n in names])
    hi = np.array([[limits[n][1]] for n in names])
    return lo, hi


#: where each column is in the readers' fields (SAMPLE_STRUCT_FIELDS, ESTIMATE_STRUCT_FIELDS)
_S_AT = tuple(SAMPLE_STRUCT_FIELDS.index(c) for c in SAMPLE_COLUMNS)
_E_AT = tuple(ESTIMATE_STRUCT_FIELDS.index(c) for c in ESTIMATE_COLUMNS)


def _typed_samples(payloads: list[Any]) -> SampleBlock | None:
    """The usual batch (every payload plainly valid, one J) through the readers' checked fields
    (:func:`~vdamp_dash.wire.structs.sample_fields`: types, bounds and lengths, the bounds in C);
    None if any payload needs a closer look."""
    rows = []
    for p in payloads:
        f = sample_fields(p)
        if f is None:
            return None
        rows.append(f)
    J = len(rows[0][2])
    for f in rows:
        if len(f[2]) != J:
            return None
    n = len(rows)
    fields: dict[str, FloatArray] = {}
    for c, at in zip(SAMPLE_COLUMNS, _S_AT, strict=True):
        values = [f[at] for f in rows]
        absent = [v is UNSET for v in values]
        if all(absent):
            fields[c] = np.full((n, J), np.nan)
        elif any(absent):
            nan = [math.nan] * J
            fields[c] = np.array([nan if v is UNSET else v for v in values], dtype=np.float64)
        else:
            fields[c] = np.array(values, dtype=np.float64)
    seq = np.fromiter((f[0] for f in rows), np.int64, n)
    stamp = np.fromiter((f[1] for f in rows), np.int64, n)
    return SampleBlock(seq, stamp, fields)


def decode_samples(payloads: list[Any]) -> tuple[list[SampleBlock], list[str]]:
    """Decode sample payloads of one device.

    Returns
    -------
    blocks : list of SampleBlock
        One per run of consecutive samples with the same number of joints (almost always
        one), in arrival order.
    errors : list of str
        The wire module's error of every payload rejected.
    """
    if payloads:
        block = _typed_samples(payloads)
        if block is not None:
            return [block], []
    errors: list[str] = []
    out: list[tuple[int, int, int, dict[str, FloatArray]]] = []  # index, seq, stamp, fields
    groups: dict[tuple[int, tuple[str, ...]], list[tuple[int, Any, list[list[Any]]]]] = {}
    for i, payload in enumerate(payloads):
        try:
            obj = parse_payload(payload)
        except WireError as exc:
            errors.append(str(exc))
            continue
        plain = _plain_sample(obj)
        if plain is None:
            _slow_sample(i, obj, out, errors)
        else:
            names, rows = plain
            groups.setdefault((len(rows[0]), names), []).append((i, obj, rows))
    for (_, names), items in groups.items():
        try:
            m = np.array([rows for _, _, rows in items], dtype=np.float64)  # (n, F, J)
        except OverflowError:  # an integer beyond float range: the wire module says which
            for i, obj, _ in items:
                _slow_sample(i, obj, out, errors)
            continue
        lo, hi = _bounds(names, _S_LIMITS)
        ok = ((m >= lo) & (m <= hi)).all(axis=(1, 2))  # NaN fails both
        if len(groups) == 1 and not out and not errors and ok.all():  # the usual batch
            n, _, joints = m.shape
            absent = np.full((n, joints), np.nan)
            fields = {c: m[:, names.index(c)] if c in names else absent for c in SAMPLE_COLUMNS}
            seq = np.fromiter((obj["seq"] for _, obj, _ in items), np.int64, n)
            stamp = np.fromiter((obj["stamp_ns"] for _, obj, _ in items), np.int64, n)
            return [SampleBlock(seq, stamp, fields)], errors
        for (i, obj, _), good, mi in zip(items, ok, m, strict=True):
            if good:
                fields = {n: mi[f] for f, n in enumerate(names) if n in SAMPLE_COLUMNS}
                out.append((i, obj["seq"], obj["stamp_ns"], fields))
            else:
                _slow_sample(i, obj, out, errors)
    out.sort(key=lambda r: r[0])
    return _sample_blocks(out), errors


def _slow_sample(i: int, obj: Any, out: list, errors: list[str]) -> None:
    try:
        s = Sample.from_dict(obj)
    except WireError as exc:
        errors.append(str(exc))
        return
    fields = {n: getattr(s, n) for n in SAMPLE_COLUMNS if getattr(s, n) is not None}
    out.append((i, s.seq, s.stamp_ns, fields))


def _sample_blocks(rows: list[tuple[int, int, int, dict[str, FloatArray]]]) -> list[SampleBlock]:
    blocks: list[SampleBlock] = []
    start = 0
    for end in range(1, len(rows) + 1):
        if end < len(rows) and len(rows[end][3]["position"]) == len(rows[start][3]["position"]):
            continue
        run = rows[start:end]
        n, joints = len(run), len(run[0][3]["position"])
        fields = {}
        for name in SAMPLE_COLUMNS:
            col = np.full((n, joints), np.nan)
            for r, (_, _, _, f) in enumerate(run):
                v = f.get(name)
                if v is not None:
                    col[r] = v
            fields[name] = col
        blocks.append(
            SampleBlock(
                np.fromiter((r[1] for r in run), np.int64, n),
                np.fromiter((r[2] for r in run), np.int64, n),
                fields,
            )
        )
        start = end
    return blocks


def _typed_estimates(payloads: list[Any]) -> EstimateBlock | None:
    """The usual batch of estimates (one J, one order) through the readers' checked fields
    (:func:`~vdamp_dash.wire.structs.estimate_fields`; see :func:`_typed_samples`)."""
    rows = []
    for p in payloads:
        f = estimate_fields(p)
        if f is None:
            return None
        rows.append(f)
    J, order = len(rows[0][2]), len(rows[0][5][0])
    for f in rows:
        if len(f[2]) != J or len(f[5][0]) != order:
            return None
    n = len(rows)
    fields = {
        c: np.array([f[at] for f in rows], dtype=np.float64)
        for c, at in zip(ESTIMATE_COLUMNS, _E_AT, strict=True)
    }
    weights = np.array([f[5] for f in rows], dtype=np.float64)
    seq = np.fromiter((f[0] for f in rows), np.int64, n)
    stamp = np.fromiter((f[1] for f in rows), np.int64, n)
    rev = np.fromiter((f[8] for f in rows), np.int64, n)
    return EstimateBlock(seq, stamp, rev, fields, weights)


def decode_estimates(payloads: list[Any]) -> tuple[list[EstimateBlock], list[str]]:
    """Decode estimate payloads of one device (see :func:`decode_samples`).

    Blocks are runs of consecutive estimates with the same number of joints and order.
    """
    if payloads:
        block = _typed_estimates(payloads)
        if block is not None:
            return [block], []
    errors: list[str] = []
    out: list[tuple[int, int, int, int, dict[str, FloatArray], FloatArray]] = []
    groups: dict[tuple, list[tuple[int, Any, list[list[Any]], list[Any]]]] = {}
    for i, payload in enumerate(payloads):
        try:
            obj = parse_payload(payload)
        except WireError as exc:
            errors.append(str(exc))
            continue
        plain = _plain_estimate(obj)
        if plain is None:
            _slow_estimate(i, obj, out, errors)
        else:
            names, rows, weights = plain
            groups.setdefault((len(rows[0]), len(weights[0]), names), []).append(
                (i, obj, rows, weights)
            )
    for (_, _, names), items in groups.items():
        try:
            m = np.array([rows for _, _, rows, _ in items], dtype=np.float64)  # (n, F, J)
            w = np.array([wt for _, _, _, wt in items], dtype=np.float64)  # (n, J, order)
        except OverflowError:
            for i, obj, _, _ in items:
                _slow_estimate(i, obj, out, errors)
            continue
        lo, hi = _bounds(names, _E_LIMITS)
        ok = ((m >= lo) & (m <= hi)).all(axis=(1, 2))
        ok &= (m[:, names.index("forgetting")] > 0.0).all(axis=1)
        ok &= ((w >= _W_LO) & (w <= _W_HI)).all(axis=(1, 2))
        if len(groups) == 1 and not out and not errors and ok.all():  # the usual batch
            n = m.shape[0]
            fields = {c: m[:, names.index(c)] for c in ESTIMATE_COLUMNS}
            seq = np.fromiter((obj["seq"] for _, obj, _, _ in items), np.int64, n)
            stamp = np.fromiter((obj["stamp_ns"] for _, obj, _, _ in items), np.int64, n)
            rev = np.fromiter((obj["config_rev"] for _, obj, _, _ in items), np.int64, n)
            return [EstimateBlock(seq, stamp, rev, fields, w)], errors
        for (i, obj, _, _), good, mi, wi in zip(items, ok, m, w, strict=True):
            if good:
                fields = {n: mi[f] for f, n in enumerate(names) if n in ESTIMATE_COLUMNS}
                out.append((i, obj["seq"], obj["stamp_ns"], obj["config_rev"], fields, wi))
            else:
                _slow_estimate(i, obj, out, errors)
    out.sort(key=lambda r: r[0])
    return _estimate_blocks(out), errors


def _slow_estimate(i: int, obj: Any, out: list, errors: list[str]) -> None:
    try:
        e = Estimate.from_dict(obj)
    except WireError as exc:
        errors.append(str(exc))
        return
    fields = {n: getattr(e, n) for n in ESTIMATE_COLUMNS}
    out.append((i, e.seq, e.stamp_ns, e.config_rev, fields, e.weights))


def _estimate_blocks(rows: list) -> list[EstimateBlock]:
    blocks: list[EstimateBlock] = []
    start = 0
    for end in range(1, len(rows) + 1):
        if end < len(rows) and rows[end][5].shape == rows[start][5].shape:
            continue
        run = rows[start:end]
        n = len(run)
        fields = {name: np.array([r[4][name] for r in run]) for name in ESTIMATE_COLUMNS}
        blocks.append(
            EstimateBlock(
                np.fromiter((r[1] for r in run), np.int64, n),
                np.fromiter((r[2] for r in run), np.int64, n),
                np.fromiter((r[3] for r in run), np.int64, n),
                fields,
                np.array([r[5] for r in run]),
            )
        )
        start = end
    return blocks
