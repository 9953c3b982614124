"""The vdamp wire contract, version 1: key expressions, payloads, encode and decode.

Every process (the simulator, a real actuator's controller, the estimator service, the dashboard,
the recorder and the replayer) speaks through this package; ``docs/wire.md`` is its description
for implementers in other languages, and ``vdamp_dash/schemas/*.json`` are its JSON Schemas
(draft 2020-12), which the MCAP recorder embeds. Each rule is stated once, in one module:

=======================================  ===================================================
module                                   holds
=======================================  ===================================================
:mod:`vdamp_dash.wire.bounds`            the version and every bound (one table)
:mod:`vdamp_dash.wire.keys`              every key expression and key parser
:mod:`vdamp_dash.wire.structs`           the msgspec Structs of the messages (bounds in C)
:mod:`vdamp_dash.wire.messages`          the message classes, their validators and decoders
:mod:`vdamp_dash.wire.check`             the validators' helpers and the payload parser
:mod:`vdamp_dash.wire.blocks`            fast reading of one payload (1 kHz paths)
:mod:`vdamp_dash.wire.encoders`          the one estimate encoder and the block encoders
:mod:`vdamp_dash.wire.columns`           batches of samples and estimates as columns (dashboard)
:mod:`vdamp_dash.wire.schemas`           the JSON Schemas
=======================================  ===================================================

Everything is re-exported here: ``from vdamp_dash.wire import Sample`` and
``wire.decode_sample`` work as they always did.

Key expressions, for a device ``D`` (one actuator unit, or one robot with ``J`` joints):

==============================  ===========  ===================================================
key expression                  kind         published by
==============================  ===========  ===================================================
``vdamp/D/sample``              sample       the actuator, at its sample rate (1 kHz)
``vdamp/D/estimate``            estimate     the estimator service, one per sample
``vdamp/D/reference``           reference    anyone (dashboard); obeyed by the actuator
``vdamp/D/estimator/config``    config       anyone (dashboard); obeyed by the estimator
``vdamp/D/status``              status       every service, about once a second
==============================  ===========  ===================================================

Payloads are UTF-8 JSON objects (Zenoh encoding ``application/json``). Array fields hold one entry
per joint. Encoders always write ``"v": 1``; decoders accept its absence and reject other
versions. Decoding goes through the msgspec Structs of :mod:`vdamp_dash.wire.structs` first (no
``jsonschema`` at run time: it runs at 1 kHz); what a Struct refuses goes to the validators of
:mod:`vdamp_dash.wire.messages`, which raise :class:`WireError`, whose message starts with the
offending field. ``docs/architecture.md`` says where each rule is stated.

Examples
--------
>>> s = Sample(seq=0, stamp_ns=1_700_000_000_000_000_000, position=[0.1], velocity=[0.5],
...            torque=[-2.0])
>>> decode_sample(s.to_json()) == s
True
>>> device_of("vdamp/rig1/estimator/config"), kind_of("vdamp/rig1/estimator/config")
('rig1', 'config')
"""

