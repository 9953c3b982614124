"""``vdamp replay``: republish a recording on Zenoh with its recorded timing (and re-estimate it).

The command around :class:`~vdamp_dash.recording.player.ReplayController`: its flags, the
checks of ``--start``/``--end``/``--speed``/``--device``/``--remap``, a progress bar, and a ROS 2
bag handed to :mod:`vdamp_dash.ros.replay_bag`.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Iterable
from typing import Any

from estimator import EstimatorParams
from vdamp_dash import wire
from vdamp_dash.errors import CliError, recording_error
from vdamp_dash.recording.format import RecordingError
from vdamp_dash.recording.player import REESTIMATE_SUFFIX, ReplayController
from vdamp_dash.recording.reader import open_recording
from vdamp_dash.recording.repair import problem_note

HELP = "replay an MCAP recording on Zenoh with its recorded timing (and re-estimate it)"


#: how long ``vdamp replay`` keeps its session open after the last message (s)
LINGER_S = 1.0
#: the largest ``--start``/``--end`` (s): about 30 years, within int64 nanoseconds
MAX_TIME_S = 1e9


def progress_bar(start: float, end: float, loop: bool, disable: bool = False) -> Any:
    """The replay's progress bar: session time from ``start`` to ``end`` (s), its time remaining
    reckoned from what this replay has played (tqdm's ``initial``: a replay from 30 s does not
    count the first 30 s as played in no time); a loop has no end, so its bar counts passes."""
    from tqdm import tqdm

    timing = "{postfix} [{elapsed}]" if loop else " [{elapsed}<{remaining}]"
    return tqdm(
        total=round(end, 1),
        initial=round(start, 1),
        unit="s",
        bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} s" + timing,  # postfix: ", pass 1"
        postfix="pass 1" if loop else None,
        disable=disable,
        file=sys.stderr,
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from vdamp_dash.estimator_flags import add_estimator_arguments
    from vdamp_dash.live.zenoh_conf import add_zenoh_arguments

    parser.add_argument("file", help="an MCAP recording (vdamp record)")
    parser.add_argument(
        "--speed",
        type=float,
        default=1.0,
        metavar="X",
        help="replay speed: 1 real time (default), 10 ten times faster, 0 as fast as possible",
    )
    parser.add_argument("--loop", action="store_true", help="start again at the end")
    parser.add_argument(
        "--start",
        type=float,
        default=None,
        metavar="S",
        help="start S s after the recording's start",
    )
    parser.add_argument(
        "--end", type=float, default=None, metavar="S", help="stop S s after the recording's start"
    )
    parser.add_argument(
        "--reestimate",
        action="store_true",
        help="also re-estimate the samples and publish on vdamp/D/reestimate (with the recorded "
        "parameters and state, or with the estimator flags below)",
    )
    parser.add_argument(
        "--device",
        action="append",
        metavar="D",
        default=None,
        help="replay only this device (repeatable)",
    )
    parser.add_argument(
        "--remap",
        action="append",
        metavar="D=NEW",
        default=None,
        help="publish device D as NEW (repeatable), so the replay does not mix with a live "
        "device D; like ros2 bag play --remap",
    )
    parser.add_argument(
        "--kind",
        action="append",
        choices=[*wire.KINDS, "reestimate"],
        default=None,
        help="publish only this kind of message (repeatable; default all; the re-estimates "
        "of --reestimate are the kind reestimate)",
    )
    parser.add_argument(
        "--with-control",
        action="store_true",
        help="also publish the recorded references, estimator configs and excitation (default: "
        "none, so that a recording never drives a live device)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_zenoh_arguments(parser)
    add_estimator_arguments(parser)
    from vdamp_dash.ros.estimate import add_bag_arguments  # issue 23: ROS 2 bags

    add_bag_arguments(parser)


def parse_remap(items: Iterable[str]) -> dict[str, str]:
    """``["rig1=rig1-replay", ...]`` as a dict; CliError naming the bad ``--remap``."""
    out: dict[str, str] = {}
    for item in items:
        old, sep, new = item.partition("=")
        if not sep:
            raise CliError(f"--remap {item!r}: expected D=NEW, e.g. rig1=rig1-replay")
        for name in (old, new):
            try:
                wire.check_device(name)
            except wire.WireError as exc:
                raise CliError(f"--remap {item!r}: {exc}") from None
        if old in out and out[old] != new:
            raise CliError(f"--remap {item!r}: {old} is already remapped to {out[old]}")
        out[old] = new
    return out


def run(args: argparse.Namespace) -> int:
    from vdamp_dash.ros import bag

    if bag.is_bag(args.file):  # issue 23: a ROS 2 bag's JointStates as vdamp samples
        from vdamp_dash.ros import replay_bag

        return replay_bag.run(args)
    from vdamp_dash.estimator_flags import explicit_changes, params_from_args
    from vdamp_dash.live.zenoh_conf import open_session

    if not args.speed >= 0 or args.speed == float("inf"):
        raise CliError(f"--speed {args.speed}: must be a finite number >= 0")
    for flag, value in (("--start", args.start), ("--end", args.end)):
        if value is not None and not 0 <= value <= MAX_TIME_S:
            raise CliError(f"{flag} {value}: must be in [0, {MAX_TIME_S:g}] seconds")
    # (in whole ns, as the range is played: --end 1e-10 is the start too)
    start_ns = round((args.start or 0.0) * 1e9)
    if args.end is not None and round(args.end * 1e9) <= start_ns:
        after = f"--start {args.start}" if args.start is not None else "the start of the recording"
        raise CliError(f"--end {args.end}: must be after {after}")
    try:
        rec = open_recording(args.file)
    except RecordingError as exc:
        raise recording_error(
            exc,
            "vdamp replay plays MCAP recordings; vdamp play-csv FILE --device D streams a CSV "
            "log as a device",
        ) from None
    rec.close()
    if rec.problem:
        print(problem_note(rec, args.file), file=sys.stderr)
    if args.start is not None and args.start > rec.duration_s:
        raise CliError(f"--start {args.start}: the recording lasts {rec.duration_s:.1f} s")
    in_file = rec.devices
    for d in args.device or ():
        if d not in in_file:
            raise CliError(
                f"--device {d}: no messages of it in {rec.name} "
                f"(devices with messages: {', '.join(in_file) or 'none'})"
            )
    remap = parse_remap(args.remap or [])
    played = set(args.device or in_file)
    targets: dict[str, str] = {}
    for old, new in remap.items():
        if old not in played:
            continue
        twin = targets.setdefault(new, old)
        if twin != old:
            raise CliError(
                f"--remap {old}={new}: {twin} is remapped to {new} already; two devices on one "
                "name would mix their messages"
            )
        if new in played and new not in remap:
            raise CliError(
                f"--remap {old}={new}: {new} is a device of {rec.name} too, replayed under its "
                f"own name; the two would mix their messages (remap {new} as well, or pick "
                "another name)"
            )
    for old in remap:
        if old not in in_file:
            print(
                f"warning: --remap {old}={remap[old]}: {old} names no device of {rec.name} "
                f"(its devices: {', '.join(in_file) or 'none'}); nothing is remapped by it",
                file=sys.stderr,
            )
    reest: bool | EstimatorParams | None = True if args.reestimate else None
    explicit = explicit_changes(args)
    if explicit:  # checked with or without --reestimate, so a wrong value is never ignored
        try:
            params = params_from_args(args)
        except ValueError as exc:
            raise CliError(str(exc)) from None
        if not args.reestimate:
            flags = ", ".join("--" + name.replace("_", "-") for name in explicit)
            raise CliError(
                f"{flags}: estimator parameters apply to re-estimation only; "
                "add --reestimate to re-estimate the samples with them"
            )
        reest = params
    if args.reestimate and args.kind and REESTIMATE_SUFFIX not in args.kind:
        kinds = " ".join(f"--kind {k}" for k in args.kind)
        raise CliError(
            f"--reestimate: {kinds} publishes no re-estimates; add --kind {REESTIMATE_SUFFIX}"
        )
    stop = threading.Event()
    from vdamp_dash.live.service import stop_on_signals

    with stop_on_signals(stop), open_session(args) as session:
        with ReplayController(
            session,
            reestimate=reest,
            kinds=args.kind,
            devices=args.device,
            remap=remap,
            with_control=args.with_control,
        ) as ctl:
            ctl.load(args.file)
            for topic, why in ctl.unplayable.items():
                print(f"{rec.name}: topic {topic!r} not replayed: {why}", file=sys.stderr)
            ctl.speed = args.speed
            ctl.loop = args.loop
            if args.start is not None or args.end is not None:
                ctl.set_range(args.start, args.end)
            end = min(args.end, ctl.duration_s) if args.end is not None else ctl.duration_s
            start = min(args.start or 0.0, end)
            began = time.monotonic()
            ctl.play()
            with progress_bar(start, end, args.loop, args.no_progress) as bar:
                while not stop.is_set():
                    done = ctl.wait(0.2)
                    pos = min(ctl.position_s, end)
                    if args.loop:
                        bar.set_postfix_str(f"pass {ctl.passes}", refresh=False)
                    bar.n = round(pos, 1)
                    bar.refresh()
                    if done:
                        break
            elapsed = time.monotonic() - began
            if not stop.is_set():
                # Zenoh sends what its queue still holds while the session is open; closing
                # it at once lost the last few hundred messages of a fast replay
                stop.wait(LINGER_S)
            if ctl.error:
                print(f"vdamp: error: {ctl.error}", file=sys.stderr)
                return 1
            print(
                f"replayed {ctl.published:,} messages"
                + (f" and {ctl.reestimated:,} re-estimates" if reest else "")
                + f" in {elapsed:.1f} s",
                file=sys.stderr,
            )
    return 0
