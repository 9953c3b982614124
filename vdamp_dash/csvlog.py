"""Reading logged samples from CSV: ``t,velocity,torque`` plus any other columns.

A malformed file raises :class:`CsvError` naming the line and the column; nothing is guessed.
Rows are read in blocks so a file of hours at 1 kHz needs little memory. The text is UTF-8, with
or without a byte order mark (Excel's "CSV UTF-8"), separated by commas.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

REQUIRED = ("t", "velocity", "torque")


def number(x: float) -> str:
    """A number for a CSV cell: the shortest text that reads back as the same float
    (``repr``), so nothing the estimator computed is rounded away (a forgetting factor of
    0.99999999997 is not written as 1)."""
    return repr(float(x))


class CsvError(ValueError):
    """A malformed CSV file: the message names the file, line and column."""


@dataclass
class CsvBlock:
    """Up to ``block`` rows: the raw cells (for carrying columns through) and parsed numbers."""

    rows: list[list[str]]
    lines: list[int]
    t: np.ndarray
    velocity: np.ndarray
    torque: np.ndarray
    extra: dict[str, np.ndarray]


def _shown(cell: str) -> str:
    return repr(cell if len(cell) <= 40 else cell[:40] + "...")


def _number(cell: str, path: str, line: int, column: str) -> float:
    try:
        value = float(cell)
    except ValueError:
        raise CsvError(
            f"{path}: line {line}, column {column!r}: not a number: {_shown(cell)}"
        ) from None
    if math.isinf(value):
        raise CsvError(f"{path}: line {line}, column {column!r}: infinite value {cell!r}")
    return value


#: UTF-8 with or without a byte order mark
ENCODING = "utf-8-sig"


def _not_utf8(path: str) -> CsvError:
    """The error for a file that is not UTF-8, naming the first line that is not."""
    with open(path, "rb") as fh:
        head = fh.read(8)
        if head.startswith(b"\x89MCAP"):
            return CsvError(f"{path}: an MCAP recording, not CSV: name it .mcap to read it as one")
        head = head[:2]
        if head in (b"\xff\xfe", b"\xfe\xff"):
            return CsvError(f"{path}: line 1: UTF-16 text; save it as UTF-8 (Excel: CSV UTF-8)")
        fh.seek(0)
        for n, raw in enumerate(fh, 1):  # a UTF-8 sequence never holds a newline byte
            try:
                raw.decode(ENCODING if n == 1 else "utf-8")
            except UnicodeDecodeError as exc:
                return CsvError(
                    f"{path}: line {n}, byte {exc.start + 1}: not UTF-8 text "
                    f"({raw[exc.start : exc.start + 1]!r}; is it a CSV file, or Latin-1 text?)"
                )
    return CsvError(f"{path}: not UTF-8 text")


def _first_row(path: str, reader) -> list[str]:
    try:
        return _check_header(path, next(reader))
    except StopIteration:
        raise CsvError(
            f"{path}: the file is empty (expected a header with t,velocity,torque)"
        ) from None
    except UnicodeDecodeError:
        raise _not_utf8(path) from None
    except csv.Error as exc:
        raise CsvError(f"{path}: line 1: not a CSV file ({exc})") from None


def read_header(path: str) -> list[str]:
    with open(path, newline="", encoding=ENCODING) as fh:
        return _first_row(path, csv.reader(fh))


def _check_header(path: str, header: list[str]) -> list[str]:
    header = [h.strip() for h in header]
    missing = [c for c in REQUIRED if c not in header]
    if missing and len(header) == 1:
        seps = [sep for sep in (";", "\t", "|") if sep in header[0]]
        if seps:
            raise CsvError(
                f"{path}: line 1: the header has one column ({_shown(header[0])}): is the file "
                f"separated by {seps[0]!r} rather than ','?"
            )
    if missing:
        raise CsvError(
            f"{path}: line 1: the header lacks column(s) {', '.join(missing)} "
            f"(found: {', '.join(header[:12])})"
        )
    seen = set()
    for h in header:
        if h in seen:
            raise CsvError(f"{path}: line 1: column {h!r} appears twice")
        seen.add(h)
    return header


def read_blocks(
    path: str, block: int = 50_000, numeric: tuple[str, ...] = ()
) -> Iterator[tuple[list[str], CsvBlock]]:
    """Yield ``(header, block)``; ``numeric`` names extra columns to parse as numbers."""
    with open(path, newline="", encoding=ENCODING) as fh:
        reader = csv.reader(fh)
        header = _first_row(path, reader)
        idx = {c: header.index(c) for c in REQUIRED}
        extra_idx = {c: header.index(c) for c in numeric if c in header}
        width = len(header)
        rows: list[list[str]] = []
        lines: list[int] = []
        line = reader.line_num  # the last line read
        try:
            for row in reader:
                start, line = line + 1, reader.line_num  # a quoted field may span lines
                if not row or (len(row) == 1 and not row[0].strip()):
                    continue  # blank line
                if len(row) != width:
                    span = (
                        f" (the row runs to line {line}: a quote left open?)"
                        if line > start
                        else ""
                    )
                    raise CsvError(
                        f"{path}: line {start}: {len(row)} columns, the header has {width}{span}"
                    )
                rows.append(row)
                lines.append(start)
                if len(rows) >= block:
                    yield header, _parse(path, rows, lines, idx, extra_idx)
                    rows, lines = [], []
        except UnicodeDecodeError:
            raise _not_utf8(path) from None
        except csv.Error as exc:
            raise CsvError(f"{path}: line {line + 1}: {exc}") from None
        if rows:
            yield header, _parse(path, rows, lines, idx, extra_idx)


def _parse(path, rows, lines, idx, extra_idx) -> CsvBlock:
    wanted = {**idx, **extra_idx}
    cols = {c: np.empty(len(rows)) for c in wanted}
    try:
        for c, i in wanted.items():
            cols[c][:] = [float(r[i]) for r in rows]
        bad = any(np.isinf(cols[c]).any() for c in wanted)
    except ValueError:
        bad = True
    if bad:  # find and name the first bad cell
        for r, line in zip(rows, lines, strict=True):
            for c, i in wanted.items():
                _number(r[i], path, line, c)
    return CsvBlock(
        rows=rows,
        lines=lines,
        t=cols["t"],
        velocity=cols["velocity"],
        torque=cols["torque"],
        extra={c: cols[c] for c in extra_idx},
    )


def count_lines(path: str) -> int:
    """Cheap line count for a progress bar (bytes read in 1 MiB chunks)."""
    n = 0
    with open(path, "rb") as fh:
        while chunk := fh.read(1 << 20):
            n += chunk.count(b"\n")
    return n


def file_size(path: str) -> int:
    return os.path.getsize(path)
