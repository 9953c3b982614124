"""The payloads as columns, for the dashboard: :mod:`vdamp_dash.wire.columns`, re-exported.

The column decoding lives in the wire package beside the readers; this module keeps the old
import path (``from vdamp_dash.dashboard.decode import decode_samples``) working.
"""

from vdamp_dash.wire.columns import (
    ESTIMATE_COLUMNS,
    SAMPLE_COLUMNS,
    EstimateBlock,
    SampleBlock,
    decode_estimates,
    decode_samples,
)

__all__ = [
    "ESTIMATE_COLUMNS",
    "SAMPLE_COLUMNS",
    "EstimateBlock",
    "SampleBlock",
    "decode_estimates",
    "decode_samples",
]
