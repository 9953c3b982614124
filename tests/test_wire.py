"""Tests of the wire contract: round trips, JSON Schemas in sync, malformed payloads rejected."""

from __future__ import annotations

import doctest
import json
import pathlib
import re
from typing import Any

import jsonschema
import numpy as np
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vdamp_dash import wire
from vdamp_dash.wire import (
    Config,
    Estimate,
    Reference,
    Sample,
    Status,
    WireError,
)

REPO = pathlib.Path(__file__).resolve().parents[1]
VALIDATORS = {kind: jsonschema.Draft202012Validator(wire.load_schema(kind)) for kind in wire.KINDS}
STAMP = 1_765_000_000_123_456_789


def schema_errors(kind: str, payload: bytes | dict[str, Any]) -> list[str]:
    """Errors of ``payload`` against the shipped schema (parsed leniently: NaN allowed)."""
    obj = json.loads(payload) if isinstance(payload, bytes) else payload
    return [e.message for e in VALIDATORS[kind].iter_errors(obj)]


# --------------------------------------------------------------------------------------------
# Key expressions
# --------------------------------------------------------------------------------------------


def test_keys_of_a_device():
    assert wire.sample_key("rig1") == "vdamp/rig1/sample"
    assert wire.estimate_key("rig1") == "vdamp/rig1/estimate"
    assert wire.reference_key("rig1") == "vdamp/rig1/reference"
    assert wire.config_key("rig1") == "vdamp/rig1/estimator/config"
    assert wire.status_key("rig1") == "vdamp/rig1/status"
    for kind in wire.KINDS:
        k = wire.key(kind, "arm-2.left_7")
        assert wire.parse_key(k) == ("arm-2.left_7", kind)
        assert wire.device_of(k) == "arm-2.left_7"
        assert wire.kind_of(k) == kind
        assert wire.kind_of(zenoh.KeyExpr(k)) == kind


def test_wildcards_match_the_keys():
    assert wire.ALL == "vdamp/**"
    wildcards = {
        "sample": wire.ALL_SAMPLES,
        "estimate": wire.ALL_ESTIMATES,
        "reference": wire.ALL_REFERENCES,
        "config": wire.ALL_CONFIGS,
        "status": wire.ALL_STATUS,
    }
    assert wire.ALL_SAMPLES == "vdamp/*/sample"
    for kind, wildcard in wildcards.items():
        concrete = zenoh.KeyExpr(wire.key(kind, "d1"))
        assert zenoh.KeyExpr(wildcard).intersects(concrete)
        assert zenoh.KeyExpr(wire.ALL).includes(concrete)
        for other, other_wildcard in wildcards.items():
            if other != kind:
                assert not zenoh.KeyExpr(other_wildcard).intersects(concrete)


@pytest.mark.parametrize("device", ["", "a/b", "*", "**", "a b", "é", "x" * 65, "$x", None, 3])
def test_bad_device_names_are_rejected(device):
    with pytest.raises(WireError, match="^device: "):
        wire.sample_key(device)


@pytest.mark.parametrize(
    "keyexpr",
    [
        "vdamp/rig1",
        "vdamp/rig1/samples",
        "vdamp/rig1/config",
        "vdamp/*/sample",
        "vdamp/a/b/sample",
        "other/rig1/sample",
        "vdamp//sample",
    ],
)
def test_bad_key_expressions_are_rejected(keyexpr):
    with pytest.raises(WireError, match="^key: "):
        wire.parse_key(keyexpr)


def test_unknown_kind():
    with pytest.raises(WireError, match="^kind: "):
        wire.key("samples", "rig1")
    with pytest.raises(WireError, match="^kind: "):
        wire.decode("samples", b"{}")


# --------------------------------------------------------------------------------------------
# JSON Schemas
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", wire.KINDS)
def test_schemas_are_draft_2020_12_and_shipped(kind):
    schema = wire.load_schema(kind)
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    jsonschema.Draft202012Validator.check_schema(schema)
    path = REPO / "vdamp_dash" / "schemas" / f"{kind}.json"
    assert wire.schema_bytes(kind) == path.read_bytes()
    assert wire.load_schema(kind) is not wire.load_schema(kind)  # fresh copies
    assert wire.SCHEMA_NAMES[kind] == f"vdamp.v1.{kind}"


def _schema_properties(schema: dict[str, Any]) -> set[str]:
    names = set(schema.get("properties", {}))
    for branch in schema.get("oneOf", []):
        names |= _schema_properties(branch)
    return names


def test_every_field_is_documented():
    doc = (REPO / "docs" / "wire.md").read_text()
    for kind in wire.KINDS:
        for name in _schema_properties(wire.load_schema(kind)):
            assert f"`{name}`" in doc, f"{kind}.{name} is not in docs/wire.md"
    for kind in wire.KINDS:
        assert wire.key(kind, "D") in doc


def test_schema_fields_match_the_python_messages():
    # boot stays in Sample.extra (it is optional and free of meaning to the estimate) but has a type
    assert _schema_properties(wire.load_schema("sample")) == wire._SAMPLE_FIELDS | {"v", "boot"}
    assert _schema_properties(wire.load_schema("estimate")) == wire._ESTIMATE_FIELDS | {"v"}
    assert _schema_properties(wire.load_schema("status")) == wire._STATUS_FIELDS | {"v"}
    assert set(wire.load_schema("sample")["required"]) == set(wire._SAMPLE_REQUIRED)
    assert set(wire.load_schema("estimate")["required"]) == set(wire._ESTIMATE_REQUIRED)
    assert set(wire.load_schema("status")["required"]) == set(wire._STATUS_REQUIRED)
    config = wire.load_schema("config")
    assert set(config["properties"]) == set(wire.CONFIG_FIELDS) | {"v", "reset"}
    ref = wire.load_schema("reference")
    branches = {b["properties"]["profile"]["const"]: b for b in ref["oneOf"]}
    assert set(branches) == set(wire.PROFILES)
    for name, spec in wire.PROFILES.items():
        props = set(branches[name]["properties"]) - wire.messages._REFERENCE_FIELDS
        assert props == set(spec)
        required = {p for p, (_, req) in spec.items() if req}
        assert set(branches[name]["required"]) == required | {"profile"}


