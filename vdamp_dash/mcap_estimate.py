"""Moved: estimation from MCAP recordings is in the package :mod:`vdamp_dash.recording`.

This module re-exports its names for the code and docs that import them from here: the
re-estimation core (:mod:`vdamp_dash.recording.reestimate`), the recorded parameters and state
(:mod:`~vdamp_dash.recording.session`), a device's samples and estimates as arrays
(:mod:`~vdamp_dash.recording.arrays`) and ``vdamp estimate REC.mcap``
(:mod:`~vdamp_dash.recording.estimate_mcap`).
"""

from __future__ import annotations

from vdamp_dash.recording.arrays import (
    EstimateArrays,
    Rejections,
    SampleArrays,
    _progress,
    encoding_of,
    load_estimates,
    load_samples,
    pick_device,
)
from vdamp_dash.recording.estimate_mcap import _write_csv, run
from vdamp_dash.recording.reestimate import (
    BLOCK,
    PENDING_LIMIT,
    DecodedEstimate,
    DecodedSample,
    Reestimates,
    Reestimator,
    decode_estimate,
    decode_sample,
    encode_estimates,
    gc_paused,
    reestimate,
)
from vdamp_dash.recording.session import params_from_dict, recorded_params, restore_state

__all__ = [
    "BLOCK",
    "PENDING_LIMIT",
    "DecodedEstimate",
    "DecodedSample",
    "EstimateArrays",
    "Reestimates",
    "Reestimator",
    "Rejections",
    "SampleArrays",
    "_progress",
    "_write_csv",
    "decode_estimate",
    "decode_sample",
    "encode_estimates",
    "encoding_of",
    "gc_paused",
    "load_estimates",
    "load_samples",
    "params_from_dict",
    "pick_device",
    "recorded_params",
    "reestimate",
    "restore_state",
    "run",
]
