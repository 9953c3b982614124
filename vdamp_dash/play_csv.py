"""Moved to :mod:`vdamp_dash.live.play_csv` (issue 18); this shim keeps the old path importable.

New code imports :mod:`vdamp_dash.live.play_csv`.
"""

from vdamp_dash.live.play_csv import *  # noqa: F403
