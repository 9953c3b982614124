"""The wire's version and every bound of its payloads, in one table.

Everything that checks a payload takes its bounds from here: the msgspec Structs of
:mod:`vdamp_dash.wire.structs` (checked in C), the validators of
:mod:`vdamp_dash.wire.messages` (which name the field), the JSON Schemas generated from the
Structs, the publisher's checks of a device's numbers and the dashboard's column decoding.
The bounds that belong to a core are stated there and taken from there: the estimator's
parameters (``estimator.params.BOUNDS``) and the reference profiles' (``sim.profiles``).
"""

from __future__ import annotations

from dataclasses import fields

from estimator.params import BOUNDS as ESTIMATOR_BOUNDS
from estimator.params import VARIANTS as VARIANTS
from estimator.params import EstimatorParams
from sim import profiles as sim_profiles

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
MAX_ORDER = int(ESTIMATOR_BOUNDS["order"][1])
#: bound on ``|position|`` (rad), ``|velocity|`` (rad/s), ``|torque|`` (N m) and ground truth
LIMIT_MOTION = 1e6
#: bound on ``|normal_force|`` (N)
LIMIT_FORCE = 1e5
#: damping references and ``damping_ref`` are in ``[0, LIMIT_DAMPING]`` (N m s/rad)
LIMIT_DAMPING = sim_profiles.D_MAX
#: bound on every number of an estimate (a diverging estimator is shown, not hidden)
LIMIT_ESTIMATE = 1e12
#: bound on frequencies of reference profiles (Hz): half the 1 kHz sample rate
LIMIT_FREQUENCY = sim_profiles.F_MAX
#: bound on periods and durations of reference profiles (s)
LIMIT_DURATION = sim_profiles.T_MAX
#: ``seq``, ``stamp_ns`` and other integers fit a signed 64-bit integer
INT64_MAX = 2**63 - 1
#: the most values of a ``steps`` reference profile
MAX_STEPS = sim_profiles.MAX_STEPS
#: a reference's ``lease_s`` is in ``(0, LIMIT_LEASE]`` s (a device may allow less: ``--max-lease``)
LIMIT_LEASE = 3600.0
#: a reference's ``owner`` has 1 to ``MAX_OWNER`` characters
MAX_OWNER = 64

_M, _F, _D, _E = LIMIT_MOTION, LIMIT_FORCE, LIMIT_DAMPING, LIMIT_ESTIMATE
#: the float array fields of a sample, in wire order: name -> (low, high), both closed
SAMPLE_BOUNDS: dict[str, tuple[float, float]] = {
    "position": (-_M, _M),
    "velocity": (-_M, _M),
    "torque": (-_M, _M),
    "normal_force": (-_F, _F),
    "damping_ref": (0.0, _D),
    "true_velocity": (-_M, _M),
    "true_torque": (-_M, _M),
    "true_damping": (-_M, _M),
}
#: the float array fields of an estimate (``weights`` per entry): name -> (low, high); all
#: closed but ``forgetting``, in (0, 1]
ESTIMATE_BOUNDS: dict[str, tuple[float, float]] = {
    "damping": (-_E, _E),
    "torque_est": (-_E, _E),
    "forgetting": (0.0, 1.0),
    "weights": (-_E, _E),
    "damping_std": (0.0, _E),
    "error": (-_E, _E),
}
#: the estimate fields whose low bound is open
ESTIMATE_OPEN_LOW = frozenset({"forgetting"})
#: the longest names: ``boot``, ``Status.service`` and the keys of its counters
MAX_NAME = 64
#: a status's numbers: name -> (low, high), both closed (``latency_ms``: each of its values)
STATUS_BOUNDS: dict[str, tuple[float, float]] = {
    "rate_hz": (0.0, 1e9),
    "uptime_s": (0.0, 1e12),
    "latency_ms": (0.0, 1e9),
}

#: the fields of a config, the estimator's parameters with their bounds (``estimator.params.BOUNDS``):
#: name -> (type, low, high, low open); type "int", "float" or "variant" (one of :data:`VARIANTS`)
CONFIG_FIELDS: dict[str, tuple[str, float, float, bool]] = {
    f.name: ("variant", 0, 0, False)
    if f.name == "variant"
    else ("int" if f.name == "order" else "float", *ESTIMATOR_BOUNDS[f.name])
    for f in fields(EstimatorParams)
}