def test_config_fields_are_the_estimator_parameters():
    from estimator.params import FIELD_NAMES, VARIANTS

    assert set(wire.CONFIG_FIELDS) == set(FIELD_NAMES)
    assert wire.VARIANTS == VARIANTS


def test_docstring_examples():
    for module in (wire, wire.keys, wire.messages, wire.blocks):
        result = doctest.testmod(module)
        assert result.failed == 0, module.__name__
    assert doctest.testmod(wire).attempted > 0 and doctest.testmod(wire.messages).attempted > 0


# --------------------------------------------------------------------------------------------
# Round trips of examples
# --------------------------------------------------------------------------------------------


def sample_full() -> Sample:
    return Sample(
        seq=12,
        stamp_ns=STAMP,
        position=np.array([0.1, -0.2]),
        velocity=np.array([1.5, -0.25]),
        torque=np.array([-3.0, 0.5]),
        normal_force=np.array([40.0, 12.5]),
        damping_ref=np.array([2.0, 4.2]),
        true_velocity=np.array([1.49, -0.26]),
        true_torque=np.array([-3.1, 0.45]),
        true_damping=np.array([2.01, 4.19]),
        saturated=np.array([False, True]),
        extra={"temperature_c": [31.5, 30.0], "note": "bench", "nested": {"a": [1, {"b": None}]}},
    )


def sample_minimal() -> Sample:
    return Sample(seq=0, stamp_ns=0, position=[0.0], velocity=[0.0], torque=[0.0])


def estimate_full() -> Estimate:
    return Estimate(
        seq=12,
        stamp_ns=STAMP,
        damping=[2.05, 4.1],
        torque_est=[-3.02, 0.49],
        forgetting=[0.95, 1.0],
        weights=[[2.0, 0.05], [4.0, 0.1]],
        damping_std=[0.01, 0.2],
        updated=[True, False],
        config_rev=3,
        error=[0.02, -0.01],
        extra={"rls_us": 3.2},
    )


def estimate_minimal() -> Estimate:
    return Estimate(
        seq=0,
        stamp_ns=1,
        damping=[1.0],
        torque_est=[0.0],
        forgetting=[1.0],
        weights=[[1.0]],
        damping_std=[0.0],
        updated=[False],
        config_rev=0,
    )


REFERENCE_EXAMPLES = [
    {"profile": "constant", "value": 4.2},
    {"profile": "eq31", "a0": 1.0, "a1": 1.4, "f1": 0.05, "a2": 1.7, "f2": 0.1},
    {"profile": "eq31"},
    {"profile": "eq31", "a0": 2.0, "joint": 1},
    {"profile": "steps", "values": [2.0, 4.0], "period": 5.0},
    {"profile": "sine", "mean": 3.0, "amplitude": 1.0, "frequency": 0.1},
    {"profile": "ramp", "start": 1.0, "end": 5.0, "duration": 30.0, "joint": 0},
]


def status_full() -> Status:
    return Status(
        service="estimator",
        device="rig1",
        stamp_ns=STAMP,
        pid=4242,
        rate_hz=1000.0,
        counts={"received": 10, "published": 9, "dropped": 0, "rejected": 1, "missing": 0},
        uptime_s=12.5,
        latency_ms={"p50": 0.2, "p99": 1.1, "max": 3.0},
        params={"order": 2, "lambda_min": 0.95, "variant": "robust"},
        last_error="velocity[0]: must be finite, got nan",
        extra={"host": "bench-pc"},
    )


def status_minimal() -> Status:
    return Status("sim", "rig1", 0, 1, 0.0, {}, 0.0)


MESSAGES: list[tuple[str, Any]] = [
    ("sample", sample_full()),
    ("sample", sample_minimal()),
    ("estimate", estimate_full()),
    ("estimate", estimate_minimal()),
    *[("reference", Reference.from_dict(d)) for d in REFERENCE_EXAMPLES],
    ("config", Config()),
    ("config", Config(reset=True)),
    ("config", Config({"order": 3, "lambda_min": 0.9, "variant": "paper", "rho": 1000})),
    ("status", status_full()),
    ("status", status_minimal()),
]


@pytest.mark.parametrize(("kind", "message"), MESSAGES)
def test_round_trip(kind, message):
    payload = message.to_json()
    assert isinstance(payload, bytes)
    assert wire.encode(message) == payload
    assert wire.decode(kind, payload) == message
    assert getattr(wire, f"decode_{kind}")(payload) == message
    device, got_kind, decoded = wire.decode_message(wire.key(kind, "rig1"), payload)
    assert (device, got_kind, decoded) == ("rig1", kind, message)
    # compact, versioned, valid against the shipped schema
    assert payload.startswith((b'{"v":1,', b'{"v":1}'))
    compact = json.dumps(json.loads(payload), separators=(",", ":"), ensure_ascii=False)
    assert payload == compact.encode()
    assert schema_errors(kind, payload) == []
    # decoders accept a payload without "v"
    obj = json.loads(payload)
    del obj["v"]
    assert wire.decode(kind, json.dumps(obj).encode()) == message


def test_decoded_arrays_are_float64_and_read_only():
    s = wire.decode_sample(sample_full().to_json())
    for name in ("position", "velocity", "torque", "normal_force", "damping_ref"):
        arr = getattr(s, name)
        assert arr.dtype == np.float64 and arr.shape == (2,)
        with pytest.raises(ValueError):
            arr[0] = 1.0
    assert s.saturated.dtype == np.bool_
    assert s.joints == 2
    e = wire.decode_estimate(estimate_full().to_json())
    assert e.weights.shape == (2, 2) and e.weights.dtype == np.float64
    assert e.updated.tolist() == [True, False]
    assert (e.joints, e.order) == (2, 2)


