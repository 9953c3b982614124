"""Decoding batches of samples and estimates into columns, for the dashboard's 1 kHz feed.

:func:`decode_samples` and :func:`decode_estimates` accept exactly what
:func:`vdamp_dash.wire.decode_sample` and :func:`vdamp_dash.wire.decode_estimate` accept and
reject the rest with the wire module's own error. The common case (payloads as the vdamp
publishers write them: the known fields, plain numbers, scalar extras) is checked here with a
few type tests per message and one vectorised range check per batch; anything else, or
anything out of range, goes through the wire module, which decides and names the offending
field. The dashboard decodes every sample and estimate of a 1 kHz device; through
``wire.Sample`` objects that costs about 40 µs a message, here a fifth of it.

``tests/test_dashboard_decode.py`` checks the equivalence with the wire module on generated
payloads, valid and broken.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from vdamp_dash import wire

FloatArray = npt.NDArray[np.float64]

#: sample fields the dashboard keeps, in column order
SAMPLE_COLUMNS = ("position", "velocity", "torque", "normal_force", "damping_ref")
#: estimate vector fields the dashboard keeps
ESTIMATE_COLUMNS = ("damping", "damping_std", "torque_est", "forgetting")

_NUMBERS = frozenset({float, int})
_SCALARS = frozenset({str, int, float, bool, type(None)})
_S_LIMITS = wire.SAMPLE_BOUNDS
#: the estimate's (n, J) columns (forgetting's low bound is open: checked apart)
_E_LIMITS = {name: b for name, b in wire.ESTIMATE_BOUNDS.items() if name != "weights"}
_W_LO, _W_HI = wire.ESTIMATE_BOUNDS["weights"]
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
        and 0 <= seq <= wire.INT64_MAX
        and 0 <= stamp <= wire.INT64_MAX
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
    if type(pos) is not list or not 0 < len(pos) <= wire.MAX_JOINTS:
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
        elif k == "boot" and not wire.valid_boot(val):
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
    if type(rev) is not int or not 0 <= rev <= wire.INT64_MAX or type(damping) is not list:
        return None
    joints = len(damping)
    if not 0 < joints <= wire.MAX_JOINTS or type(weights) is not list or len(weights) != joints:
        return None
    order = len(weights[0]) if type(weights[0]) is list else 0
    if not 0 < order <= wire.MAX_ORDER or not all(_numbers(w, order) for w in weights):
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


def _typed_rows(decoder: Any, payloads: list[Any]) -> list[Any] | None:
    """Every payload through a typed decoder of the wire, or None at the first it leaves to the
    full decoder."""
    rows = []
    try:
        for p in payloads:
            if len(p) > wire.MAX_PAYLOAD_BYTES:
                return None
            rows.append(decoder.decode(p))
    except (*wire.FAST_ERRORS, TypeError):
        return None
    return rows


def _typed_samples(payloads: list[Any]) -> SampleBlock | None:
    """The usual batch (every payload plainly valid, one J) through the wire's typed msgspec
    decoder, which checks types and bounds in C; None if any payload needs a closer look."""
    rows = _typed_rows(wire.fast_sample_decoder(), payloads)
    if rows is None:
        return None
    J = len(rows[0].position)
    cols: dict[str, list[Any]] = {c: [] for c in SAMPLE_COLUMNS}
    unset = wire.UNSET
    for r in rows:
        for c in SAMPLE_COLUMNS:
            v = getattr(r, c)
            if v is unset:
                v = None
            elif len(v) != J:
                return None
            cols[c].append(v)
        for extra in (r.true_velocity, r.true_torque, r.true_damping, r.saturated):
            if extra is not unset and len(extra) != J:
                return None
        if r.boot is not unset:
            try:
                r.boot.encode("utf-8")
            except UnicodeEncodeError:
                return None
    n = len(rows)
    fields: dict[str, FloatArray] = {}
    for c, values in cols.items():
        if all(v is None for v in values):
            fields[c] = np.full((n, J), np.nan)
        elif any(v is None for v in values):
            nan = [math.nan] * J
            fields[c] = np.array([nan if v is None else v for v in values], dtype=np.float64)
        else:
            fields[c] = np.array(values, dtype=np.float64)
    seq = np.fromiter((r.seq for r in rows), np.int64, n)
    stamp = np.fromiter((r.stamp_ns for r in rows), np.int64, n)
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
            obj = wire.parse_payload(payload)
        except wire.WireError as exc:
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
        s = wire.Sample.from_dict(obj)
    except wire.WireError as exc:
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
    """The usual batch of estimates through the wire's typed decoder (see
    :func:`_typed_samples`)."""
    rows = _typed_rows(wire.fast_estimate_decoder(), payloads)
    if rows is None:
        return None
    J, order = len(rows[0].damping), len(rows[0].weights[0])
    for r in rows:
        if not (
            len(r.damping) == J
            and len(r.torque_est) == J
            and len(r.forgetting) == J
            and len(r.damping_std) == J
            and len(r.updated) == J
            and len(r.weights) == J
            and (r.error is wire.UNSET or len(r.error) == J)
            and all(len(w) == order for w in r.weights)
            and min(r.forgetting) > 0.0
        ):
            return None
    n = len(rows)
    fields = {
        c: np.array([getattr(r, c) for r in rows], dtype=np.float64) for c in ESTIMATE_COLUMNS
    }
    weights = np.array([r.weights for r in rows], dtype=np.float64)
    seq = np.fromiter((r.seq for r in rows), np.int64, n)
    stamp = np.fromiter((r.stamp_ns for r in rows), np.int64, n)
    rev = np.fromiter((r.config_rev for r in rows), np.int64, n)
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
            obj = wire.parse_payload(payload)
        except wire.WireError as exc:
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
        e = wire.Estimate.from_dict(obj)
    except wire.WireError as exc:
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
