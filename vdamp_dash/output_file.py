"""Writing an output file so that a failed run never leaves a half-written one behind.

:func:`replacing` writes to a temporary file next to the output and renames it over the output
when the writing succeeded (an existing output survives a failed run). What the user named is
respected:

- a symlink stays a link: the file it points to is written (``os.path.realpath``);
- an existing output that is not a regular file (``/dev/null``, a FIFO, a terminal) is written
  directly, never replaced (there is nothing to rename over, and a failed run may have written
  part of its output to it);
- the file gets the mode of the file it replaces, or ``0o666 & ~umask`` for a new one (as
  ``open`` gives), not the ``0o600`` of a temporary file;
- errors name the path the user gave, not the temporary file.
"""

from __future__ import annotations

import errno
import os
import stat
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from vdamp_dash.errors import CliError


def _umask() -> int:
    """The process's umask (Linux reports it in /proc; elsewhere set and restored)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _named(exc: OSError, path: str) -> OSError:
    """``exc`` with ``path`` as its file name (the temporary file's name means nothing to users)."""
    return OSError(exc.errno, exc.strerror or str(exc), path)


def resolve(path: str) -> tuple[str, os.stat_result | None]:
    """The file to write for ``path`` (a symlink's target) and its status (None: it does not
    exist yet). Raises OSError naming ``path`` if it is a folder or cannot be looked at."""
    target = os.path.realpath(path) if os.path.islink(path) else path
    try:
        st: os.stat_result | None = os.stat(target)
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise _named(exc, path) from None
    if st is not None and stat.S_ISDIR(st.st_mode):
        raise OSError(errno.EISDIR, "is a folder, not a file", path)
    return target, st


def new_mode(st: os.stat_result | None) -> int:
    """The mode of a file replacing one with status ``st`` (its mode), or of a new one
    (``0o666 & ~umask``, as ``open`` gives)."""
    return stat.S_IMODE(st.st_mode) if st is not None else 0o666 & ~_umask()


@contextmanager
def replacing(
    path: str, *, encoding: str = "utf-8", newline: str = "", binary: bool = False
) -> Iterator[Any]:
    """A text file (``binary``: a binary one) to write ``path`` with; ``path`` is replaced when
    the block ends without error.

    Raises OSError naming ``path`` (a missing folder, no permission, ``path`` is a folder).
    """
    how: dict[str, Any] = {} if binary else {"encoding": encoding, "newline": newline}
    mode = "wb" if binary else "w"
    target, st = resolve(path)
    if st is not None and not stat.S_ISREG(st.st_mode):  # a device, a FIFO, a socket...
        try:
            fh = open(target, mode, **how)
        except OSError as exc:
            raise _named(exc, path) from None
        with fh:
            yield fh
        return
    try:
        fd, tmp = tempfile.mkstemp(
            prefix=f".{os.path.basename(target)}-",
            suffix=".part",
            dir=os.path.dirname(target) or ".",
        )
    except OSError as exc:
        raise _named(exc, path) from None
    try:
        with os.fdopen(fd, mode, **how) as fh:
            os.fchmod(fd, new_mode(st))
            if st is not None and (st.st_uid, st.st_gid) != (os.geteuid(), os.getegid()):
                try:  # root replacing another user's file keeps it theirs
                    os.fchown(fd, st.st_uid, st.st_gid)
                except OSError:
                    pass
            yield fh
        try:
            os.replace(tmp, target)
        except OSError as exc:
            raise _named(exc, path) from None
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


@contextmanager
def writing(path: str) -> Iterator[None]:
    """Turn an ``OSError`` while writing ``path`` into a CliError naming the file and why
    (``cannot write DIR/summary.csv: No space left on device``)."""
    try:
        yield
    except OSError as exc:
        raise CliError(f"cannot write {path}: {exc.strerror or exc}") from None
