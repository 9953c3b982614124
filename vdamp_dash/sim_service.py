"""Moved to :mod:`vdamp_dash.live.sim_service` (issue 18); this shim keeps the old path importable.

New code imports :mod:`vdamp_dash.live.sim_service`.
"""

from vdamp_dash.live.sim_service import *  # noqa: F403
