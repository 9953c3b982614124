"""Moved to :mod:`vdamp_dash.live.service` (issue 18); this shim keeps the old path importable.

New code imports :mod:`vdamp_dash.live.service`.
"""

from vdamp_dash.live.service import *  # noqa: F403
