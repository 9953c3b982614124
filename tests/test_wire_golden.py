"""The wire gives the bytes, values and errors it gave before issue 18's rework.

``tests/data/wire_golden.json`` was written by ``scripts/make_wire_golden.py`` from the old
wire module (payloads of every kind and profile, the malformed payloads of ``test_wire.py``
and of the fault tests, blocks for the encoders and the dashboard's column decoding).
"""

from __future__ import annotations

import base64
import json
import math
import pathlib
from typing import Any

import numpy as np
import pytest

from sim import profiles
from vdamp_dash import wire
from vdamp_dash.dashboard import decode as dash_decode

GOLDEN = json.loads(
    (pathlib.Path(__file__).parent / "data" / "wire_golden.json").read_text(encoding="utf-8")
)


def unb64(text: str) -> bytes:
    return base64.b64decode(text)


def plain(x: Any) -> Any:
    if isinstance(x, np.ndarray | np.generic):
        return plain(x.tolist())
    if isinstance(x, dict) or hasattr(x, "items"):
        return {str(k): plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [plain(v) for v in x]
    return x


def same(a: Any, b: Any) -> bool:
    """Equal, with NaN equal to NaN and the types of numbers kept (1 is not 1.0)."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if type(a) is not type(b):
        return False
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


MESSAGES = GOLDEN["messages"]


@pytest.mark.parametrize("i", range(len(MESSAGES)), ids=lambda i: f"{MESSAGES[i]['kind']}-{i}")
def test_decode_gives_the_old_value_or_error(i):
    entry = MESSAGES[i]
    payload = unb64(entry["payload"])
    expected = entry["decode"]
    try:
        m = wire.decode(entry["kind"], payload)
    except wire.WireError as exc:
        assert "error" in expected, f"now rejected: {exc}"
        assert str(exc) == expected["error"]
        with pytest.raises(wire.WireError) as info:
            getattr(wire, f"decode_{entry['kind']}")(payload)
        assert str(info.value) == expected["error"]
        return
    assert "ok" in expected, f"now accepted, was: {expected}"
    assert same(plain(m.to_dict()), expected["ok"]["value"])
    assert m.to_json() == unb64(expected["ok"].get("bytes", entry["payload"]))
    # the kind's own decoder, and the old way (the validators alone), give the same message
    assert getattr(wire, f"decode_{entry['kind']}")(payload) == m
    assert wire.MESSAGE_TYPES[entry["kind"]].from_dict(wire.parse_payload(payload)) == m


@pytest.mark.parametrize("i", [i for i, m in enumerate(MESSAGES) if "read" in m])
def test_fast_readers_give_the_old_fields_or_error(i):
    entry = MESSAGES[i]
    read = wire.read_sample if entry["kind"] == "sample" else wire.read_estimate
    try:
        fields = read(unb64(entry["payload"]))
    except wire.WireError as exc:
        assert str(exc) == entry["read"]["error"]
        return
    assert entry["read"]["ok"]
    value = entry["decode"]["ok"]["value"]
    for name, x in vars(fields).items():
        if name == "boot":
            assert x == entry["read"]["boot"]
        else:
            assert same(plain(x), value.get(name)), name


def test_keys():
    for k in GOLDEN["keys"]:
        if "error" in k:
            with pytest.raises(wire.WireError) as info:
                wire.parse_key(k["key"])
            assert str(info.value) == k["error"]
        else:
            assert wire.key(k["kind"], k["device"]) == k["key"]
            assert list(wire.parse_key(k["key"])) == k["parsed"]


@pytest.mark.parametrize("case", GOLDEN["profiles"], ids=lambda c: str(c["dict"])[:60])
def test_profiles_as_the_simulator_reads_them(case):
    t = np.array([0.0, 0.25, 1.0, 3.7, 12.5, 61.0])
    try:
        p = profiles.profile_from_dict(case["dict"])
    except ValueError as exc:
        field = str(exc).split(":")[0]
        if "error" not in case:  # the simulator takes the wire's rules now: the wire refused it
            with pytest.raises(wire.WireError) as info:
                wire.Reference.from_dict(case["dict"])
            assert str(info.value).split(":")[0] == field, (str(exc), str(info.value))
            return
        # the same field first (the wording may be the wire's now)
        assert field == case["error"].split(":")[0], (str(exc), case["error"])
        return
    assert "error" not in case, f"now accepted, was: {case['error']}"
    assert p.to_dict() == case["to_dict"]
    assert list(p.bounds()) == case["bounds"]
    assert p.value(t).tolist() == case["values"]


@pytest.mark.parametrize(
    "case", GOLDEN["columns"], ids=lambda c: f"{c['kind']}-{len(c['payloads'])}"
)
def test_dashboard_column_decoding(case):
    fn = dash_decode.decode_samples if case["kind"] == "sample" else dash_decode.decode_estimates
    blocks, errors = fn([unb64(p) for p in case["payloads"]])
    assert errors == case["errors"]
    assert len(blocks) == len(case["blocks"])
    for got, want in zip(blocks, case["blocks"], strict=True):
        assert got.seq.tolist() == want["seq"] and got.stamp_ns.tolist() == want["stamp_ns"]
        assert same(plain(got.fields), want["fields"])
        if "weights" in want:
            assert got.weights.tolist() == want["weights"]
            assert got.config_rev.tolist() == want["config_rev"]


@pytest.mark.parametrize("case", GOLDEN["encoders"], ids=lambda c: f"{c['encoder']}-{c['joints']}")
def test_block_encoders_give_the_old_bytes(case):
    inputs = case["inputs"]
    expected = [unb64(p) for p in case["payloads"]]
    if case["encoder"] == "sample_payloads":
        names = [n for n in inputs if n not in ("seq0", "stamps_ns")]
        fields = {n: np.array(inputs[n]) for n in names}
        got = wire.sample_payloads(inputs["seq0"], inputs["stamps_ns"], fields, case["boot"])
        assert got == expected
        for i, payload in enumerate(expected):
            d = {"v": 1, "seq": inputs["seq0"] + i, "stamp_ns": inputs["stamps_ns"][i]}
            d |= {n: inputs[n][i] for n in names}
            if case["boot"] is not None:
                d["boot"] = case["boot"]
            assert wire.sample_payload(d) == payload
        return
    cols = ("damping", "torque_est", "forgetting", "weights", "damping_std", "updated")
    arrays = {n: np.array(inputs[n]) for n in (*cols, "error")}
    got = wire.estimate_payloads(
        inputs["seq"], inputs["stamp_ns"], *[arrays[n] for n in cols], 5, arrays["error"]
    )
    assert got == expected
    for i, payload in enumerate(expected):
        head = (inputs["seq"][i], inputs["stamp_ns"][i])
        row = [arrays[n][i] for n in cols]
        assert wire.estimate_payload(*head, *[a.tolist() for a in row], 5, inputs["error"][i]) == (
            payload
        )
        assert wire.estimate_payload_arrays(*head, *row, 5, arrays["error"][i]) == payload


# --------------------------------------------------------------------------------------------
# The shipped JSON Schemas: their bounds are the Structs' and the tables'
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", wire.KINDS)
def test_the_shipped_schemas_are_what_the_definitions_generate(kind):
    assert wire.schema_bytes(kind) == wire.schemas.generate(kind), (
        f"vdamp_dash/schemas/{kind}.json differs from the definitions: "
        "run python scripts/write_wire_schemas.py"
    )


def test_a_wrong_bound_in_a_template_is_overwritten():
    sample = json.loads(wire.schema_bytes("sample"))
    sample["properties"]["velocity"]["items"]["maximum"] = 5.0
    sample["properties"]["position"]["maxItems"] = 3
    filled = wire.schemas.fill("sample", sample)
    assert filled["properties"]["velocity"]["items"]["maximum"] == wire.LIMIT_MOTION
    assert filled["properties"]["position"]["maxItems"] == wire.MAX_JOINTS
    config = json.loads(wire.schema_bytes("config"))
    config["properties"]["lambda_min"]["minimum"] = 0.5  # (the bound is an exclusive 0)
    filled = wire.schemas.fill("config", config)["properties"]["lambda_min"]
    assert "minimum" not in filled and filled["exclusiveMinimum"] == 0
    reference = json.loads(wire.schema_bytes("reference"))
    reference["oneOf"][1]["properties"]["f1"]["maximum"] = 1
    filled = wire.schemas.fill("reference", reference)
    assert filled["oneOf"][1]["properties"]["f1"]["maximum"] == wire.LIMIT_FREQUENCY


EDGES = [
    ("sample", b'{"seq":1,"stamp_ns":2,"position":[1],"velocity":[2],"torque":[3],"position":[5]}'),
    ("sample", b'{"v":1.0,"seq":1,"stamp_ns":2,"position":[1],"velocity":[2],"torque":[3]}'),
    ("config", b'{"v":1.0,"order":2}'),
    ("config", b'{"order":2,"order":3}'),
    ("reference", b'{"profile":"constant","value":1,"value":2}'),
    ("reference", b'{"profile":"constant","profile":"sine","mean":1,"amplitude":0,"frequency":1}'),
    ("config", b'{"order":2, "w0": 1e999}'),
    ("reference", b'{"profile":"constant","value":1e400}'),
    ("config", b'{"p0": 123456789012345678901234567890}'),
    ("config", b'{"variant": "paper", "reset": true, "lambda_c": 1}'),
    ("reference", b'{"profile":"steps","values":[1, 2.5, 0],"period":3,"joint":2}'),
    ("reference", b'{"profile":["x"]}'),
    ("reference", b'{"profile":{}}'),
    ("reference", b'{"profile":null}'),
    ("reference", b'{"profile":"sine","mean":3,"amplitude":2,"frequency":0}'),
    ("config", b'{"variant":["paper"]}'),
    ("status", b'{"service":"sim","params":' + b"[" * 5000 + b"]" * 5000 + b"}"),
    ("config", b'{"order":' + b"[" * 5000 + b"]" * 5000 + b"}"),
    (
        "status",
        b'{"service":"sim","device":"rig1","stamp_ns":1,"pid":2,"rate_hz":3,'
        b'"counts":{"a":1},"uptime_s":4,"params":{"a":{"b":{"c":{"d":{"e":{"f":{"g":{}}}}}}}}}',
    ),
    (
        "status",
        b'{"service":"sim","device":"a b","stamp_ns":1,"pid":2,"rate_hz":3,'
        b'"counts":{},"uptime_s":4}',
    ),
    (
        "status",
        b'{"service":"sim","device":"rig1","stamp_ns":1,"pid":2,"rate_hz":3,'
        b'"counts":{"":1},"uptime_s":4,"host":"x"}',
    ),
    (
        "status",
        b'{"service":"sim","device":"rig1","stamp_ns":1,"pid":2,"rate_hz":3,'
        b'"counts":{"a":1},"uptime_s":4,"last_error":null,"latency_ms":{"p99":2}}',
    ),
]


@pytest.mark.parametrize(("kind", "payload"), EDGES)
def test_the_struct_path_agrees_with_the_validators_on_edge_cases(kind, payload):
    """Duplicate keys, a float version, non-finite and huge numbers: the Struct path gives what
    the validators alone give (the old path)."""

    def outcome(decoder):
        try:
            return decoder(payload).to_json()
        except wire.WireError as exc:
            return f"error {exc}"

    old = outcome(lambda p: wire.MESSAGE_TYPES[kind].from_dict(wire.parse_payload(p)))
    assert outcome(lambda p: wire.decode(kind, p)) == old
