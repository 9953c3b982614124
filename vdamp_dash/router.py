"""Moved to :mod:`vdamp_dash.live.router` (issue 18); this shim keeps the old path importable.

New code imports :mod:`vdamp_dash.live.router`.
"""

from vdamp_dash.live.router import *  # noqa: F403
