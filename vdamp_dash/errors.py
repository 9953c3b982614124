"""Errors shared by the commands."""


class CliError(Exception):
    """An error the user can fix: printed as ``vdamp: error: ...`` with exit code 2, no traceback."""