def test_constructors_copy_numpy_inputs():
    pos = np.array([1.0, 2.0])
    s = Sample(seq=1, stamp_ns=1, position=pos, velocity=pos, torque=pos)
    pos[0] = 5.0
    assert pos.flags.writeable and s.position[0] == 1.0
    s2 = Sample(
        seq=np.int64(1),
        stamp_ns=np.uint64(1),
        position=np.array([1, 2], dtype=np.int32),
        velocity=np.array([1.0, 2.0], dtype=np.float32),
        torque=[np.float64(1.0), np.float32(2.0)],
    )
    assert type(s2.seq) is int and s2.position.dtype == np.float64
    assert wire.decode_sample(s2.to_json()) == s2


def test_unknown_fields_are_carried_through():
    payload = (
        b'{"v":1,"seq":3,"stamp_ns":5,"position":[1],"velocity":[2],"torque":[3],'
        b'"motor_temp":[40.5],"tags":{"a":[1,2]}}'
    )
    s = wire.decode_sample(payload)
    assert dict(s.extra) == {"motor_temp": [40.5], "tags": {"a": [1, 2]}}
    assert json.loads(s.to_json()) == json.loads(payload)


def test_reference_profile_dict_is_the_simulators():
    for d in REFERENCE_EXAMPLES:
        ref = Reference.from_dict(d)
        assert ref.joint == d.get("joint")
        expected = {k: v for k, v in d.items() if k != "joint"}
        assert ref.profile_dict() == expected
        assert ref.to_dict() == {"v": 1, **d}


def test_joints_argument():
    payload = sample_full().to_json()
    assert wire.decode_sample(payload, joints=2).joints == 2
    with pytest.raises(WireError, match=r"^position: expected 3 joints, got 2"):
        wire.decode_sample(payload, joints=3)
    with pytest.raises(WireError, match=r"^damping: expected 1 joints, got 2"):
        wire.decode_estimate(estimate_full().to_json(), joints=1)


def test_payload_types():
    payload = sample_minimal().to_json()
    expected = sample_minimal()
    assert wire.decode_sample(bytearray(payload)) == expected
    assert wire.decode_sample(memoryview(payload)) == expected
    assert wire.decode_sample(payload.decode()) == expected
    assert wire.decode_sample(zenoh.ZBytes(payload)) == expected
    with pytest.raises(WireError, match="^payload: must be bytes"):
        wire.decode_sample(12)


def test_status_device_must_match_its_key():
    payload = status_minimal().to_json()
    assert wire.decode_message("vdamp/rig1/status", payload)[2].device == "rig1"
    with pytest.raises(WireError, match="^device: 'rig1' does not match"):
        wire.decode_message("vdamp/rig2/status", payload)


def test_constructor_errors_name_the_field():
    with pytest.raises(ValueError, match=r"^velocity: has 1 entries but position has 2"):
        Sample(seq=1, stamp_ns=1, position=[1.0, 2.0], velocity=[1.0], torque=[1.0, 2.0])
    with pytest.raises(WireError, match=r"^position\[0\]: must be a number, got boolean"):
        Sample(seq=1, stamp_ns=1, position=np.array([True]), velocity=[1.0], torque=[1.0])
    with pytest.raises(WireError, match=r"^position: must be an array"):
        Sample(seq=1, stamp_ns=1, position=np.zeros((1, 1)), velocity=[1.0], torque=[1.0])
    with pytest.raises(WireError, match=r"^position: must be an array"):
        Sample(seq=1, stamp_ns=1, position=None, velocity=[1.0], torque=[1.0])
    with pytest.raises(WireError, match=r"^seq: "):
        Sample(seq=True, stamp_ns=1, position=[1.0], velocity=[1.0], torque=[1.0])
    with pytest.raises(WireError, match=r"^torque: is a field of the message"):
        Sample(seq=1, stamp_ns=1, position=[1.0], velocity=[1.0], torque=[1.0], extra={"torque": 1})
    with pytest.raises(WireError, match=r"^x: must be a JSON value"):
        Sample(seq=1, stamp_ns=1, position=[1.0], velocity=[1.0], torque=[1.0], extra={"x": {1}})
    with pytest.raises(WireError, match=r"^gain: not an estimator parameter"):
        Config({"gain": 1.0})
    with pytest.raises(WireError, match=r"^reset: must be a boolean"):
        Config(reset=1)
    with pytest.raises(WireError, match=r"^service: "):
        Status("", "rig1", 0, 1, 0.0, {}, 0.0)


# --------------------------------------------------------------------------------------------
# Malformed payloads: rejected by the decoder, naming the field, and by the schema when it can
# --------------------------------------------------------------------------------------------

BASE: dict[str, dict[str, Any]] = {
    "sample": {
        "v": 1,
        "seq": 7,
        "stamp_ns": STAMP,
        "position": [0.1, 0.2],
        "velocity": [1.0, -1.0],
        "torque": [2.0, -2.0],
        "normal_force": [10.0, 20.0],
        "damping_ref": [2.0, 2.0],
        "saturated": [False, False],
    },
    "estimate": estimate_full().to_dict(),
    "reference": {"profile": "sine", "mean": 3.0, "amplitude": 1.0, "frequency": 0.1},
    "config": {"v": 1, "order": 2, "lambda_min": 0.95, "reset": True},
    "status": status_full().to_dict(),
}
_MISSING = object()


def mutate(kind: str, **changes: Any) -> bytes:
    obj = json.loads(json.dumps(BASE[kind]))
    for name, value in changes.items():
        if value is _MISSING:
            obj.pop(name, None)
        else:
            obj[name] = value
    return json.dumps(obj).encode()


def raw(kind: str, name: str, text: str) -> bytes:
    """BASE[kind] with field ``name`` set to the raw JSON ``text`` (NaN, 1e999, ...)."""
    obj = dict(BASE[kind])
    obj[name] = "@@RAW@@"
    return json.dumps(obj).encode().replace(b'"@@RAW@@"', text.encode())


