"""The wire's version and every bound of its payloads, in one table.

Everything that checks a payload takes its bounds from here: the msgspec Structs of
:mod:`vdamp_dash.wire.structs` (checked in C), the validators of
:mod:`vdamp_dash.wire.messages` (which name the field), the JSON Schemas generated from the
Structs, the publisher's checks of a device's numbers and the dashboard's column decoding.
"""

from __future__ import annotations

#: the version of this contract, written as ``"v"`` in every payload
WIRE_VERSION = 1
#: the Zenoh encoding of every payload (``zenoh.Encoding.APPLICATION_JSON``)
ENCODING = "application/json"
#: MCAP channel message encoding and schema encoding of the recorded payloads
MCAP_MESSAGE_ENCODING = "json"
MCAP_SCHEMA_ENCODING = "jsonschema"

#: payloads longer than this are rejected before they are parsed
MAX_PAYLOAD_BYTES = 1 << 20
#: the deepest nesting of objects and arrays, counting the payload object itself as level 1
MAX_DEPTH = 8
#: the most joints a device may have (length of every array field)
MAX_JOINTS = 256
#: the most coefficients per joint in ``Estimate.weights`` (``EstimatorParams.order``)
MAX_ORDER = 8
#: bound on ``|position|`` (rad), ``|velocity|`` (rad/s), ``|torque|`` (N m) and ground truth
LIMIT_MOTION = 1e6
#: bound on ``|normal_force|`` (N)
LIMIT_FORCE = 1e5
#: damping references and ``damping_ref`` are in ``[0, LIMIT_DAMPING]`` (N m s/rad)
LIMIT_DAMPING = 100.0
#: bound on every number of an estimate (a diverging estimator is shown, not hidden)
LIMIT_ESTIMATE = 1e12
#: bound on frequencies of reference profiles (Hz): half the 1 kHz sample rate
LIMIT_FREQUENCY = 500.0
#: bound on periods and durations of reference profiles (s)
LIMIT_DURATION = 1e6
#: ``seq``, ``stamp_ns`` and other integers fit a signed 64-bit integer
INT64_MAX = 2**63 - 1
