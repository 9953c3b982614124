"""``vdamp play-csv FILE --device D``: stream a logged CSV on Zenoh as device D, in real time.

FILE has a header with ``t,velocity,torque`` (s, rad/s, N m) and optionally ``position``,
``normal_force`` and ``damping_ref`` columns (other columns are ignored); each row becomes one
sample on ``vdamp/D/sample``, published when its ``t`` comes (relative to the first row, divided
by ``--speed``), so the estimator and the dashboard see the device as it was recorded. Without a
``position`` column the position is the integral of the velocity (trapezoids, from 0, over the
rows whose velocity the wire accepts: one bad cell must not carry the position out of bounds
for every row after it), taken back by whole turns when it would leave the wire's bounds
(``wire.LIMIT_MOTION`` rad).

The file is checked before anything is published (errors name the line and the column: see
:mod:`vdamp_dash.csvlog`; ``t`` must not go back, and the rows may span at most
:data:`MAX_SPAN_S`). With ``--loop`` it starts over after the last
row, one typical row interval later, with ``seq`` continuing. Rows whose values break the wire
contract (NaN, out of range) are not published but counted as ``rejected`` (their ``seq`` is
skipped, so the estimator sees a gap). Timing follows ``vdamp sim``: absolute deadlines,
``late`` beyond half a row interval, rows skipped (``dropped``) when more than
:data:`vdamp_dash.live.sim_service.MAX_BEHIND` behind.
"""

from __future__ import annotations

import argparse
import logging
import math
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from vdamp_dash import wire
from vdamp_dash.csvlog import CsvError, read_blocks
from vdamp_dash.errors import NOT_A_FILE, CliError, special_file
from vdamp_dash.live.publisher import DevicePublisher
from vdamp_dash.live.service import settle, setup_logging, stop_on_signals
from vdamp_dash.live.sim_service import LATE_FRACTION, MAX_BEHIND
from vdamp_dash.live.zenoh_conf import add_zenoh_arguments, open_session

HELP = "stream a logged CSV (t,velocity,torque[,position,normal_force,damping_ref]) on Zenoh"

log = logging.getLogger("vdamp.play-csv")

#: optional columns published as the sample fields of the same name
OPTIONAL_COLUMNS = ("position", "normal_force", "damping_ref")
_MAX_SLEEP = 0.05
#: the longest span of a file's times (s): about 30 years, so that stamps stay int64 ns
MAX_SPAN_S = 1e9
#: ``--speed`` bounds: the slowest keeps a pass of MAX_SPAN_S within int64 ns too
SPEED_RANGE = (1e-3, 1000.0)
#: how long the stream waits for a subscriber (an estimator, dashboard or recorder already
#: running) before its first row, s: without it, the first rows could go out before Zenoh has
#: set up the routes to them, and be lost (nobody subscribed: it starts after this wait)
SUBSCRIBER_WAIT_S = 2.0


@dataclass(frozen=True)
class CsvInfo:
    """What the check of a file found."""

    rows: int
    t0: float
    t1: float
    #: typical interval between rows (median), s
    interval: float
    columns: tuple[str, ...]
    #: the longest interval between two rows (s) and the line of the row after it
    longest_gap: tuple[float, int] = (0.0, 0)

    @property
    def period(self) -> float:
        """Duration of one pass, including the interval before the first row comes again."""
        return self.t1 - self.t0 + self.interval