# (kind, payload, the field the message starts with, whether the schema can tell)
MALFORMED: list[tuple[str, bytes, str, bool]] = [
    # shared checks
    ("sample", b"\xff\xfe{}", "payload", False),
    ("sample", b'{"seq": 1,', "payload", False),
    ("sample", b"{seq: 1}", "payload", False),
    ("sample", b"", "payload", False),
    ("sample", b"[1, 2]", "payload", True),
    ("sample", b'"text"', "payload", True),
    ("status", b"null", "payload", True),
    ("sample", b" " * wire.MAX_PAYLOAD_BYTES + b"{}", "payload", False),
    ("sample", b"[" * 100_000 + b"]" * 100_000, "payload", False),
    ("sample", b"9" * 5000, "payload", False),  # more digits than Python's int parser allows
    ("sample", mutate("sample", x=json.loads("[" * 8 + "]" * 8)), "x[0][0][0][0][0][0][0]", False),
    (
        "status",
        mutate("status", params={"a": {"b": {"c": {"d": {"e": {"f": {"g": {}}}}}}}}),
        "params.a.b.c.d.e.f.g",
        False,
    ),
    ("sample", mutate("sample", boot="b" * 65), "boot", True),
    ("sample", mutate("sample", boot=1.5), "boot", True),
    ("sample", mutate("sample", boot=True), "boot", True),
    ("sample", mutate("sample", boot=10**30), "boot", True),  # integers fit in 64 bits
    ("sample", mutate("sample", boot=-(2**63) - 1), "boot", True),
    # JSON Schema counts 12.0 as an integer; the decoders want it written as one (docs/wire.md)
    ("sample", raw("sample", "seq", "12.0"), "seq", False),
    ("config", raw("config", "order", "2.0"), "order", False),
    ("sample", mutate("sample", boot=["b"]), "boot", True),
    ("sample", mutate("sample", v=2), "v", True),
    ("sample", mutate("sample", v="1"), "v", True),
    ("sample", mutate("sample", v=True), "v", True),
    ("config", mutate("config", v=0), "v", True),
    # sample
    ("sample", mutate("sample", position=_MISSING), "position", True),
    ("sample", mutate("sample", velocity=_MISSING), "velocity", True),
    ("sample", mutate("sample", torque=_MISSING), "torque", True),
    ("sample", mutate("sample", seq=_MISSING), "seq", True),
    ("sample", mutate("sample", stamp_ns=_MISSING), "stamp_ns", True),
    ("sample", mutate("sample", position=[0.1, True]), "position[1]", True),
    ("sample", mutate("sample", velocity=["1.0", 2.0]), "velocity[0]", True),
    ("sample", mutate("sample", velocity=[None, 2.0]), "velocity[0]", True),
    ("sample", mutate("sample", torque=2.0), "torque", True),
    ("sample", mutate("sample", torque={"0": 2.0}), "torque", True),
    ("sample", mutate("sample", position=[]), "position", True),
    ("sample", mutate("sample", position=[0.0] * 257, velocity=[0.0] * 257), "position", True),
    ("sample", mutate("sample", position=[[0.1], [0.2]]), "position[0]", True),
    ("sample", mutate("sample", velocity=[1.0]), "velocity", False),
    ("sample", mutate("sample", torque=[1.0, 2.0, 3.0]), "torque", False),
    ("sample", mutate("sample", normal_force=[1.0]), "normal_force", False),
    ("sample", mutate("sample", saturated=[True]), "saturated", False),
    ("sample", raw("sample", "position", "[NaN, 0.0]"), "position[0]", False),
    ("sample", raw("sample", "velocity", "[0.0, Infinity]"), "velocity[1]", True),
    ("sample", raw("sample", "torque", "[-Infinity, 0.0]"), "torque[0]", True),
    ("sample", raw("sample", "torque", "[1e999, 0.0]"), "torque[0]", True),
    ("sample", mutate("sample", position=[1.5e6, 0.0]), "position[0]", True),
    ("sample", mutate("sample", velocity=[0.0, -2e6]), "velocity[1]", True),
    ("sample", mutate("sample", torque=[10**7, 0]), "torque[0]", True),
    ("sample", mutate("sample", normal_force=[2e5, 0.0]), "normal_force[0]", True),
    ("sample", mutate("sample", damping_ref=[-0.5, 1.0]), "damping_ref[0]", True),
    ("sample", mutate("sample", damping_ref=[1.0, 100.5]), "damping_ref[1]", True),
    ("sample", mutate("sample", normal_force=None), "normal_force", True),
    ("sample", mutate("sample", saturated=[0, 1]), "saturated[0]", True),
    ("sample", mutate("sample", true_damping=[1.0, "x"]), "true_damping[1]", True),
    ("sample", mutate("sample", seq=-1), "seq", True),
    ("sample", mutate("sample", seq=1.5), "seq", True),
    ("sample", mutate("sample", seq=7.0), "seq", False),  # JSON Schema's integer allows 7.0
    ("sample", mutate("sample", seq="7"), "seq", True),
    ("sample", mutate("sample", seq=True), "seq", True),
    ("sample", mutate("sample", seq=2**63), "seq", True),
    ("sample", mutate("sample", stamp_ns=1.765e18), "stamp_ns", False),
    ("sample", mutate("sample", stamp_ns="now"), "stamp_ns", True),
    ("sample", mutate("sample", stamp_ns=None), "stamp_ns", True),
    ("sample", mutate("sample", stamp_ns=-5), "stamp_ns", True),
    ("sample", raw("sample", "note", "NaN"), "note", False),
    ("sample", raw("sample", "note", '"\\ud800"'), "note", False),
    ("status", raw("status", "last_error", '"bad \\udc00"'), "last_error", False),
    ("status", raw("status", "service", '"\\ud800x"'), "service", False),
    # estimate
    ("estimate", mutate("estimate", config_rev=_MISSING), "config_rev", True),
    ("estimate", mutate("estimate", damping_std=_MISSING), "damping_std", True),
    ("estimate", mutate("estimate", config_rev=-1), "config_rev", True),
    ("estimate", mutate("estimate", forgetting=[0.0, 1.0]), "forgetting[0]", True),
    ("estimate", mutate("estimate", forgetting=[0.9, 1.01]), "forgetting[1]", True),
    ("estimate", mutate("estimate", damping_std=[-1.0, 0.0]), "damping_std[0]", True),
    ("estimate", mutate("estimate", damping=[1e13, 0.0]), "damping[0]", True),
    ("estimate", raw("estimate", "torque_est", "[0.0, NaN]"), "torque_est[1]", False),
    ("estimate", mutate("estimate", updated=["yes", True]), "updated[0]", True),
    ("estimate", mutate("estimate", updated=[True]), "updated", False),
    ("estimate", mutate("estimate", error=[0.1]), "error", False),
    ("estimate", mutate("estimate", weights=[1.0, 2.0]), "weights[0]", True),
    ("estimate", mutate("estimate", weights=[[1.0, 2.0], [1.0]]), "weights[1]", False),
    ("estimate", mutate("estimate", weights=[[1.0] * 9, [1.0] * 9]), "weights[0]", True),
    ("estimate", mutate("estimate", weights=[[1.0, 2.0]]), "weights", False),
    ("estimate", mutate("estimate", weights=[[1.0, False], [1.0, 2.0]]), "weights[0][1]", True),
    # reference
    ("reference", mutate("reference", profile="square"), "profile", True),
    ("reference", mutate("reference", profile=_MISSING), "profile", True),
    ("reference", mutate("reference", mean=_MISSING), "mean", True),
    ("reference", mutate("reference", gain=2.0), "gain", True),
    ("reference", mutate("reference", value=2.0), "value", True),
    ("reference", mutate("reference", mean=101.0), "mean", True),
    ("reference", mutate("reference", mean=-1.0), "mean", True),
    ("reference", mutate("reference", mean=True), "mean", True),
    ("reference", mutate("reference", mean="3"), "mean", True),
    ("reference", raw("reference", "mean", "NaN"), "mean", False),
    ("reference", mutate("reference", frequency=-0.1), "frequency", True),
    ("reference", mutate("reference", frequency=1e4), "frequency", True),
    ("reference", mutate("reference", mean=1.0, amplitude=2.0), "amplitude", False),
    ("reference", mutate("reference", mean=99.0, amplitude=-2.0), "amplitude", False),
    ("reference", mutate("reference", joint=-1), "joint", True),
    ("reference", mutate("reference", joint=0.5), "joint", True),
    ("reference", mutate("reference", joint=None), "joint", True),
    ("reference", mutate("reference", joint=256), "joint", True),
    ("reference", b'{"profile": "constant"}', "value", True),
    ("reference", b'{"profile": "constant", "value": 100.5}', "value", True),
    ("reference", b'{"profile": "steps", "values": [], "period": 1}', "values", True),
    ("reference", b'{"profile": "steps", "values": [1, 200], "period": 1}', "values[1]", True),
    ("reference", b'{"profile": "steps", "values": 3, "period": 1}', "values", True),
    ("reference", b'{"profile": "steps", "values": [1], "period": 0}', "period", True),
    ("reference", b'{"profile": "ramp", "start": 1, "end": 5}', "duration", True),
    ("reference", b'{"profile": "ramp", "start": 1, "end": 5, "duration": -1}', "duration", True),
    ("reference", b'{"profile": "eq31", "a0": 99.0}', "a0, a1, a2", False),
    ("reference", b'{"profile": "eq31", "a1": -2.0}', "a0, a1, a2", False),
    ("reference", b'{"profile": "eq31", "a1": -200.0, "a0": 100}', "a1", True),
    ("reference", b'{"profile": "eq31", "value": 1.0}', "value", True),
    # config
    ("config", mutate("config", gain=1.0), "gain", True),
    ("config", mutate("config", order=0), "order", True),
    ("config", mutate("config", order=9), "order", True),
    ("config", mutate("config", order=2.5), "order", True),
    ("config", mutate("config", order=True), "order", True),
    ("config", mutate("config", lambda_min=0.0), "lambda_min", True),
    ("config", mutate("config", lambda_c=1.5), "lambda_c", True),
    ("config", mutate("config", rho=-1.0), "rho", True),
    ("config", mutate("config", rho="big"), "rho", True),
    ("config", mutate("config", delta=0.02), "delta", True),
    ("config", mutate("config", p0=0.0), "p0", True),
    ("config", mutate("config", sigma0=-1.0), "sigma0", True),
    ("config", mutate("config", p0=1e308), "p0", True),
    ("config", mutate("config", w0=1e7), "w0", True),
    ("config", mutate("config", sigma0=1e13), "sigma0", True),
    ("config", mutate("config", variant="fast"), "variant", True),
    ("config", mutate("config", variant=1), "variant", True),
    ("config", mutate("config", v_hold=-0.1), "v_hold", True),
    ("config", mutate("config", p_max=0), "p_max", True),
    ("config", mutate("config", outlier=-1), "outlier", True),
    ("config", mutate("config", v_max=0), "v_max", True),
    ("config", mutate("config", tau_max=-5), "tau_max", True),
    ("config", raw("config", "w0", "1e999"), "w0", False),
    ("config", raw("config", "p0", "NaN"), "p0", False),
    ("config", mutate("config", reset="yes"), "reset", True),
    ("config", mutate("config", reset=None), "reset", True),
    ("config", b"[]", "payload", True),
    # status
    ("status", mutate("status", service=_MISSING), "service", True),
    ("status", mutate("status", service=""), "service", True),
    ("status", mutate("status", service=3), "service", True),
    ("status", mutate("status", device="a/b"), "device", True),
    ("status", mutate("status", counts={"received": -1}), "counts.received", True),
    ("status", mutate("status", counts={"received": 1.5}), "counts.received", True),
    ("status", mutate("status", counts={"received": False}), "counts.received", True),
    ("status", mutate("status", counts=[1, 2]), "counts", True),
    ("status", mutate("status", counts=_MISSING), "counts", True),
    ("status", mutate("status", latency_ms={"p99": -1.0}), "latency_ms.p99", True),
    ("status", mutate("status", latency_ms={"p99": "fast"}), "latency_ms.p99", True),
    ("status", mutate("status", params=[1]), "params", True),
    ("status", mutate("status", params=None), "params", True),
    ("status", mutate("status", last_error=5), "last_error", True),
    ("status", mutate("status", uptime_s=-1), "uptime_s", True),
    ("status", mutate("status", pid=-1), "pid", True),
    ("status", mutate("status", rate_hz="fast"), "rate_hz", True),
    ("status", mutate("status", stamp_ns=1.5), "stamp_ns", True),
]


