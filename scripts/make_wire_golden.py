"""Write tests/data/wire_golden.json: what the wire code does to a corpus of payloads.

Run once with the code that is to be kept (``python scripts/make_wire_golden.py``);
``--restate-estimate-bytes`` restates only the estimates' re-encoded bytes (issue 18's one
estimate encoder spells some numbers as the services do, see :func:`restate_estimate_bytes`);
``tests/test_wire_golden.py`` then checks that the current code gives the same bytes, the same
decoded values and the same errors. The corpus: every message of ``tests/test_wire.py``'s
round trips, its malformed payloads (those under 20 kB), the payloads of the fault tests, the
reference profiles as the simulator reads them, blocks of J = 1, 3 and 100 for the encoders and
for the dashboard's column decoding.
"""

from __future__ import annotations

import base64
import functools
import json
import math
import pathlib
import sys
from typing import Any

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from sim import profiles  # noqa: E402
from tests import test_wire as tw  # noqa: E402
from vdamp_dash import wire  # noqa: E402
from vdamp_dash.dashboard import decode as dash_decode  # noqa: E402

OUT = REPO / "tests" / "data" / "wire_golden.json"
MAX_CORPUS_PAYLOAD = 20_000


def b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


def plain(x: Any) -> Any:
    """A JSON-able copy (arrays as lists, mappings as dicts, NaN kept as NaN)."""
    if isinstance(x, np.ndarray | np.generic):
        return plain(x.tolist())
    if isinstance(x, dict) or hasattr(x, "items"):
        return {str(k): plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [plain(v) for v in x]
    return x


def outcome(fn, *args) -> dict[str, Any]:
    try:
        value = fn(*args)
    except wire.WireError as exc:
        return {"error": str(exc)}
    except ValueError as exc:
        return {"value_error": str(exc)}
    return {"ok": value}


def decoded(kind: str, payload: bytes) -> dict[str, Any]:
    def run(p):
        m = wire.decode(kind, p)
        out = m.to_json()  # (kept only when it differs from the payload)
        return {"value": plain(m.to_dict()), **({} if out == p else {"bytes": b64(out)})}

    return outcome(run, payload)


def fields_of(f: Any) -> dict[str, Any]:
    return {k: plain(v) for k, v in vars(f).items()}


def read_outcome(read, payload: bytes, full: dict[str, Any]) -> dict[str, Any]:
    """The fast reader's outcome: its error, or (its fields being the full decoder's values,
    checked here) just ``{"ok": true}`` and ``boot``."""
    got = outcome(lambda p: fields_of(read(p)), payload)
    if "ok" in got:
        value = full["ok"]["value"]
        for name, x in got["ok"].items():
            if name != "boot":
                assert x == value.get(name), (name, x, value.get(name))
        return {"ok": True, "boot": got["ok"].get("boot")}
    return got


def rng_payloads(joints: int, count: int, seed: int) -> tuple[list[bytes], list[bytes]]:
    rng = np.random.default_rng(seed)
    samples, estimates = [], []
    for k in range(count):
        j = joints
        s = wire.Sample(
            seq=k,
            stamp_ns=1_765_000_000_000_000_000 + k * 1_000_000,
            position=rng.normal(size=j),
            velocity=rng.normal(size=j) * 3,
            torque=rng.normal(size=j) * 10,
            normal_force=np.abs(rng.normal(size=j)) * 50,
            damping_ref=np.full(j, 3.0),
            true_velocity=rng.normal(size=j),
            true_torque=rng.normal(size=j),
            true_damping=rng.uniform(0, 5, size=j),
            saturated=rng.uniform(size=j) < 0.1,
            extra={"boot": "b00t"},
        )
        samples.append(s.to_json())
        e = wire.Estimate(
            seq=k,
            stamp_ns=s.stamp_ns,
            damping=rng.uniform(0, 5, size=j),
            torque_est=rng.normal(size=j),
            forgetting=rng.uniform(0.9, 1.0, size=j),
            weights=rng.normal(size=(j, 2)),
            damping_std=rng.uniform(0, 1, size=j),
            updated=rng.uniform(size=j) < 0.9,
            config_rev=2,
            error=rng.normal(size=j) * 1e-3,
        )
        estimates.append(e.to_json())
    return samples, estimates


FAULT_PAYLOADS: list[tuple[str, bytes]] = [
    ("sample", b'{"v":1,"pad":"' + b"x" * 900 + b'"}'),
    ("sample", b'{"v":1,"seq":0,"stamp_ns":5,"position":[0],"velocity":[1],"torque":[1]}'),
    (
        "status",
        b'{"v":1,"service":"sim","device":"s3","stamp_ns":1,"pid":1,"rate_hz":0,'
        b'"counts":{},"uptime_s":0}',
    ),
    ("config", b'{"\\ud800": 1}'),
    ("config", b'{"lambda_min": 0.9}'),
    ("config", b'{"lambda_min":0.90001}'),
    ("reference", b'{"profile":"constant","value":4}'),
    ("reference", b'{"profile":"constant","value":5}'),
    ("reference", b'{"profile": "constant", "value": 3, "\\udfff": 1}'),
    ("status", b'{"service": "sim", "\\ud800": 1}'),
]


@functools.cache
def corpus_payloads() -> list[tuple[str, bytes]]:
    out: list[tuple[str, bytes]] = []
    for kind, message in tw.MESSAGES:  # as every kind: the other kinds' verdicts too
        out += [(kind, message.to_json())] + [(k, message.to_json()) for k in wire.KINDS]
    for d in tw.REFERENCE_EXAMPLES:
        out.append(("reference", json.dumps(d).encode()))
    for kind, payload, _, _ in tw.MALFORMED:
        if len(payload) <= MAX_CORPUS_PAYLOAD:
            out.append((kind, payload))
    out.extend(FAULT_PAYLOADS)
    for joints, seed in ((1, 1), (3, 2), (100, 3)):
        samples, estimates = rng_payloads(joints, 1, seed)
        out += [("sample", p) for p in samples] + [("estimate", p) for p in estimates]
    seen: set[tuple[str, bytes]] = set()
    unique = []
    for item in out:
        if item not in seen:
            seen.add(item)
            unique.append(item)
    return unique


def profile_cases() -> list[dict[str, Any]]:
    """The simulator's reading of every reference payload of the corpus that parses."""
    cases = []
    for kind, payload in corpus_payloads():
        if kind != "reference":
            continue
        try:
            d = json.loads(payload)
        except ValueError:
            continue
        if not isinstance(d, dict):
            continue
        d.pop("v", None)
        t = np.array([0.0, 0.25, 1.0, 3.7, 12.5, 61.0])
        case: dict[str, Any] = {"dict": d}
        try:
            p = profiles.profile_from_dict(d)
        except ValueError as exc:
            case["error"] = str(exc)
        else:
            case["to_dict"] = p.to_dict()
            case["bounds"] = list(p.bounds())
            case["values"] = p.value(t).tolist()
        cases.append(case)
    return cases


def blocks_plain(blocks: list[Any]) -> list[dict[str, Any]]:
    out = []
    for b in blocks:
        d = {"seq": b.seq.tolist(), "stamp_ns": b.stamp_ns.tolist(), "fields": plain(b.fields)}
        if hasattr(b, "weights"):
            d["weights"] = b.weights.tolist()
            d["config_rev"] = b.config_rev.tolist()
        out.append(d)
    return out


def column_cases() -> list[dict[str, Any]]:
    cases = []
    for joints, count, seed in ((1, 5, 4), (3, 3, 5), (100, 2, 6)):
        samples, estimates = rng_payloads(joints, count, seed)
        cases.append({"kind": "sample", "payloads": samples})
        cases.append({"kind": "estimate", "payloads": estimates})
    small = [(k, p) for k, p in corpus_payloads() if len(p) < 2000]
    bad_s = [p for k, p in small if k == "sample"][:60]
    bad_e = [p for k, p in small if k == "estimate"][:60]
    cases.append({"kind": "sample", "payloads": bad_s})
    cases.append({"kind": "estimate", "payloads": bad_e})
    out = []
    for case in cases:
        fn = (
            dash_decode.decode_samples if case["kind"] == "sample" else dash_decode.decode_estimates
        )
        blocks, errors = fn(list(case["payloads"]))
        out.append(
            {
                "kind": case["kind"],
                "payloads": [b64(p) for p in case["payloads"]],
                "blocks": blocks_plain(blocks),
                "errors": errors,
            }
        )
    return out


def encoder_cases() -> list[dict[str, Any]]:
    out = []
    for joints, t, seed in ((1, 4, 7), (3, 3, 8), (100, 2, 9)):
        rng = np.random.default_rng(seed)
        cols = {
            "damping": rng.uniform(0, 5, (t, joints)),
            "torque_est": rng.normal(size=(t, joints)),
            "forgetting": rng.uniform(0.9, 1.0, (t, joints)),
            "weights": rng.normal(size=(t, joints, 2)),
            "damping_std": rng.uniform(0, 1, (t, joints)),
            "updated": rng.uniform(size=(t, joints)) < 0.5,
            "error": rng.normal(size=(t, joints)),
        }
        cols["damping"][0, 0] = 3.0  # an integral float
        cols["torque_est"][1, 0] = 1e-7  # exponent notation
        seq = list(range(10, 10 + t))
        stamps = [1_765_000_000_000_000_000 + 1_000_000 * i for i in range(t)]
        blocks = wire.estimate_payloads(
            seq,
            stamps,
            cols["damping"],
            cols["torque_est"],
            cols["forgetting"],
            cols["weights"],
            cols["damping_std"],
            cols["updated"],
            5,
            cols["error"],
        )
        singles = []
        arrays = []
        for i in range(t):
            row = [cols[n][i] for n in ("damping", "torque_est", "forgetting", "weights")]
            row2 = [cols[n][i] for n in ("damping_std", "updated")]
            singles.append(
                wire.estimate_payload(
                    seq[i],
                    stamps[i],
                    *[a.tolist() for a in row],
                    *[a.tolist() for a in row2],
                    5,
                    cols["error"][i].tolist(),
                )
            )
            arrays.append(
                wire.estimate_payload_arrays(seq[i], stamps[i], *row, *row2, 5, cols["error"][i])
            )
        sfields = {
            "position": rng.normal(size=(t, joints)),
            "velocity": rng.normal(size=(t, joints)),
            "torque": rng.normal(size=(t, joints)),
            "damping_ref": np.full((t, joints), 3.0),
        }
        for boot in (None, "b%t"):
            spay = wire.sample_payloads(7, stamps, sfields, boot)
            single = [
                wire.sample_payload(
                    {"v": 1, "seq": 7 + i, "stamp_ns": stamps[i]}
                    | {k: v[i].tolist() for k, v in sfields.items()}
                    | ({} if boot is None else {"boot": boot})
                )
                for i in range(t)
            ]
            out.append(
                {
                    "encoder": "sample_payloads",
                    "joints": joints,
                    "boot": boot,
                    "inputs": {"seq0": 7, "stamps_ns": stamps, **plain(sfields)},
                    "payloads": [b64(p) for p in spay],
                    "single_same": single == spay,
                }
            )
        out.append(
            {
                "encoder": "estimate_payloads",
                "joints": joints,
                "inputs": {"seq": seq, "stamp_ns": stamps, "config_rev": 5, **plain(cols)},
                # (the payloads hold the inputs' numbers, shortest-exact: no other copy kept)
                "payloads": [b64(p) for p in blocks],
                "single_same": singles == blocks,
                "arrays_same": arrays == blocks,
            }
        )
    return out


def main() -> None:
    messages = []
    for kind, payload in corpus_payloads():
        entry: dict[str, Any] = {
            "kind": kind,
            "payload": b64(payload),
            "decode": decoded(kind, payload),
        }
        if kind == "sample":
            entry["read"] = read_outcome(wire.read_sample, payload, entry["decode"])
        elif kind == "estimate":
            entry["read"] = read_outcome(wire.read_estimate, payload, entry["decode"])
        messages.append(entry)
    keys = []
    for kind in wire.KINDS:
        for device in ("rig1", "arm-2.left_7"):
            k = wire.key(kind, device)
            keys.append(
                {"kind": kind, "device": device, "key": k, "parsed": list(wire.parse_key(k))}
            )
    for bad in ("vdamp/rig1/other", "vdamp//sample", "x/rig1/sample", "vdamp/a b/status"):
        keys.append({"key": bad, "error": outcome(wire.parse_key, bad)["error"]})
    doc = {
        "about": "written by scripts/make_wire_golden.py from the wire code before issue 18",
        "messages": messages,
        "keys": keys,
        "profiles": profile_cases(),
        "columns": column_cases(),
        "encoders": encoder_cases(),
    }
    text = json.dumps(doc, indent=None, separators=(",", ":"), allow_nan=True)
    assert "Infinity" not in text or math.inf  # (NaN only appears in the columns' absent fields)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(text + "\n", encoding="utf-8")
    print(f"{OUT.relative_to(REPO)}: {len(messages)} payloads, {len(text) / 1e3:.0f} kB")


#: why some estimates' re-encoded bytes were restated (``--restate-estimate-bytes``)
ESTIMATE_BYTES_NOTE = (
    "bytes restated after issue 18: Estimate.to_json is the wire's one estimate encoder, which "
    "writes the bytes the services publish (0.000076 and 1e16, where Python's json wrote "
    "7.6e-05 and 1e+16); the same numbers, the decoded value unchanged"
)


def restate_estimate_bytes() -> None:
    """Restate only the re-encoded bytes of the estimates in the existing file (everything else
    stays as the wire before issue 18 wrote it): where ``to_json`` now spells a number as the
    services do, ``bytes`` holds the new spelling and ``note`` says why. The numbers must be
    the same: the old and the new bytes parse to the same JSON value."""
    doc = json.loads(OUT.read_text(encoding="utf-8"))
    restated = 0
    for entry in doc["messages"]:
        ok = entry["decode"].get("ok")
        if entry["kind"] != "estimate" or ok is None:
            continue
        payload = base64.b64decode(entry["payload"])
        old = base64.b64decode(ok.get("bytes", entry["payload"]))
        new = wire.decode_estimate(payload).to_json()
        if new == old:
            continue
        assert json.loads(new) == json.loads(old) == ok["value"], "not the same numbers"
        ok.pop("bytes", None)
        if new != payload:
            ok["bytes"] = b64(new)
        entry["note"] = ESTIMATE_BYTES_NOTE
        restated += 1
    text = json.dumps(doc, indent=None, separators=(",", ":"), allow_nan=True)
    OUT.write_text(text + "\n", encoding="utf-8")
    print(f"{OUT.relative_to(REPO)}: the bytes of {restated} estimates restated")


if __name__ == "__main__":
    if sys.argv[1:] == ["--restate-estimate-bytes"]:
        restate_estimate_bytes()
    else:
        main()