def check_csv(path: str) -> CsvInfo:
    """Read the whole file once; :class:`CsvError` names the first bad line and column."""
    rows = 0
    t0 = t1 = math.nan
    last = -math.inf
    gaps: list[np.ndarray] = []
    longest = (0.0, 0)
    columns: tuple[str, ...] = ()
    for header, block in read_blocks(path, numeric=OPTIONAL_COLUMNS):
        columns = tuple(c for c in OPTIONAL_COLUMNS if c in header)
        t = block.t
        bad = ~np.isfinite(t)
        if bad.any():
            i = int(np.argmax(bad))
            raise CsvError(
                f"{path}: line {block.lines[i]}, column 't': {float(t[i])!r} is not a time"
            )
        prev = np.concatenate(([last], t[:-1]))
        back = t < prev
        if back.any():
            i = int(np.argmax(back))
            raise CsvError(
                f"{path}: line {block.lines[i]}, column 't': time goes back "
                f"({float(t[i])!r} after {float(prev[i])!r}); rows must be in time order"
            )
        if rows == 0:
            t0 = float(t[0])
        with np.errstate(over="ignore"):
            span = t - t0
        far = ~(span <= MAX_SPAN_S)  # (also an overflow to inf)
        if far.any():
            i = int(np.argmax(far))
            raise CsvError(
                f"{path}: line {block.lines[i]}, column 't': {float(t[i])!r} is more than "
                f"{MAX_SPAN_S:g} s after the first row's {t0!r}"
            )
        gap = np.diff(np.concatenate(([last], t)) if rows else t)
        if gap.size and float(gap.max()) > longest[0]:
            k = int(np.argmax(gap))
            longest = (float(gap[k]), block.lines[k + (1 if rows == 0 else 0)])
        gaps.append(gap)
        rows += t.shape[0]
        last = t1 = float(t[-1])
    if rows == 0:
        raise CsvError(f"{path}: no rows after the header")
    d = np.concatenate(gaps)
    d = d[d > 0]
    interval = float(np.median(d)) if d.size else 1e-3
    return CsvInfo(rows, t0, t1, interval, columns, longest)


def _rows(path: str) -> Iterator[tuple[int, float, float, float, dict[str, float]]]:
    """``(line, t, velocity, torque, optional columns)`` per row, position integrated if
    missing."""
    position = 0.0
    t_prev = v_prev = None
    for header, block in read_blocks(path, numeric=OPTIONAL_COLUMNS):
        have = [c for c in OPTIONAL_COLUMNS if c in header]
        extra_cols = [block.extra[c].tolist() for c in have]
        for i, (line, t, v, tau) in enumerate(
            zip(
                block.lines,
                block.t.tolist(),
                block.velocity.tolist(),
                block.torque.tolist(),
                strict=True,
            )
        ):
            extra = {c: col[i] for c, col in zip(have, extra_cols, strict=True)}
            if "position" not in extra:
                if abs(v) <= wire.LIMIT_MOTION:  # (False for NaN): else the row is rejected
                    if t_prev is not None:
                        position += 0.5 * (v + v_prev) * (t - t_prev)
                        if abs(position) > wire.LIMIT_MOTION:  # the same angle, in bounds
                            position = math.remainder(position, 2 * math.pi)
                    t_prev, v_prev = t, v
                extra["position"] = position
            yield line, t, v, tau, extra


def play(
    session: zenoh.Session,
    path: str,
    device: str,
    *,
    loop: bool = False,
    speed: float = 1.0,
    stop: threading.Event | None = None,
    info: CsvInfo | None = None,
) -> dict[str, Any]:
    """Stream ``path`` as ``device`` until its end (or for ever with ``loop``) or ``stop``.

    Returns the publisher's final counts (``published``, ``rejected``, ``late``, ...);
    ``loops`` counts the passes through the whole file (a pass stopped part-way is not one).
    """
    stop = stop or threading.Event()
    info = info or check_csv(path)
    counts = {"late": 0, "dropped": 0, "loops": 0}

    def status_fields() -> dict[str, Any]:
        return {
            "counts": dict(counts),
            "extra": {"file": path, "rows": info.rows, "speed": speed, "loop": loop},
        }

    late_ns = LATE_FRACTION * info.interval / speed * 1e9
    behind_ns = MAX_BEHIND * 1e9
    with DevicePublisher(
        session,
        device,
        1,
        service="play-csv",
        status_fields=status_fields,
        congestion_control=zenoh.CongestionControl.BLOCK,  # a file: lose nothing
    ) as pub:
        log.info(
            "%s: %s%s (x%g) as device %s%s",
            path,
            _count(info.rows, "row"),
            f", {info.t1 - info.t0:.1f} s at about {1 / info.interval:.0f} Hz"
            if info.rows > 1
            else "",
            speed,
            device,
            ", looping" if loop else "",
        )
        gap, line = info.longest_gap
        if gap > max(1.0, 10 * info.interval):
            log.warning(
                "%s: line %d comes %.4g s after the row before it: nothing is published "
                "for %.4g s there", path, line, gap, gap / speed,
            )  # fmt: skip
        if not pub.wait_for_subscriber(SUBSCRIBER_WAIT_S, stop):
            log.info("no subscriber after %g s: streaming anyway", SUBSCRIBER_WAIT_S)
        start = time.monotonic_ns()
        wall0 = time.time_ns()
        p = 0
        while not stop.is_set():
            base = p * info.period
            completed = True
            for line, t, v, tau, extra in _rows(path):
                offset = round((t - info.t0 + base) / speed * 1e9)
                deadline = start + offset
                now = time.monotonic_ns()
                while now < deadline:
                    wait = (deadline - now) / 1e9
                    if wait > _MAX_SLEEP:
                        if stop.wait(_MAX_SLEEP):
                            break
                    else:
                        time.sleep(wait)
                    now = time.monotonic_ns()
                if stop.is_set():
                    completed = False
                    break
                if now - deadline > behind_ns:
                    pub.skip(1)
                    counts["dropped"] += 1
                    continue
                if now - deadline > late_ns:
                    counts["late"] += 1
                pub.source = f"{path} line {line}"  # named if the wire rejects the row
                pub.publish(
                    extra["position"],
                    v,
                    tau,
                    extra.get("normal_force"),
                    extra.get("damping_ref"),
                    wall0 + offset,
                )
            if not completed:  # stopped during a pass: not a loop done
                break
            p += 1
            counts["loops"] = p
            if not loop:
                break
        pub.publish_status()
        return {**pub.counts, **counts}


