"""Errors shared by the commands."""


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