@pytest.mark.parametrize(
    ("kind", "payload", "field", "schema_can_tell"),
    MALFORMED,
    ids=[f"{k}-{f}-{i}" for i, (k, _, f, _) in enumerate(MALFORMED)],
)
def test_malformed_payloads_are_rejected(kind, payload, field, schema_can_tell):
    with pytest.raises(WireError) as info:
        wire.decode(kind, payload)
    message = str(info.value)
    assert message.startswith(f"{field}:"), message
    assert len(message) > len(field) + 10  # and says why
    if schema_can_tell:
        assert schema_errors(kind, payload), f"the {kind} schema accepts {payload[:80]!r}"


def test_the_base_payloads_are_valid():
    for kind in wire.KINDS:
        payload = mutate(kind)
        wire.decode(kind, payload)
        assert schema_errors(kind, payload) == []


def test_the_size_limit_is_checked_before_parsing(monkeypatch):
    class NoParse:
        def decode(self, text):
            raise AssertionError("parsed")

    monkeypatch.setattr(wire.check, "_DECODER", NoParse())
    with pytest.raises(WireError, match=r"^payload: 1048577 bytes, more than the limit"):
        wire.decode_sample(b" " * (wire.MAX_PAYLOAD_BYTES + 1))


def test_nesting_depth_limit_is_exact():
    ok = json.loads("[" * 7 + "]" * 7)  # levels 2..8 under the payload object
    assert wire.decode_sample(mutate("sample", x=ok)).extra["x"] == ok
    with pytest.raises(WireError, match=r"nested deeper than 8 levels"):
        wire.decode_sample(mutate("sample", x=[ok]))