def _count(n: int, word: str) -> str:
    """``1 row``, ``2 rows``."""
    return f"{n:,} {word}{'' if n == 1 else 's'}"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="CSV with a header including t,velocity,torque")
    parser.add_argument("--device", required=True, help="device name D to publish as")
    parser.add_argument("--loop", action="store_true", help="start over after the last row")
    parser.add_argument(
        "--speed",
        type=float,
        default=1.0,
        help="playback speed, 0.001 to 1000 (2: twice as fast; default 1). The CSV streams as a "
        "device does, with its timing: vdamp estimate FILE estimates a log as fast as possible",
    )
    parser.add_argument(
        "--log-level",
        default="info",
        choices=("debug", "info", "warning", "error"),
        help="least severe log messages shown, on stderr (default info)",
    )
    add_zenoh_arguments(parser)


def run(args: argparse.Namespace) -> int:
    setup_logging(args.log_level)
    try:
        wire.check_device(args.device)
    except wire.WireError as exc:
        raise CliError(f"--device {args.device!r}: {str(exc).partition(':')[2].strip()}") from None
    lo, hi = SPEED_RANGE
    if not (math.isfinite(args.speed) and lo <= args.speed <= hi):
        hint = ""
        if args.speed == 0:  # vdamp replay's "as fast as possible"
            hint = (
                "; a CSV streams as a device does, with its timing (vdamp estimate FILE "
                "estimates it as fast as possible)"
            )
        raise CliError(f"--speed {args.speed}: must be in [{lo:g}, {hi:g}]{hint}")
    if special_file(args.file):  # (it is read twice: checked, then played)
        raise CliError(f"{args.file}: {NOT_A_FILE}")
    try:
        info = check_csv(args.file)
    except FileNotFoundError:
        raise CliError(f"{args.file}: no such file") from None
    except IsADirectoryError:
        raise CliError(f"{args.file}: is a directory") from None
    except (CsvError, OSError) as exc:
        raise CliError(str(exc)) from None
    settle()
    stop = threading.Event()
    with open_session(args) as session, stop_on_signals(stop):
        try:
            counts = play(
                session,
                args.file,
                args.device,
                loop=args.loop,
                speed=args.speed,
                stop=stop,
                info=info,
            )
        except (CsvError, OSError) as exc:  # the file changed or vanished while playing
            raise CliError(str(exc)) from None
    log.info(
        "published %s (%d rejected, %d late, %d dropped)",
        _count(counts["published"], "sample"),
        counts["rejected"],
        counts["late"],
        counts["dropped"],
    )
    return 0
