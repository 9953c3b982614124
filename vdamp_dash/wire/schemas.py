"""The JSON Schemas (draft 2020-12) of the five kinds, as shipped in ``vdamp_dash/schemas/``."""

from __future__ import annotations

import json
from functools import cache
from importlib import resources
from typing import Any

from vdamp_dash.wire.bounds import WIRE_VERSION
from vdamp_dash.wire.check import WireError, _show
from vdamp_dash.wire.keys import _SUFFIX, KINDS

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
# Generation: every bound of a shipped schema comes from the Structs and the bounds tables
# --------------------------------------------------------------------------------------------
#
# The shipped files are the template (their descriptions, types and layout); every bound in
# them (minimum, maximum, lengths, enums) is put in from the msgspec Structs of the sample and
# the estimate (``msgspec.json.schema``) and from the bounds tables for the other kinds.
# ``tests/test_wire_golden.py`` fails when a shipped file differs from what this generates;
# ``python scripts/write_wire_schemas.py`` writes them.

_BOUND_KEYS = (
    "minimum",
    "maximum",
    "exclusiveMinimum",
    "minItems",
    "maxItems",
    "minLength",
    "maxLength",
    "enum",
)


def _number_like(template: Any, value: Any) -> Any:
    """``value`` written as the template wrote its number: 100 stays 100, not 100.0."""
    if type(template) is int and isinstance(value, float) and value.is_integer():
        return int(value)
    return value


def _put(node: dict[str, Any], bounds: dict[str, Any]) -> None:
    """Set ``node``'s bound keys to those of ``bounds`` (and drop those ``bounds`` lacks),
    recursing into ``items``."""
    for k in _BOUND_KEYS:
        if k in bounds:
            node[k] = _number_like(node.get(k), bounds[k])
        else:
            node.pop(k, None)
    if "items" in bounds and "items" in node:
        _put(node["items"], bounds["items"])


def _interval(lo: float, hi: float, lo_open: bool = False) -> dict[str, Any]:
    out: dict[str, Any] = {"exclusiveMinimum" if lo_open else "minimum": lo}
    if hi != float("inf"):
        out["maximum"] = hi
    return out


def _struct_properties(struct: type) -> dict[str, Any]:
    import msgspec

    schema = msgspec.json.schema(struct)
    return schema["$defs"][struct.__name__]["properties"]


def _integer() -> dict[str, Any]:
    from vdamp_dash.wire.bounds import INT64_MAX

    return {"minimum": 0, "maximum": INT64_MAX}


def fill(kind: str, schema: dict[str, Any]) -> dict[str, Any]:
    """``schema`` (a template: a shipped schema) with every bound put in from the definitions."""
    from vdamp_dash.wire import bounds as b
    from vdamp_dash.wire import structs
    from vdamp_dash.wire.messages import PROFILES

    props = schema["properties"]
    if kind in ("sample", "estimate"):
        struct = structs._FastSample if kind == "sample" else structs._FastEstimate
        for name, bounds in _struct_properties(struct).items():
            if name in props and name not in ("v", "boot"):  # (boot: its integer form too)
                _put(props[name], bounds)
        if kind == "sample":
            text, number = props["boot"]["oneOf"]
            _put(text, {"maxLength": b.MAX_NAME})
            _put(number, {"minimum": -b.INT64_MAX - 1, "maximum": b.INT64_MAX})
    elif kind == "reference":
        _put(schema["$defs"]["joint"], {"minimum": 0, "maximum": b.MAX_JOINTS - 1})
        _put(props["profile"], {"enum": list(PROFILES)})
        for branch, (name, spec) in zip(schema["oneOf"], PROFILES.items(), strict=True):
            branch["properties"]["profile"]["const"] = name
            branch["required"] = ["profile", *(k for k, (_, req) in spec.items() if req)]
            for key, (what, _) in spec.items():
                lo, hi, lo_open = b.sim_profiles.VALUE_BOUNDS[
                    "damping" if what == "dampings" else what
                ]
                if what == "dampings":
                    bounds = {"minItems": 1, "maxItems": b.MAX_STEPS, "items": _interval(lo, hi)}
                else:
                    bounds = _interval(lo, hi, lo_open)
                _put(branch["properties"][key], bounds)
    elif kind == "config":
        for name, (what, lo, hi, lo_open) in b.CONFIG_FIELDS.items():
            if what == "variant":
                _put(props[name], {"enum": list(b.VARIANTS)})
            else:
                _put(props[name], _interval(lo, hi, lo_open))
    elif kind == "status":
        name_length = {"minLength": 1, "maxLength": b.MAX_NAME}
        _put(props["service"], name_length)
        for name in ("stamp_ns", "pid"):
            _put(props[name], _integer())
        for name in ("rate_hz", "uptime_s"):
            _put(props[name], _interval(*b.STATUS_BOUNDS[name]))
        for name, values in (("counts", _integer()), ("latency_ms", None)):
            _put(props[name]["propertyNames"], name_length)
            _put(
                props[name]["additionalProperties"],
                values or _interval(*b.STATUS_BOUNDS["latency_ms"]),
            )
    else:
        raise WireError(f"kind: must be one of {KINDS}, got {_show(kind)}")
    return schema


def generate(kind: str) -> bytes:
    """The text of ``vdamp_dash/schemas/<kind>.json`` as the definitions make it."""
    schema = fill(kind, json.loads(schema_bytes(kind)))
    return (json.dumps(schema, indent=2, ensure_ascii=False) + "\n").encode("utf-8")


def main() -> None:
    """Write every shipped schema from the definitions (``scripts/write_wire_schemas.py``)."""
    folder = resources.files("vdamp_dash") / "schemas"
    for kind in KINDS:
        text = generate(kind)
        path = folder / f"{kind}.json"
        changed = path.read_bytes() != text
        with open(str(path), "wb") as fh:
            fh.write(text)
        print(f"{path}: {'written' if changed else 'unchanged'}")
