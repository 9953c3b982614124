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
