"""``vdamp bench wire``: decoding and encoding one message of each kind, old path against new.

For each kind (the sample and the estimate at J = 1 and J = 100), in one process on one core,
the best of ``--repeats`` loops of ``--number`` calls (a twentieth at J = 100), per message, of
the operations below. The loops are short and interleaved: each round runs every operation of
the case once, so that the machine's changes of speed (it is shared) fall on an operation and
its baseline alike, and the best of many short loops is one that nothing interrupted.

- ``json.loads`` and ``json.dumps`` of the same bytes (the baselines: every other time is shown
  as a ratio to them, decoding to ``json.loads``, encoding to ``json.dumps``);
- decode, old path: ``Cls.from_dict(parse_payload(p))``, the hand-written validators alone (what
  ``decode_<kind>`` was before issue 18);
- decode, new path: ``wire.decode_<kind>(p)``, the msgspec Struct first (the validators only for
  what the Struct refuses), a message (with numpy arrays for the sample and the estimate);
- read: ``wire.read_sample`` / ``wire.read_estimate``, the services' validating decoder (the same
  Struct, plain lists);
- encode, old path: ``message.to_dict()`` through Python's ``json`` (what every ``to_json`` was
  before issue 18, and what it still is for the kinds other than the estimate);
- encode, new path: ``wire.sample_payload`` / ``wire.estimate_payload_arrays`` for one message,
  and ``wire.sample_payloads`` / ``wire.estimate_payloads`` per message of a block of 1,000.

The target: the validating decoders (decode, new path, and read) cost no more than
``json.loads`` of the same bytes (ratio <= 1).

Output, into ``--out`` (default ``out/bench-wire``): the table printed, ``results.json`` (every
time, in microseconds per message, and every ratio) and ``wire.png``, the ratios as horizontal
bars on a log axis with the baseline at 1 (:func:`wire_figure`).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from vdamp_dash import wire
from vdamp_dash.errors import CliError
from vdamp_dash.figures import out_folder_problem, pyplot, save_png
from vdamp_dash.output_file import replacing
from vdamp_dash.wire.check import _dumps as _python_json

#: operations whose ratio to json.loads must be <= 1
VALIDATING = ("decode, new path", "read (lists)")
#: messages in a block of the block encoders
BLOCK = 1000


@dataclass
class Timing:
    """One operation on one case: microseconds per message and the ratio to the baseline."""

    case: str
    op: str
    us: float
    ratio: float
    baseline: str


def add_wire_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--number", type=int, default=200, help="calls per loop (J = 1)")
    parser.add_argument(
        "--repeats", type=int, default=40, help="best of N loops (interleaved with the others)"
    )
    parser.add_argument(
        "--out", default="out/bench-wire", metavar="DIR", help="folder for wire.png, results.json"
    )


def _interleaved(ops: Sequence[tuple[Callable[[], Any], int]], repeats: int) -> list[float]:
    """For each ``(fn, number)`` of ``ops``, the best of ``repeats`` loops of ``number`` calls, in
    microseconds per call. The loops are interleaved (each round runs every operation's loop
    once), so that a change of the machine's speed during the run (it is shared) falls on
    every operation alike and the ratios of one run stay comparable."""
    best = [float("inf")] * len(ops)
    for _ in range(repeats):
        for i, (fn, number) in enumerate(ops):
            t0 = time.perf_counter()
            for _ in range(number):
                fn()
            best[i] = min(best[i], (time.perf_counter() - t0) / number)
    return [b * 1e6 for b in best]


def _sample(joints: int, rng: np.random.Generator) -> wire.Sample:
    j = joints
    return wire.Sample(
        seq=123_456,
        stamp_ns=1_765_000_000_123_456_789,
        position=rng.normal(size=j),
        velocity=rng.normal(size=j) * 3,
        torque=rng.normal(size=j) * 10,
        normal_force=np.abs(rng.normal(size=j)) * 50,
        damping_ref=np.full(j, 3.0),
        true_velocity=rng.normal(size=j),
        true_torque=rng.normal(size=j),
        true_damping=rng.uniform(0, 5, size=j),
        saturated=np.zeros(j, dtype=bool),
        extra={"boot": "a1b2c3d4"},
    )


def _estimate(joints: int, rng: np.random.Generator) -> wire.Estimate:
    j = joints
    return wire.Estimate(
        seq=123_456,
        stamp_ns=1_765_000_000_123_456_789,
        damping=rng.uniform(0, 5, size=j),
        torque_est=rng.normal(size=j),
        forgetting=rng.uniform(0.9, 1.0, size=j),
        weights=rng.normal(size=(j, 2)),
        damping_std=rng.uniform(0, 1, size=j),
        updated=np.ones(j, dtype=bool),
        config_rev=3,
        error=rng.normal(size=j) * 1e-3,
    )


def _cases() -> list[tuple[str, str, Any]]:
    rng = np.random.default_rng(18)
    return [
        ("sample J=1", "sample", _sample(1, rng)),
        ("sample J=100", "sample", _sample(100, rng)),
        ("estimate J=1", "estimate", _estimate(1, rng)),
        ("estimate J=100", "estimate", _estimate(100, rng)),
        ("reference eq31", "reference", wire.Reference.from_dict({"profile": "eq31"})),
        (
            "reference steps x100",
            "reference",
            wire.Reference.from_dict(
                {"profile": "steps", "values": rng.uniform(0, 5, 100).tolist(), "period": 2.0}
            ),
        ),
        ("config", "config", wire.Config({"lambda_min": 0.9, "order": 3}, reset=True)),
        (
            "status",
            "status",
            wire.Status(
                "estimator",
                "rig1",
                1_765_000_000_123_456_789,
                4242,
                1000.0,
                {"received": 10, "published": 9, "dropped": 0},
                12.5,
                latency_ms={"p50": 0.2, "p99": 1.1, "max": 3.0},
                params={"order": 2, "lambda_min": 0.95},
            ),
        ),
    ]


def _fast_encoders(kind: str, m: Any) -> list[tuple[str, Callable[[], Any]]]:
    """The new encoders of ``m`` (sample and estimate), checked to give ``m.to_json()``'s
    fields and numbers."""
    expected = m.to_json()
    if kind == "sample":
        d = json.loads(expected)
        one = lambda: wire.sample_payload(d)  # noqa: E731
        names = [n for n in wire.SAMPLE_BOUNDS if getattr(m, n) is not None] + ["saturated"]
        cols = {n: np.repeat(np.asarray(getattr(m, n))[None], BLOCK, axis=0) for n in names}
        stamps = [m.stamp_ns] * BLOCK
        boot = m.extra["boot"]
        block = lambda: wire.sample_payloads(m.seq, stamps, cols, boot)  # noqa: E731
    elif kind == "estimate":
        head = (m.seq, m.stamp_ns)
        arrays = (m.damping, m.torque_est, m.forgetting, m.weights, m.damping_std, m.updated)
        one = lambda: wire.estimate_payload_arrays(*head, *arrays, m.config_rev, m.error)  # noqa: E731
        tiled = [np.repeat(np.asarray(a)[None], BLOCK, axis=0) for a in arrays]
        err = np.repeat(m.error[None], BLOCK, axis=0)
        seqs, stamps = [m.seq] * BLOCK, [m.stamp_ns] * BLOCK
        block = lambda: wire.estimate_payloads(seqs, stamps, *tiled, m.config_rev, err)  # noqa: E731
    else:
        return []
    # (the same numbers; the estimate's the same bytes too, to_json being the one estimate
    # encoder; the sample's not always: Python's json writes 7.6e-05 and 1e+16, msgspec and
    # orjson 0.000076 and 1e16)
    if kind == "estimate" and (one() != expected or block()[0] != expected):
        raise AssertionError("estimate: the encoders do not give to_json()'s bytes")
    if json.loads(one()) != json.loads(expected) or json.loads(block()[0]) != json.loads(expected):
        raise AssertionError(f"{kind}: the new encoders do not give to_json()'s numbers")
    return [("encode, new path", one), (f"encode, block of {BLOCK}", block)]


def measure(number: int, repeats: int) -> list[Timing]:
    """Every timing of every case (see the module docstring): per case, every operation and its
    baseline interleaved (:func:`_interleaved`)."""
    out: list[Timing] = []
    for case, kind, m in _cases():
        payload = m.to_json()
        obj = json.loads(payload)
        n = max(2, number // (20 if "100" in case else 1))
        cls = wire.MESSAGE_TYPES[kind]
        decode_new = getattr(wire, f"decode_{kind}")
        if decode_new(payload) != m or cls.from_dict(wire.parse_payload(payload)) != m:
            raise AssertionError(f"{case}: a decoder does not give the message back")
        p, c, new = payload, cls, decode_new
        decoders: list[tuple[str, Callable[[], Any]]] = [
            ("json.loads", lambda: json.loads(p)),  # noqa: B023
            ("decode, old path", lambda: c.from_dict(wire.parse_payload(p))),  # noqa: B023
            ("decode, new path", lambda: new(p)),  # noqa: B023
        ]
        if kind in ("sample", "estimate"):
            read = wire.read_sample if kind == "sample" else wire.read_estimate
            decoders.append(("read (lists)", lambda r=read: r(p)))  # noqa: B023
        encoders: list[tuple[str, Callable[[], Any]]] = [
            ("json.dumps", lambda o=obj: json.dumps(o, separators=(",", ":"))),
            ("encode, old path", lambda m=m: _python_json(m.to_dict())),
            *_fast_encoders(kind, m),
        ]
        ops = decoders + encoders
        per = [BLOCK if op.startswith("encode, block") else 1 for op, _ in ops]
        times = _interleaved(
            [(fn, max(2, n // k)) for (_, fn), k in zip(ops, per, strict=True)], repeats
        )
        us = {op: t / k for (op, _), t, k in zip(ops, times, per, strict=True)}
        decoding = {op for op, _ in decoders}
        for op, _ in ops:
            base = "json.loads" if op in decoding else "json.dumps"
            out.append(Timing(case, op, us[op], us[op] / us[base], base))
    return out


def _table(timings: Sequence[Timing]) -> list[str]:
    lines = [f"{'case':<22} {'operation':<24} {'us/message':>11} {'ratio':>7}  to"]
    for t in timings:
        mark = ""
        if t.op in VALIDATING:
            mark = "  (<= 1: met)" if t.ratio <= 1.0 else "  (<= 1: NOT met)"
        lines.append(f"{t.case:<22} {t.op:<24} {t.us:11.2f} {t.ratio:7.2f}  {t.baseline}{mark}")
    return lines


def render_wire(results: dict[str, Any]) -> str:
    """What ``vdamp bench wire`` prints, from its ``results.json`` (docs/benchmarks.md shows
    it): the title, one line per case and operation, and the target."""
    timings = [Timing(**t) for t in results["timings"]]
    bad = [t for t in timings if t.op in VALIDATING and t.ratio > 1.0]
    target = "target: validating decoders <= json.loads of the same bytes: " + (
        "met" if not bad else "NOT met for " + ", ".join(f"{t.case} {t.op}" for t in bad)
    )
    return "\n".join([results["title"], *_table(timings), target])


def run_wire(args: argparse.Namespace) -> int:
    problem = out_folder_problem(args.out)
    if problem:
        raise CliError(problem)
    try:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
        pinned = "pinned to one core"
    except (AttributeError, OSError):
        pinned = "not pinned"
    timings = measure(args.number, args.repeats)
    title = (
        f"vdamp bench wire (best of {args.repeats} interleaved loops, {pinned}, "
        f"Python {platform.python_version()})"
    )
    results = {"title": title, "timings": [asdict(t) for t in timings]}
    print(render_wire(results))
    os.makedirs(args.out, exist_ok=True)
    path_json = os.path.join(args.out, "results.json")
    with replacing(path_json) as fh:
        json.dump(results, fh, indent=1)
    print(f"results: {path_json}")
    path = save_png(wire_figure(timings, title), os.path.join(args.out, "wire.png"))
    print(f"figure: {path}")
    return 0


def wire_figure(timings: Sequence[Timing], title: str = "vdamp bench wire") -> Any:
    """The figure of ``vdamp bench wire`` (not saved): for each case, one horizontal bar per
    operation (its ratio to json.loads or json.dumps, log axis, labelled with the microseconds
    per message), the baselines at 1 as a dashed line."""
    plt = pyplot()
    rows = [t for t in timings if t.op not in ("json.loads", "json.dumps")]
    fig, ax = plt.subplots(figsize=(12, 1.5 + 0.28 * len(rows)))
    ys = np.arange(len(rows))[::-1]
    ops = sorted({t.op for t in rows}, key=[t.op for t in rows].index)
    colors = dict(zip(ops, plt.rcParams["axes.prop_cycle"].by_key()["color"], strict=False))
    for y, t in zip(ys, rows, strict=True):
        ax.barh(y, t.ratio, height=0.7, color=colors[t.op], label=t.op)
        ax.text(t.ratio * 1.08, y, f"{t.ratio:.2f}x ({t.us:.1f} us)", va="center", fontsize=7)
    ax.axvline(1.0, color="k", ls="--", lw=1, label="json.loads / json.dumps of the same bytes")
    ax.set_xscale("log")
    ratios = [t.ratio for t in rows]
    ax.set_xlim(min(ratios + [1.0]) / 2, max(ratios + [1.0]) * 6)
    ax.set_yticks(ys, [f"{t.case}: {t.op}" for t in rows], fontsize=7)
    ax.set_ylim(-0.7, len(rows) - 0.3)
    ax.set_xlabel("time per message as a ratio to json.loads (decoding) or json.dumps (encoding)")
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=True))
    outside = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0)}  # (it hides no bar)
    ax.legend(unique.values(), unique.keys(), fontsize=7, **outside)
    ax.grid(axis="x", which="both", alpha=0.3)
    ax.set_title(title, fontsize=9)
    return fig
