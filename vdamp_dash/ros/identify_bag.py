"""``vdamp identify BAG --topic T --normal-force-topic F``: the friction model from a ROS 2 bag.

The identification (eq. 23) needs velocity, normal force and dissipation torque. A JointState
gives velocity and torque (``effort`` times ``--torque-sign``) of the joint asked for
(``--joint NAME|INDEX``); the normal force comes from another topic of the same bag (or a
pseudo-joint of the same one), aligned to each JointState sample by time
(:mod:`vdamp_dash.ros.force`). The arrays of the samples that have a force are then fitted and
printed by :func:`vdamp_dash.identify_cmd.fit_and_print` (called on what
:func:`friction_inputs` returns), exactly as those of a vdamp recording
with ``normal_force`` are (``tests/test_ros_identify.py``). Without ``--normal-force-topic``
the command is refused with the reason and the flag.
"""

from __future__ import annotations

import argparse
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from vdamp_dash.errors import CliError
from vdamp_dash.ros import bag, cdr, force
from vdamp_dash.ros.estimate import bag_topic

#: how to give the force, said where it is missing
HOW = (
    "name the topic that logs the damper's normal force (N) in the same bag with "
    "--normal-force-topic TOPIC: a std_msgs/msg/Float64, a std_msgs/msg/Float64MultiArray "
    "(--normal-force-index N, default 0) or a sensor_msgs/msg/JointState (the effort of "
    "--normal-force-joint NAME, e.g. a pseudo-joint on /joint_states)"
)
#: the flags' defaults (None in the parser, so that a flag given for a recording is seen)
TOLERANCE_S = 0.05
CLOCKS = ("stamp", "log")


def add_force_arguments(parser: argparse.ArgumentParser) -> None:
    """``--normal-force-topic``, ``-index``, ``-joint``, ``-tolerance``, ``-clock``."""
    parser.add_argument(
        "--normal-force-topic",
        default=None,
        metavar="TOPIC",
        help="ROS 2 bag input: the topic of the damper's normal force (N): std_msgs/Float64, "
        "std_msgs/Float64MultiArray or sensor_msgs/JointState (may be --topic itself)",
    )
    parser.add_argument(
        "--normal-force-index",
        type=int,
        default=None,
        metavar="N",
        help="ROS 2 bag input: the force is data[N] of a Float64MultiArray (default 0)",
    )
    parser.add_argument(
        "--normal-force-joint",
        default=None,
        metavar="NAME",
        help="ROS 2 bag input: the force is the effort of joint NAME of a JointState",
    )
    parser.add_argument(
        "--normal-force-tolerance",
        type=float,
        default=None,
        metavar="S",
        help="ROS 2 bag input: each sample takes the latest force at or before it, at most S "
        f"seconds older (default {TOLERANCE_S:g}); samples without one are skipped and counted",
    )
    parser.add_argument(
        "--normal-force-clock",
        choices=CLOCKS,
        default=None,
        help="ROS 2 bag input: align by header.stamp (log time where a message has none or a "
        "zero stamp; default) or by the log time of both topics",
    )


_FLAGS = ("topic", "index", "joint", "tolerance", "clock")


def refuse_force_flags(args: argparse.Namespace) -> None:
    """CliError for a ``--normal-force-*`` flag given with a vdamp recording."""
    for name in _FLAGS:
        if getattr(args, f"normal_force_{name}", None) is not None:
            raise CliError(
                f"--normal-force-{name}: for ROS 2 bags; the samples of a vdamp recording carry "
                "their normal_force"
            )


def source_of(args: argparse.Namespace) -> force.ForceSource | None:
    """The force source the flags give (None without ``--normal-force-topic``)."""
    if args.normal_force_topic is None:
        for name in _FLAGS[1:]:
            if getattr(args, f"normal_force_{name}", None) is not None:
                raise CliError(f"--normal-force-{name}: needs --normal-force-topic TOPIC")
        return None
    tol = TOLERANCE_S if args.normal_force_tolerance is None else args.normal_force_tolerance
    try:
        return force.ForceSource(
            args.normal_force_topic, args.normal_force_index, args.normal_force_joint, tol
        )
    except force.ForceError as exc:
        raise CliError(str(exc)) from None


