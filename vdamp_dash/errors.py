"""Errors shared by the commands."""

import os
import stat

#: why a pipe, FIFO or device cannot be an input file
NOT_A_FILE = (
    "is a pipe or a device, not a file (the commands read their input more than once, and a "
    "pipe never ends until its writer closes it): save it to a file first"
)


def special_file(path: str) -> bool:
    """Whether ``path`` exists and is not a regular file or a folder (a pipe, FIFO, device):
    checked before opening it, which for a FIFO without a writer waits for ever."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return False  # (missing or unreadable: the opening says so)
    return not (stat.S_ISREG(mode) or stat.S_ISDIR(mode))


class CliError(Exception):
    """An error the user can fix: printed as ``vdamp: error: ...`` with exit code 2, no traceback."""


def recording_error(exc: Exception, csv_hint: str) -> CliError:
    """The :class:`CliError` of a file that cannot be read as a recording
    (:class:`vdamp_dash.mcap_io.RecordingError`), with ``csv_hint``, the command's own advice,
    when the file is a CSV log."""
    msg = str(exc)
    if getattr(exc, "looks_like_csv", False):
        msg = f"{msg}; {csv_hint}"
    return CliError(msg)
