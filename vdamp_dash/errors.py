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


def os_message(exc: OSError, path: str | os.PathLike[str]) -> str:
    """``PATH: why`` for an OSError met while writing ``path``, in words for the cases the
    system's own say badly: a part of the path that is a file (``Not a directory``, or ``File
    exists`` when the folder was to be made) names that file."""
    if isinstance(exc, NotADirectoryError | FileExistsError):
        part = os.path.abspath(exc.filename or path)
        while part != os.path.dirname(part) and not os.path.exists(part):
            part = os.path.dirname(part)
        if os.path.exists(part) and not os.path.isdir(part):
            if part == os.path.abspath(path):
                return f"{os.fspath(path)}: is a file, not a folder"
            return f"{os.fspath(path)}: {part} is a file, not a folder"
    return f"{os.fspath(exc.filename or path)}: {exc.strerror or exc}"


class CliError(Exception):
    """An error the user can fix: printed as ``vdamp: error: ...`` with exit code 2, no traceback."""


def recording_error(exc: Exception, csv_hint: str) -> CliError:
    """The :class:`CliError` of a file that cannot be read as a recording
    (:class:`vdamp_dash.recording.format.RecordingError`), with ``csv_hint``, the command's own advice,
    when the file is a CSV log."""
    msg = str(exc)
    if getattr(exc, "looks_like_csv", False):
        msg = f"{msg}; {csv_hint}"
    return CliError(msg)
