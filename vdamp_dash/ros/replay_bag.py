"""``vdamp replay BAG --topic T --device D``: a ROS 2 bag's JointStates republished as the
vdamp samples of device ``D`` (``vdamp/D/sample``), through the project's
:class:`vdamp_dash.live.publisher.DevicePublisher` as ``vdamp play-csv`` publishes a CSV log.

Each kept message (:func:`vdamp_dash.ros.bag.read_joint_states`) is one sample of every joint
asked for, published when its ``t`` comes (divided by ``--speed``; 0: as fast as possible),
with its ``stamp_ns``; a message without a position for a joint is published with position 0
for it (the estimator does not use the position). ``--start``/``--end`` select by ``t``;
``--loop`` starts over, ``seq`` continuing.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from typing import Any

import numpy as np
import zenoh

from vdamp_dash import wire
from vdamp_dash.errors import CliError
from vdamp_dash.live.publisher import DevicePublisher
from vdamp_dash.ros.bag import JointArrays
from vdamp_dash.ros.estimate import load

log = logging.getLogger("vdamp.replay")

#: how long the replay waits for a subscriber before its first sample, s (as play-csv)
SUBSCRIBER_WAIT_S = 2.0
_MAX_SLEEP = 0.05


def play(
    session: zenoh.Session,
    a: JointArrays,
    device: str,
    *,
    speed: float = 1.0,
    loop: bool = False,
    stop: threading.Event | None = None,
) -> dict[str, Any]:
    """Publish ``a`` as ``device``; returns the publisher's counts and ``loops``."""
    stop = stop or threading.Event()
    position = np.where(np.isfinite(a.position), a.position, 0.0)
    loops = 0
    with DevicePublisher(
        session,
        device,
        a.joints,
        service="replay",
        congestion_control=zenoh.CongestionControl.BLOCK,  # a file: lose nothing
    ) as pub:
        pub.wait_for_subscriber(SUBSCRIBER_WAIT_S, stop)
        span = float(a.t[-1] - a.t[0]) if a.t.size > 1 else 0.0
        step = span / (a.t.size - 1) if a.t.size > 1 else 0.0
        start = time.monotonic()
        base = 0.0
        while not stop.is_set():
            for i in range(a.t.size):
                if speed > 0:
                    deadline = start + (base + a.t[i] - a.t[0]) / speed
                    while (wait := deadline - time.monotonic()) > 0:
                        if stop.wait(min(wait, _MAX_SLEEP)):
                            break
                if stop.is_set():
                    break
                pub.source = f"message {int(a.seq[i])}"
                pub.publish(position[i], a.velocity[i], a.torque[i], stamp_ns=int(a.stamp_ns[i]))
            else:
                loops += 1
                if loop:
                    base += span + step
                    continue
            break
        pub.publish_status()
        return {**pub.counts, "loops": loops}


def run(args: argparse.Namespace) -> int:
    """The ``vdamp replay BAG`` command (the replay's own flags as for a recording)."""
    from vdamp_dash.live.service import settle, setup_logging, stop_on_signals
    from vdamp_dash.live.zenoh_conf import open_session

    setup_logging("info")
    devices = args.device or []
    if len(devices) != 1:
        raise CliError(
            f"{args.file}: a ROS 2 bag; name the one device to publish its joints as with --device D"
        )
    device = devices[0]
    try:
        wire.check_device(device)
    except wire.WireError as exc:
        raise CliError(f"--device {device!r}: {str(exc).partition(':')[2].strip()}") from None
    for flag in ("remap", "kind", "reestimate"):
        if getattr(args, flag, None):
            raise CliError(f"--{flag}: for vdamp recordings, not for a ROS 2 bag")
    if not args.speed >= 0 or args.speed == float("inf"):
        raise CliError(f"--speed {args.speed}: must be a finite number >= 0")
    for flag, value in (("--start", args.start), ("--end", args.end)):
        if value is not None and not value >= 0:
            raise CliError(f"{flag} {value}: must be >= 0 seconds")
    if args.start is not None and args.end is not None and args.end <= args.start:
        raise CliError(f"--end {args.end}: must be after --start {args.start}")
    a = load(args, args.file, progress=not args.no_progress)
    sel = np.ones(a.t.size, dtype=bool)
    if args.start is not None:
        sel &= a.t >= args.start
    if args.end is not None:
        sel &= a.t < args.end
    if not sel.any():
        raise CliError(
            f"--start/--end: no message in that span (the bag's t: 0 to {a.t[-1]:.1f} s)"
        )
    if not sel.all():
        a = JointArrays(
            a.names,
            a.t[sel],
            a.seq[sel],
            a.stamp_ns[sel],
            a.position[sel],
            a.velocity[sel],
            a.torque[sel],
            a.log_time[sel],
            a.messages,
            a.skipped,
            a.all_nan,
            a.zero_stamps,
        )
    for note in a.notes():
        print(f"note: {note}", file=sys.stderr)
    settle()
    stop = threading.Event()
    with open_session(args) as session, stop_on_signals(stop):
        counts = play(session, a, device, speed=args.speed, loop=args.loop, stop=stop)
    log.info(
        "published %d samples of %s as %s (%d rejected)",
        counts["published"],
        ", ".join(a.names),
        device,
        counts["rejected"],
    )
    return 0
