"""The services' 1 kHz paths: fast reading of one payload (the encoders are
:mod:`vdamp_dash.wire.encoders`, re-exported here)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from vdamp_dash.wire.encoders import estimate_payload as estimate_payload
from vdamp_dash.wire.encoders import estimate_payload_arrays as estimate_payload_arrays
from vdamp_dash.wire.encoders import estimate_payloads as estimate_payloads
from vdamp_dash.wire.encoders import sample_payload as sample_payload
from vdamp_dash.wire.encoders import sample_payloads as sample_payloads
from vdamp_dash.wire.messages import _bytes_of, decode_estimate, decode_sample
from vdamp_dash.wire.structs import _UNSET, estimate_fields, sample_fields


@dataclass
class SampleFields:
    """A decoded sample as plain lists (what :func:`read_sample` returns; no numpy arrays)."""

    seq: int
    stamp_ns: int
    position: Any
    velocity: Any
    torque: Any
    normal_force: Any = None
    damping_ref: Any = None
    true_velocity: Any = None
    true_torque: Any = None
    true_damping: Any = None
    saturated: Any = None
    boot: str | None = None

    @property
    def joints(self) -> int:
        return len(self.velocity)


@dataclass
class EstimateFields:
    """A decoded estimate as plain lists (what :func:`read_estimate` returns)."""

    seq: int
    stamp_ns: int
    damping: Any
    torque_est: Any
    forgetting: Any
    weights: Any
    damping_std: Any
    updated: Any
    config_rev: int
    error: Any = None


def _boot_of(extra: Mapping[str, Any]) -> str | None:
    boot = extra.get("boot")
    if isinstance(boot, str):
        return boot
    if isinstance(boot, int) and not isinstance(boot, bool):
        return str(boot)
    return None


def read_sample(payload: Any) -> SampleFields:
    """Decode a sample payload with exactly :func:`decode_sample`'s verdict, fast.

    Raises
    ------
    WireError
        Whenever :func:`decode_sample` would, with its message.
    """
    data = payload if type(payload) is bytes else _bytes_of(payload)
    f = sample_fields(data)
    if f is not None:  # (SAMPLE_STRUCT_FIELDS)
        u = _UNSET
        return SampleFields(
            f[0],
            f[1],
            f[2],
            f[3],
            f[4],
            None if f[6] is u else f[6],
            None if f[7] is u else f[7],
            None if f[8] is u else f[8],
            None if f[9] is u else f[9],
            None if f[10] is u else f[10],
            None if f[11] is u else f[11],
            None if f[12] is u else f[12],
        )
    m = decode_sample(data)
    return SampleFields(
        m.seq,
        m.stamp_ns,
        m.position,
        m.velocity,
        m.torque,
        m.normal_force,
        m.damping_ref,
        m.true_velocity,
        m.true_torque,
        m.true_damping,
        m.saturated,
        _boot_of(m.extra),
    )


def read_estimate(payload: Any) -> EstimateFields:
    """Decode an estimate payload with exactly :func:`decode_estimate`'s verdict, fast."""
    data = payload if type(payload) is bytes else _bytes_of(payload)
    f = estimate_fields(data)
    if f is not None:  # (ESTIMATE_STRUCT_FIELDS)
        return EstimateFields(*f[:9], None if f[10] is _UNSET else f[10])
    m = decode_estimate(data)
    return EstimateFields(
        m.seq,
        m.stamp_ns,
        m.damping,
        m.torque_est,
        m.forgetting,
        m.weights,
        m.damping_std,
        m.updated,
        m.config_rev,
        m.error,
    )