from vdamp_dash.wire.blocks import (
    EstimateFields,
    SampleFields,
    read_estimate,
    read_sample,
)
from vdamp_dash.wire.bounds import (
    ENCODING,
    ESTIMATE_BOUNDS,
    ESTIMATE_OPEN_LOW,
    ESTIMATOR_BOUNDS,
    INT64_MAX,
    LIMIT_DAMPING,
    LIMIT_DURATION,
    LIMIT_ESTIMATE,
    LIMIT_FORCE,
    LIMIT_FREQUENCY,
    LIMIT_LEASE,
    LIMIT_MOTION,
    MAX_DEPTH,
    MAX_JOINTS,
    MAX_ORDER,
    MAX_OWNER,
    MAX_PAYLOAD_BYTES,
    MCAP_MESSAGE_ENCODING,
    MCAP_SCHEMA_ENCODING,
    SAMPLE_BOUNDS,
    WIRE_VERSION,
)
from vdamp_dash.wire.check import (
    BoolArray,
    FloatArray,
    WireError,
    parse_payload,
    valid_boot,
    valid_text,
)
from vdamp_dash.wire.encoders import (
    ESTIMATE_ORDER,
    estimate_payload,
    estimate_payload_arrays,
    estimate_payloads,
    sample_payload,
    sample_payloads,
)
from vdamp_dash.wire.keys import (
    ALL,
    ALL_CONFIGS,
    ALL_ESTIMATES,
    ALL_REFERENCES,
    ALL_SAMPLES,
    ALL_STATUS,
    CONTROLLER_SUFFIX,
    DEFAULT_DEVICE,
    EXCITATION_SUFFIX,
    EXTENSIONS,
    KINDS,
    PREFIX,
    REESTIMATE_SUFFIX,
    STATE_KEY_TEMPLATE,
    STATE_SUFFIX,
    check_device,
    config_key,
    device_of,
    estimate_key,
    excitation_key,
    key,
    key_pattern,
    kind_of,
    parse_extension_key,
    parse_key,
    reestimate_key,
    reference_key,
    sample_key,
    state_key,
    status_key,
)
from vdamp_dash.wire.messages import _ESTIMATE_FIELDS as _ESTIMATE_FIELDS
from vdamp_dash.wire.messages import _ESTIMATE_REQUIRED as _ESTIMATE_REQUIRED
from vdamp_dash.wire.messages import _SAMPLE_FIELDS as _SAMPLE_FIELDS
from vdamp_dash.wire.messages import _SAMPLE_REQUIRED as _SAMPLE_REQUIRED
from vdamp_dash.wire.messages import _STATUS_FIELDS as _STATUS_FIELDS
from vdamp_dash.wire.messages import _STATUS_REQUIRED as _STATUS_REQUIRED
from vdamp_dash.wire.messages import (
    CONFIG_FIELDS,
    COUNTS,
    EQ31_DEFAULTS,
    LATENCIES,
    MAX_STEPS,
    MESSAGE_TYPES,
    PROFILES,
    SERVICES,
    VARIANTS,
    Config,
    Estimate,
    Message,
    Reference,
    Sample,
    Status,
    decode,
    decode_config,
    decode_estimate,
    decode_message,
    decode_reference,
    decode_sample,
    decode_status,
    encode,
)
from vdamp_dash.wire.schemas import (
    SCHEMA_NAMES,
    load_schema,
    schema_bytes,
)
from vdamp_dash.wire.structs import (
    FAST_ERRORS,
    UNSET,
    fast_estimate_decoder,
    fast_sample_decoder,
)
from vdamp_dash.wire.structs import _estimate_decoder as _estimate_decoder
from vdamp_dash.wire.structs import _sample_decoder as _sample_decoder

__all__ = [
    "CONTROLLER_SUFFIX",
    "DEFAULT_DEVICE",
    "SAMPLE_BOUNDS",
    "ESTIMATE_BOUNDS",
    "ESTIMATE_OPEN_LOW",
    "ESTIMATOR_BOUNDS",
    "EXCITATION_SUFFIX",
    "EXTENSIONS",
    "REESTIMATE_SUFFIX",
    "STATE_KEY_TEMPLATE",
    "STATE_SUFFIX",
    "excitation_key",
    "key_pattern",
    "parse_extension_key",
    "reestimate_key",
    "state_key",
    "WIRE_VERSION",
    "ENCODING",
    "MCAP_MESSAGE_ENCODING",
    "MCAP_SCHEMA_ENCODING",
    "MAX_PAYLOAD_BYTES",
    "MAX_DEPTH",
    "MAX_JOINTS",
    "MAX_ORDER",
    "LIMIT_MOTION",
    "LIMIT_FORCE",
    "LIMIT_DAMPING",
    "LIMIT_ESTIMATE",
    "LIMIT_FREQUENCY",
    "LIMIT_DURATION",
    "LIMIT_LEASE",
    "MAX_OWNER",
    "INT64_MAX",
    "WireError",
    "valid_text",
    "valid_boot",
    "parse_payload",
    "FloatArray",
    "BoolArray",
    "PREFIX",
    "KINDS",
    "ALL",
    "ALL_SAMPLES",
    "ALL_ESTIMATES",
    "ALL_REFERENCES",
    "ALL_CONFIGS",
    "ALL_STATUS",
    "check_device",
    "key",
    "sample_key",
    "estimate_key",
    "reference_key",
    "config_key",
    "status_key",
    "parse_key",
    "device_of",
    "kind_of",
    "SCHEMA_NAMES",
    "schema_bytes",
    "load_schema",
    "Sample",
    "Estimate",
    "PROFILES",
    "EQ31_DEFAULTS",
    "MAX_STEPS",
    "Reference",
    "CONFIG_FIELDS",
    "VARIANTS",
    "Config",
    "SERVICES",
    "COUNTS",
    "LATENCIES",
    "Status",
    "Message",
    "MESSAGE_TYPES",
    "decode_sample",
    "decode_estimate",
    "decode_reference",
    "decode_config",
    "decode_status",
    "decode",
    "decode_message",
    "encode",
    "FAST_ERRORS",
    "UNSET",
    "fast_sample_decoder",
    "fast_estimate_decoder",
    "SampleFields",
    "EstimateFields",
    "read_sample",
    "read_estimate",
    "ESTIMATE_ORDER",
    "estimate_payload",
    "estimate_payload_arrays",
    "estimate_payloads",
    "sample_payloads",
    "sample_payload",
]