def test_status_params_nesting_limit_is_exact_on_the_struct_path_too():
    ok = json.loads("[" * 6 + "]" * 6)  # levels 3..8 under params (level 2)
    payload = mutate("status", params={"x": ok})
    assert wire.decode_status(payload).params["x"] == ok
    deep = mutate("status", params={"x": [ok]})
    with pytest.raises(WireError, match=r"^params\.x.*: nested deeper than 8 levels") as info:
        wire.decode_status(deep)
    with pytest.raises(WireError) as validators:  # (the validators alone: the same error)
        Status.from_dict(json.loads(deep))
    assert str(info.value) == str(validators.value)


def test_estimate_to_json_is_the_services_encoder():
    e = Estimate(
        seq=3,
        stamp_ns=STAMP,
        damping=[7.6e-05],
        torque_est=[123.5],
        forgetting=[1.0],
        weights=[[1e-7, -2.0]],
        damping_std=[0.0],
        updated=[True],
        config_rev=1,
        error=[-0.00001],
        extra={"big": 2**70, "note": "é"},  # (beyond 64 bits: orjson refuses, msgspec writes it)
    )
    arrays = (e.damping, e.torque_est, e.forgetting, e.weights, e.damping_std, e.updated)
    assert e.to_json() == (
        b'{"v":1,"seq":3,"stamp_ns":%d,"damping":[0.000076],"torque_est":[123.5],'
        b'"forgetting":[1.0],"weights":[[1e-7,-2.0]],"damping_std":[0.0],"updated":[true],'
        b'"config_rev":1,"error":[-0.00001],"big":1180591620717411303424,"note":"\xc3\xa9"}' % STAMP
    )
    plain = wire.estimate_payload_arrays(3, STAMP, *arrays, 1, e.error)
    assert (
        plain
        == wire.estimate_payloads([3], [STAMP], *[a[None] for a in arrays], 1, e.error[None])[0]
    )
    assert e.to_json().startswith(plain[:-1])  # the same bytes up to the extra fields
    assert wire.decode_estimate(e.to_json()) == e
    assert json.loads(estimate_minimal().to_json()) == estimate_minimal().to_dict()  # no error


def test_bad_utf8_message_says_so():
    with pytest.raises(WireError, match=r"^payload: not UTF-8"):
        wire.decode_config(b'{"order": "\xc3\x28"}')
    # UTF-16 JSON (which json.loads would accept from bytes) is not UTF-8
    with pytest.raises(WireError, match=r"^payload: not UTF-8"):
        wire.decode_config('{"order": 2}'.encode("utf-16"))


# --------------------------------------------------------------------------------------------
# Property tests
# --------------------------------------------------------------------------------------------


def floats(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def vectors(joints: int, lo: float, hi: float) -> st.SearchStrategy[list[float]]:
    return st.lists(floats(lo, hi), min_size=joints, max_size=joints)


def arrays_or_lists(joints: int, lo: float, hi: float) -> st.SearchStrategy[Any]:
    return vectors(joints, lo, hi).flatmap(lambda v: st.sampled_from([v, np.array(v)]))


def optional(strategy: st.SearchStrategy[Any]) -> st.SearchStrategy[Any]:
    return st.none() | strategy


JSON_SCALARS = (
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64)
    | floats(-1e300, 1e300)
    | st.text(max_size=8)
)
JSON_VALUES = st.recursive(
    JSON_SCALARS,
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner, max_size=3)
    ),
    max_leaves=8,
).filter(lambda v: _depth(v) <= wire.MAX_DEPTH - 1)


