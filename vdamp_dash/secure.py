"""Moved to :mod:`vdamp_dash.live.secure` (issue 18); this shim keeps the old path importable.

New code imports :mod:`vdamp_dash.live.secure`.
"""

from vdamp_dash.live.secure import *  # noqa: F403
