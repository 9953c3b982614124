"""The reference's lease fields (``lease_s``, ``owner``, ``take``): round trips, errors, schema."""

from __future__ import annotations

import json

import jsonschema
import pytest

from vdamp_dash import wire
from vdamp_dash.wire import WireError

LEASED = [
    {"profile": "constant", "value": 4.2, "lease_s": 2.0, "owner": "dash-1f3a9c"},
    {"profile": "constant", "value": 6.0, "lease_s": 0.5, "owner": "op", "take": True},
    {
        "profile": "sine",
        "mean": 3.0,
        "amplitude": 1.0,
        "frequency": 0.1,
        "joint": 1,
        "lease_s": 3600,
    },
    {"profile": "eq31", "owner": "x" * 64},
]


@pytest.mark.parametrize("obj", LEASED)
def test_round_trip_and_schema(obj):
    ref = wire.decode_reference(json.dumps(obj).encode())
    assert ref.lease_s == obj.get("lease_s")
    assert ref.owner == obj.get("owner")
    assert ref.take is obj.get("take", False)
    again = wire.decode_reference(ref.to_json())
    assert again == ref
    assert "lease_s" not in ref.profile_dict() and "owner" not in ref.profile_dict()
    jsonschema.validate(json.loads(ref.to_json()), wire.load_schema("reference"))


def test_take_false_is_left_out():
    ref = wire.decode_reference(b'{"profile":"constant","value":1,"take":false}')
    assert ref.to_json() == b'{"v":1,"profile":"constant","value":1.0}'


BAD = [
    ({"lease_s": 0}, "lease_s: must be in (0, 3600], got 0"),
    ({"lease_s": -1}, "lease_s: must be in (0, 3600]"),
    ({"lease_s": 3600.5}, "lease_s: must be in (0, 3600]"),
    ({"lease_s": "2"}, "lease_s: "),
    ({"lease_s": None}, "lease_s: must not be null"),
    ({"owner": ""}, "owner: must be a string of 1 to 64 characters"),
    ({"owner": "x" * 65}, "owner: must be a string of 1 to 64 characters"),
    ({"owner": 3}, "owner: must be a string of 1 to 64 characters"),
    ({"take": 1}, "take: must be true or false, got integer"),
    ({"take": None}, "take: must not be null"),
]


@pytest.mark.parametrize(("fields", "message"), BAD)
def test_bad_fields_are_named(fields, message):
    obj = {"profile": "constant", "value": 3.0, **fields}
    with pytest.raises(WireError) as info:
        wire.decode_reference(json.dumps(obj).encode())
    assert str(info.value).startswith(message)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(obj, wire.load_schema("reference"))