def _depth(v: Any) -> int:
    if isinstance(v, list):
        return 1 + max((_depth(x) for x in v), default=0)
    if isinstance(v, dict):
        return 1 + max((_depth(x) for x in v.values()), default=0)
    return 0


def extras(known: frozenset[str]) -> st.SearchStrategy[dict[str, Any]]:
    keys = st.text(min_size=1, max_size=10).filter(lambda k: k not in known and k != "v")
    return st.dictionaries(keys, JSON_VALUES, max_size=3)


INTS64 = st.integers(0, wire.INT64_MAX)


@st.composite
def samples(draw: st.DrawFn) -> Sample:
    j = draw(st.integers(1, 8))
    m, f = wire.LIMIT_MOTION, wire.LIMIT_FORCE
    return Sample(
        seq=draw(INTS64),
        stamp_ns=draw(INTS64),
        position=draw(arrays_or_lists(j, -m, m)),
        velocity=draw(arrays_or_lists(j, -m, m)),
        torque=draw(arrays_or_lists(j, -m, m)),
        normal_force=draw(optional(arrays_or_lists(j, -f, f))),
        damping_ref=draw(optional(arrays_or_lists(j, 0.0, 100.0))),
        true_velocity=draw(optional(vectors(j, -m, m))),
        true_torque=draw(optional(vectors(j, -m, m))),
        true_damping=draw(optional(vectors(j, -m, m))),
        saturated=draw(optional(st.lists(st.booleans(), min_size=j, max_size=j))),
        extra=draw(extras(wire._SAMPLE_FIELDS)),
    )


@st.composite
def estimates(draw: st.DrawFn) -> Estimate:
    j, n = draw(st.integers(1, 8)), draw(st.integers(1, wire.MAX_ORDER))
    e = wire.LIMIT_ESTIMATE
    return Estimate(
        seq=draw(INTS64),
        stamp_ns=draw(INTS64),
        damping=draw(arrays_or_lists(j, -e, e)),
        torque_est=draw(vectors(j, -e, e)),
        forgetting=draw(vectors(j, 1e-300, 1.0)),
        weights=draw(st.lists(vectors(n, -e, e), min_size=j, max_size=j)),
        damping_std=draw(vectors(j, 0.0, e)),
        updated=draw(st.lists(st.booleans(), min_size=j, max_size=j)),
        config_rev=draw(INTS64),
        error=draw(optional(vectors(j, -e, e))),
        extra=draw(extras(wire._ESTIMATE_FIELDS)),
    )


def _valid_reference(d: dict[str, Any]) -> bool:
    try:
        Reference.from_dict(d)
    except WireError:
        return False
    return True


DAMPING = floats(0.0, 100.0)
FREQUENCY = floats(0.0, wire.LIMIT_FREQUENCY)
DURATION = floats(1e-6, wire.LIMIT_DURATION)
REFERENCE_DICTS = (
    st.one_of(
        st.fixed_dictionaries({"profile": st.just("constant"), "value": DAMPING}),
        st.fixed_dictionaries(
            {"profile": st.just("eq31")},
            optional={
                "a0": floats(20.0, 60.0),
                "a1": floats(-10.0, 20.0),
                "f1": FREQUENCY,
                "a2": floats(-10.0, 20.0),
                "f2": FREQUENCY,
            },
        ),
        st.fixed_dictionaries(
            {
                "profile": st.just("steps"),
                "values": st.lists(DAMPING, min_size=1, max_size=20),
                "period": DURATION,
            }
        ),
        st.fixed_dictionaries(
            {
                "profile": st.just("sine"),
                "mean": DAMPING,
                "amplitude": floats(-50, 50),
                "frequency": FREQUENCY,
            }
        ),
        st.fixed_dictionaries(
            {"profile": st.just("ramp"), "start": DAMPING, "end": DAMPING, "duration": DURATION}
        ),
    )
    .flatmap(
        lambda d: st.fixed_dictionaries(
            {k: st.just(v) for k, v in d.items()}, optional={"joint": st.integers(0, 255)}
        )
    )
    .filter(_valid_reference)
)

_CONFIG_VALUES: dict[str, st.SearchStrategy[Any]] = {
    "order": st.integers(1, 8),
    "lambda_min": floats(1e-9, 1.0),
    "lambda_c": floats(1e-9, 1.0),
    "rho": floats(0.0, 1e12) | st.integers(0, 10**6),
    "delta": floats(0.0, 0.01),
    "p0": floats(1e-9, 1e12),
    "w0": floats(-1e6, 1e6),
    "sigma0": floats(1e-9, 1e12),
    "variant": st.sampled_from(wire.VARIANTS),
    "v_hold": floats(0.0, 1e3),
    "p_max": floats(1e-9, 1e12),
    "outlier": floats(0.0, 1e3),
    "v_max": floats(1e-9, 1e12),
    "tau_max": floats(1e-9, 1e12),
}
CONFIG_PARAMS = st.fixed_dictionaries({}, optional=_CONFIG_VALUES)


@st.composite
def statuses(draw: st.DrawFn) -> Status:
    names = st.text(min_size=1, max_size=64)
    return Status(
        service=draw(st.sampled_from(wire.SERVICES) | names),
        device=draw(st.from_regex(r"[A-Za-z0-9_.-]{1,64}", fullmatch=True)),
        stamp_ns=draw(INTS64),
        pid=draw(st.integers(0, 2**31)),
        rate_hz=draw(floats(0.0, 1e9)),
        counts=draw(st.dictionaries(st.sampled_from(wire.COUNTS) | names, INTS64, max_size=8)),
        uptime_s=draw(floats(0.0, 1e12)),
        latency_ms=draw(optional(st.dictionaries(st.sampled_from(wire.LATENCIES), floats(0, 1e9)))),
        params=draw(optional(st.dictionaries(st.text(max_size=8), JSON_VALUES, max_size=4))),
        last_error=draw(optional(st.text(max_size=80))),
        extra=draw(extras(wire._STATUS_FIELDS)),
    )


