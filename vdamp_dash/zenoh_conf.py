"""Moved to :mod:`vdamp_dash.live.zenoh_conf` (issue 18); this shim keeps the old path importable.

New code imports :mod:`vdamp_dash.live.zenoh_conf`.
"""

from vdamp_dash.live.zenoh_conf import *  # noqa: F403