def _checked(path: str, reader: Any, topic: str, types: tuple[str, ...], flag: str) -> Any:
    """The topic's info, or BagError naming the bag's topics and types."""
    info = reader.topics.get(topic)
    if info is None:
        raise bag.BagError(
            f"{path}: no topic {topic} ({flag}); its topics: {bag.describe_topics(reader)}"
        )
    if info.msgtype not in types:
        raise bag.BagError(
            f"{path}: topic {topic} ({flag}) is {info.msgtype or 'of several types'}, not "
            f"{' or '.join(types)} (its topics: {bag.describe_topics(reader)})"
        )
    return info


def refusal(path: str, topic: str) -> CliError:
    """The error of a bag given without a force source: the reason and the flag, and the
    bag's topics that could hold the force."""
    try:
        reader = bag.open_reader(path)
        try:
            info = _checked(path, reader, topic, (bag.JOINT_STATE,), "--topic")
            candidates = [
                f"{name} ({i.msgtype})"
                for name, i in sorted(reader.topics.items())
                if i.msgtype in force.TYPES and name != topic
            ]
        finally:
            reader.close()
    except bag.BagError as exc:
        return CliError(str(exc))
    return CliError(
        f"{path}: {topic} has {info.msgcount:,} JointState messages, but a JointState carries "
        "no normal force and the identification (eq. 23) needs the damper's normal force at "
        f"constant levels; {HOW}"
        + (f" (topics of those types in this bag: {', '.join(candidates)})" if candidates else "")
    )


@dataclass
class FrictionInputs:
    """One joint's samples that have a normal force, as arrays of the kept samples."""

    joint: str
    t: npt.NDArray[np.float64]
    stamp_ns: npt.NDArray[np.int64]
    velocity: npt.NDArray[np.float64]
    force: npt.NDArray[np.float64]
    torque: npt.NDArray[np.float64]
    samples: bag.JointArrays
    source: force.ForceSource
    series: force.ForceSeries
    skipped: Counter[str]

    def notes(self) -> list[str]:
        out = [*self.samples.notes(), *self.series.notes()]
        if self.skipped:
            n = sum(self.skipped.values())
            top = "; ".join(f"{r} ({k:,})" for r, k in self.skipped.most_common())
            out.append(f"skipped {n:,} of {self.samples.t.size:,} samples without a force: {top}")
        return out


def _read(
    reader: Any, topics: list[str], progress: bool
) -> dict[str, tuple[list[bytes], list[int]]]:
    """The payloads and log times of ``topics``, in one pass over the bag."""
    from tqdm import tqdm

    out: dict[str, tuple[list[bytes], list[int]]] = {t: ([], []) for t in topics}
    conns = [c for t in topics for c in reader.topics[t].connections]
    total = sum(reader.topics[t].msgcount for t in topics)
    with tqdm(total=total, unit="msg", disable=not progress, delay=1.0, leave=False) as bar:
        for conn, log_time, data in reader.messages(conns):
            payloads, times = out[conn.topic]
            payloads.append(bytes(data))
            times.append(log_time)
            bar.update()
    return out


def _first_names(payloads: list[bytes]) -> tuple[str, ...] | None:
    for p in payloads:
        try:
            return cdr.layout_of(p).name
        except cdr.CdrError:
            continue
    return None


