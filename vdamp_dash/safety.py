"""Moved to :mod:`vdamp_dash.live.safety` (issue 18); this shim keeps the old path importable.

New code imports :mod:`vdamp_dash.live.safety`.
"""

from vdamp_dash.live.safety import *  # noqa: F403
