"""Moved: ``vdamp replay`` and the recordings folder are in the package :mod:`vdamp_dash.recording`.

This module re-exports their names for the code and docs that import them from here: the
recordings folder and uploads (:mod:`vdamp_dash.recording.catalogue`), the player
(:class:`~vdamp_dash.recording.player.ReplayController`) and the command
(:mod:`~vdamp_dash.recording.replay_cmd`).
"""

from __future__ import annotations

from vdamp_dash.recording.catalogue import (
    _IGNORABLE,
    _SAFE_NAME,
    MAX_UPLOAD_BYTES,
    RecordingInfo,
    _ignorable,
    _info,
    _last_part,
    binary_size,
    check_upload_size,
    list_recordings,
    resolve_recording,
    safe_name,
    shown_name,
    validate_upload,
)
from vdamp_dash.recording.player import (
    CHECKPOINT_EVERY,
    CONTROL_SUFFIXES,
    REESTIMATE_SUFFIX,
    ReplayController,
    _Clock,
    _StatusRenamer,
    _unplayable,
    reestimate_key,
    remap_topic,
)
from vdamp_dash.recording.replay_cmd import (
    HELP,
    LINGER_S,
    MAX_TIME_S,
    add_arguments,
    parse_remap,
    progress_bar,
    run,
)

__all__ = [
    "CHECKPOINT_EVERY",
    "CONTROL_SUFFIXES",
    "HELP",
    "LINGER_S",
    "MAX_TIME_S",
    "MAX_UPLOAD_BYTES",
    "REESTIMATE_SUFFIX",
    "RecordingInfo",
    "ReplayController",
    "_Clock",
    "_IGNORABLE",
    "_SAFE_NAME",
    "_StatusRenamer",
    "_ignorable",
    "_info",
    "_last_part",
    "_unplayable",
    "add_arguments",
    "binary_size",
    "check_upload_size",
    "list_recordings",
    "parse_remap",
    "progress_bar",
    "reestimate_key",
    "remap_topic",
    "resolve_recording",
    "run",
    "safe_name",
    "shown_name",
    "validate_upload",
]