MESSAGE_STRATEGIES = st.one_of(
    samples().map(lambda m: ("sample", m)),
    estimates().map(lambda m: ("estimate", m)),
    REFERENCE_DICTS.map(lambda d: ("reference", Reference.from_dict(d))),
    st.tuples(CONFIG_PARAMS, st.booleans()).map(lambda t: ("config", Config(*t))),
    statuses().map(lambda m: ("status", m)),
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(MESSAGE_STRATEGIES)
def test_property_round_trip_and_schema(kind_message):
    kind, message = kind_message
    payload = message.to_json()
    assert wire.decode(kind, payload) == message
    assert wire.decode(kind, payload).to_json() == payload
    assert schema_errors(kind, payload) == []


@settings(max_examples=200, deadline=None)
@given(CONFIG_PARAMS)
def test_property_every_valid_config_is_accepted_by_the_estimator(params):
    from estimator.params import EstimatorParams

    config = wire.decode_config(Config(params).to_json())
    EstimatorParams().replace(**config.params)


@settings(max_examples=200, deadline=None)
@given(REFERENCE_DICTS)
def test_property_every_valid_reference_is_accepted_by_the_simulator(d):
    profiles = pytest.importorskip("sim.profiles")
    ref = wire.decode_reference(json.dumps(d).encode())
    profile = profiles.profile_from_dict({**ref.profile_dict(), "joint": ref.joint})
    d = profile.to_dict()
    assert d.get("joint") == ref.joint
    for name, value in ref.profile_dict().items():  # the simulator adds eq31's defaults
        assert d[name] == value


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=200) | st.text(max_size=200).map(str.encode))
def test_property_garbage_raises_only_wire_errors(payload):
    for kind in wire.KINDS:
        try:
            message = wire.decode(kind, payload)
        except WireError:
            continue
        assert wire.decode(kind, message.to_json()) == message  # what decodes, re-encodes


_FIELDS_OF = {
    "sample": sorted(wire._SAMPLE_FIELDS | {"v", "extra_field"}),
    "estimate": sorted(wire._ESTIMATE_FIELDS | {"v", "extra_field"}),
    "reference": ["v", "profile", "mean", "amplitude", "frequency", "value", "joint"],
    "config": sorted(set(wire.CONFIG_FIELDS) | {"v", "reset", "extra_field"}),
    "status": sorted(wire._STATUS_FIELDS | {"v", "extra_field"}),
}
NUMBERS_NEAR_LIMITS = st.sampled_from(
    [0, -0.0, 1, -1, 0.5, 1.0, 1e-9, 7, 8, 9, 100, 100.5, 255, 256, 1e5, 2e5, 1e6, 2e6, 2**63]
)
FIELD_VALUES = JSON_VALUES | NUMBERS_NEAR_LIMITS | st.lists(NUMBERS_NEAR_LIMITS, max_size=3)


@settings(max_examples=500, deadline=None)
@given(st.data())
def test_property_decoder_never_accepts_what_the_schema_rejects(data):
    """A valid payload with one field replaced: what the decoder accepts, the schema accepts."""
    kind = data.draw(st.sampled_from(wire.KINDS))
    name = data.draw(st.sampled_from(_FIELDS_OF[kind]))
    obj = json.loads(mutate(kind, **{name: data.draw(FIELD_VALUES | st.just(_MISSING))}))
    try:
        wire.decode(kind, json.dumps(obj).encode())
    except WireError as exc:
        assert re.match(r"^[\w.\[\], ]+(\[.+\])?: ", str(exc)), str(exc)
        return
    assert schema_errors(kind, obj) == []


@pytest.mark.parametrize(
    ("kind", "payload", "message"),
    [
        (
            "sample",
            raw("sample", "velocity", "[true]"),
            "velocity[0]: must be a number, got boolean true",
        ),
        ("sample", raw("sample", "seq", "false"), "seq: must be an integer, got boolean false"),
        ("config", b'{"reset": null}', "reset: must be a boolean, got null"),
        ("config", b'{"reset": [null, true]}', "reset: must be a boolean, got array [null, true]"),
        (
            "sample",
            raw("sample", "seq", "1" * 5000),
            "payload: an integer of more than 4300 digits",
        ),
    ],
)
def test_messages_spell_values_as_json_does(kind, payload, message):
    """The reasons go to the authors of devices in C: JSON's true/false/null, not Python's, and
    no advice about Python's own limits."""
    with pytest.raises(WireError) as info:
        wire.decode(kind, payload)
    assert str(info.value) == message or str(info.value).startswith(message), str(info.value)
    assert "True" not in str(info.value) and "None" not in str(info.value)
    assert "sys.set_int_max_str_digits" not in str(info.value)


@pytest.mark.parametrize(
    "kind, payload, named",
    [
        ("config", b'{"\\ud800": 1}', "\\ud800: "),
        ("reference", b'{"profile": "constant", "value": 3, "\\udfff": 1}', "\\udfff: "),
        ("status", b'{"service": "sim", "\\ud800": 1}', ""),
        (
            "sample",
            b'{"seq": 0, "stamp_ns": 1, "position": [0], "velocity": [1], "torque": [1], '
            b'"\\ud800": [1]}',
            "extra: ",
        ),
    ],
)
def test_a_field_name_that_is_not_valid_unicode_is_named_in_valid_unicode(kind, payload, named):
    # JSON's "\ud800" escape decodes to a lone surrogate; a reason naming such a field held it,
    # and whatever carried the reason on (a status, the dashboard's page) could not encode it.
    with pytest.raises(wire.WireError) as info:
        wire.decode(kind, payload)
    message = str(info.value)
    message.encode("utf-8")  # (raised UnicodeEncodeError)
    assert message.startswith(named), message