def _joint(args: argparse.Namespace, names: tuple[str, ...], src: force.ForceSource) -> str:
    """The joint to identify: ``--joint`` (name or index), default the first of ``names`` that
    is not the force's pseudo-joint on the same topic."""
    pseudo = src.joint if src.topic == args.topic else None
    where = f"{args.file} {args.topic}"
    if args.joint is None:
        rest = [n for n in names if n != pseudo]
        if not rest:
            raise CliError(f"{where}: no joint but the normal force's {pseudo!r}")
        return rest[0]
    try:
        (name,) = bag.resolve_joints(names, [str(args.joint)], where)
    except bag.BagError as exc:
        raise CliError(str(exc)) from None
    if name == pseudo:
        raise CliError(f"--joint {args.joint}: is the normal force's joint (--normal-force-joint)")
    return name


def _span(ns: np.ndarray) -> str:
    return f"{ns.min() / 1e9:.3f} to {ns.max() / 1e9:.3f} s"


def friction_inputs(args: argparse.Namespace) -> FrictionInputs:
    """The arrays to fit, from the bag ``args.file`` as the flags ask (raises CliError)."""
    path, topic = args.file, bag_topic(args)
    src = source_of(args)
    if src is None:
        raise refusal(path, topic)
    log_clock = args.normal_force_clock == "log"
    sign = 1.0 if args.torque_sign is None else args.torque_sign
    try:
        reader = bag.open_reader(path)
        try:
            _checked(path, reader, topic, (bag.JOINT_STATE,), "--topic")
            info = _checked(path, reader, src.topic, force.TYPES, "--normal-force-topic")
            try:
                src.check_type(info.msgtype)
            except force.ForceError as exc:
                raise bag.BagError(f"{path}: {exc}") from None
            data = _read(reader, sorted({topic, src.topic}), not args.no_progress)
        finally:
            reader.close()
        js_payloads, js_times = data[topic]
        names = _first_names(js_payloads)
        joint = (
            _joint(args, names, src) if names is not None else str(args.joint or 0)
        )  # (no decodable message: joint_arrays says why)
        a = bag.joint_arrays(js_payloads, js_times, [joint], sign, f"{path} {topic}")
        f_payloads, f_times = data[src.topic]
        series = force.force_series(src, info.msgtype, f_payloads, f_times, log_clock)
    except cdr.EncodingRefused as exc:
        raise CliError(f"{path} {src.topic}: {exc}") from None
    except (bag.BagError, force.ForceError) as exc:
        raise CliError(str(exc)) from None
    if series.time_ns.size == 0:
        raise CliError(
            f"{path}: {src.topic} (--normal-force-topic) has no usable normal force in its "
            f"{series.messages:,} messages" + "".join(f"; {n}" for n in series.notes())
        )
    sample_ns = a.log_time if log_clock else a.stamp_ns
    al = force.align(sample_ns, series, src.tolerance_ns)
    if not al.ok.any():
        clock = "log time" if log_clock else "header.stamp, log time where zero"
        raise CliError(
            f"{path}: no sample of {topic} has a normal force of {src.topic} at or before it "
            f"within --normal-force-tolerance {src.tolerance_s:g} s: the samples' times "
            f"({clock}) span {_span(sample_ns)}, the forces' ({series.clock}) "
            f"{_span(series.time_ns)}"
            + (
                "; if the two are on different clocks, --normal-force-clock log aligns both by "
                "their log time"
                if not log_clock
                else ""
            )
        )
    ok = al.ok
    return FrictionInputs(
        joint=joint,
        t=a.t[ok],
        stamp_ns=a.stamp_ns[ok],
        velocity=a.velocity[ok, 0],
        force=al.force[ok],
        torque=a.torque[ok, 0],
        samples=a,
        source=src,
        series=series,
        skipped=al.skipped,
    )


def describe(args: argparse.Namespace, x: FrictionInputs) -> list[str]:
    """What the summary says of the bag: the notes, and where the force came from."""
    return [
        *(f"note: {n}" for n in x.notes()),
        f"normal force: {x.series.topic} ({x.series.msgtype}, by {x.series.clock}), the latest "
        f"at or before each sample of {args.topic} within {x.source.tolerance_s:g} s",
    ]
