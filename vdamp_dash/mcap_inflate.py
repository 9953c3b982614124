"""Moved: the bounded decompression of MCAP chunks is :mod:`vdamp_dash.recording.inflate`.

This module re-exports its names for the code that imports them from here.
"""

from __future__ import annotations

from vdamp_dash.recording.inflate import InflateLimitError, inflate, inflate_cut

__all__ = ["InflateLimitError", "inflate", "inflate_cut"]
