"""Moved to :mod:`vdamp_dash.live.demo` (issue 18); this shim keeps the old path importable.

New code imports :mod:`vdamp_dash.live.demo`.
"""

from vdamp_dash.live.demo import *  # noqa: F403
