"""Moved: ``vdamp record`` and :class:`Recorder` are :mod:`vdamp_dash.recording.recorder`.

This re-exports its names for the code and docs that import them from here. (A package rather
than a ``recorder.py`` beside the moved file, so that git sees the move as a rename and carries
edits made to the old file over to the new one when branches merge.)
"""

from __future__ import annotations

from vdamp_dash.recording.recorder import (
    DEFAULT_FOLDER,
    EXTRA_SUFFIXES,
    FOLDER_ENV,
    HELP,
    QUEUE_BYTES,
    QUEUE_SIZE,
    STATE_KEY,
    STATE_TIMEOUT_S,
    Recorder,
    RecorderError,
    RecorderStats,
    add_arguments,
    check_folder,
    file_name,
    recorded_key,
    recordings_folder,
    run,
)

__all__ = [
    "DEFAULT_FOLDER",
    "EXTRA_SUFFIXES",
    "FOLDER_ENV",
    "HELP",
    "QUEUE_BYTES",
    "QUEUE_SIZE",
    "STATE_KEY",
    "STATE_TIMEOUT_S",
    "Recorder",
    "RecorderError",
    "RecorderStats",
    "add_arguments",
    "check_folder",
    "file_name",
    "recorded_key",
    "recordings_folder",
    "run",
]
