"""What a recording says of its session: the estimator parameters and state it recorded.

The recorder writes, at the start of a recording (the ``vdamp.session`` metadata), each
device's estimator state (``estimator_state.D``: ``seq``, ``params``, ``config_rev``, the
weights, covariance, sigma and ``last_v``) and, failing that, its parameters
(``estimator_params.D``); an estimator's status also names its parameters. The replay, the
re-estimation and ``vdamp estimate`` learn them from here.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from estimator import FIELD_NAMES, DampingEstimator, EstimatorParams
from vdamp_dash import wire
from vdamp_dash.recording.reader import Recording


def params_from_dict(
    obj: Mapping[str, Any] | None, base: EstimatorParams | None = None
) -> EstimatorParams:
    """EstimatorParams from a recorded dict (unknown keys ignored); ``base`` for the others."""
    base = base or EstimatorParams()
    if not isinstance(obj, Mapping):
        return base
    known = {k: v for k, v in obj.items() if k in FIELD_NAMES}
    try:
        return base.replace(**known)
    except (ValueError, TypeError):
        return base


def restore_state(est: DampingEstimator, state: Mapping[str, Any]) -> bool:
    """Put a recorded estimator state (weights, covariance, sigma, last_v; and band and
    torque, the robust variant's band monitor and torque model, where recorded) into ``est``.

    Returns False (and leaves ``est`` as it is) if the state does not fit its shape.
    """
    extra = {k: state[k] for k in ("band", "torque") if state.get(k) is not None}
    try:
        est.set_state(
            weights=state["weights"],
            covariance=state["covariance"],
            sigma=np.reshape(state["sigma"], -1),
            last_v=np.reshape(state.get("last_v", np.zeros(est.joints)), -1),
            **extra,
        )
    except (KeyError, TypeError, ValueError):
        return False
    return True


def recorded_params(rec: Recording) -> dict[str, EstimatorParams]:
    """Per device, the estimator parameters the recording says were in use at its start.

    From the state snapshot (``vdamp.session``), else from the first estimator status (in the
    first 10 s of the recording) that names them.
    """
    out: dict[str, EstimatorParams] = {}
    for device, state in (rec.session.get("estimator_state") or {}).items():
        if isinstance(state, Mapping) and isinstance(state.get("params"), Mapping):
            out[device] = params_from_dict(state["params"])
    for device, params in (rec.session.get("estimator_params") or {}).items():
        if device not in out and isinstance(params, Mapping):
            out[device] = params_from_dict(params)
    missing = [d for d in rec.devices if d not in out and rec.counts.get(wire.status_key(d))]
    first_seconds = rec.start_ns + 10_000_000_000  # statuses come once a second: look at 10 s
    for device in missing:
        for m in rec.messages([wire.status_key(device)], end_ns=first_seconds):
            try:
                status = wire.decode_status(m.data)
            except wire.WireError:
                continue
            if status.service == "estimator" and status.params:
                out[device] = params_from_dict(status.params)
                break
    return out
