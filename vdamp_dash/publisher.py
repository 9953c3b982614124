"""Moved to :mod:`vdamp_dash.live.publisher` (issue 18); this shim keeps the old path importable.

New code imports :mod:`vdamp_dash.live.publisher`.
"""

from vdamp_dash.live.publisher import *  # noqa: F403
