"""Reading ``sensor_msgs/msg/JointState`` from ROS 2 bags into the arrays the CSV path uses.

A bag is a rosbag2 folder (``metadata.yaml`` with MCAP or sqlite3 storage), a bare ROS 2 MCAP
file (recognised by its ``ros2`` profile or ``cdr`` channels, whatever its name) or a bare
sqlite3 ``.db3``. The container is read by ``rosbags`` (the optional extra ``vdamp[ros]``), the
JointState payloads by :func:`vdamp_dash.ros.cdr.decode_joint_states`.

Per message: ``velocity`` and ``torque`` are the ``velocity`` and ``effort`` of the joints asked
for, picked by name (the order of names may change between messages); ``stamp_ns`` is
``header.stamp``, or the log time where the stamp is zero; ``seq`` is the message's index in the
topic; ``t`` is ``(stamp_ns - stamp_ns[0]) / 1e9`` of the first message kept.
"""

from __future__ import annotations

import os
import struct
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from vdamp_dash.ros import cdr

JOINT_STATE = "sensor_msgs/msg/JointState"
MCAP_MAGIC = b"\x89MCAP0\r\n"
SQLITE_MAGIC = b"SQLite format 3\x00"
#: messages decoded in one call of the vectorised decoder
BATCH = 100_000
#: the install hint for the optional extra
INSTALL = 'reading ROS 2 bags needs rosbags: pip install "vdamp[ros]"'


class BagError(ValueError):
    """A bag that cannot be read as asked: the message names the bag and what is wrong."""


def _mcap_profile(path: str) -> str | None:
    """The profile in an MCAP file's header record, or None if it is not MCAP."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(8 + 1 + 8 + 4)
            if len(head) < 21 or head[:8] != MCAP_MAGIC or head[8] != 0x01:
                return None
            (n,) = struct.unpack_from("<I", head, 17)
            return fh.read(min(n, 256)).decode("utf-8", "replace")
    except OSError:
        return None


def _mcap_has_cdr(path: str) -> bool:
    """Whether an MCAP file (of another profile) has channels with CDR messages."""
    try:
        from mcap.reader import make_reader

        with open(path, "rb") as fh:
            summary = make_reader(fh).get_summary()
        return summary is not None and any(
            ch.message_encoding == "cdr" for ch in summary.channels.values()
        )
    except Exception:  # (not readable as MCAP: not a ROS 2 bag either)
        return False


def kind_of(path: str) -> str | None:
    """``"dir"``, ``"mcap"`` or ``"db3"`` when ``path`` is a ROS 2 bag, else None (a CSV, a
    vdamp recording, anything else)."""
    if os.path.isdir(path):
        return "dir" if os.path.isfile(os.path.join(path, "metadata.yaml")) else None
    if not os.path.isfile(path):
        return None
    profile = _mcap_profile(path)
    if profile is not None:
        return "mcap" if profile == "ros2" or _mcap_has_cdr(path) else None
    try:
        with open(path, "rb") as fh:
            return "db3" if fh.read(16) == SQLITE_MAGIC else None
    except OSError:
        return None


def is_bag(path: str) -> bool:
    return kind_of(path) is not None


def open_reader(path: str) -> Any:
    """An open ``rosbags`` reader of the bag at ``path`` (raises :class:`BagError`)."""
    kind = kind_of(path)
    if kind is None:
        raise BagError(f"{path}: not a ROS 2 bag (a folder with metadata.yaml, or a ROS 2 MCAP)")
    try:
        from rosbags.rosbag2 import Reader, ReaderError
        from rosbags.rosbag2.storage_mcap import McapReader
        from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader
    except ImportError:
        raise BagError(f"{path}: a ROS 2 bag; {INSTALL}") from None
    if kind == "mcap" and _mcap_profile(path) != "ros2":
        raise BagError(
            f"{path}: an MCAP file with CDR channels but profile {_mcap_profile(path)!r}; "
            "ROS 2 bags have profile 'ros2' (rosbags reads no other)"
        )
    try:
        reader = (
            Reader(path) if kind == "dir" else _bare_reader(path, kind, McapReader, Sqlite3Reader)
        )
        reader.open()
    except (ReaderError, OSError, ValueError, KeyError) as exc:
        raise BagError(f"{path}: cannot read the bag: {exc}") from None
    return reader


def _bare_reader(path: str, kind: str, mcap_cls: Any, sqlite_cls: Any) -> Any:
    """A ``rosbags`` Reader on one storage file whatever its name (rosbags picks the storage
    plugin by the suffix; a ROS 2 MCAP is recognised here by its profile)."""
    from rosbags.rosbag2 import Reader

    reader = Reader.__new__(Reader)
    reader.path = Path(path)
    reader.is_open = False
    reader.storage = (mcap_cls if kind == "mcap" else sqlite_cls)(Path(path))
    return reader


def describe_topics(reader: Any) -> str:
    """``/a (type, N messages), ...`` of every topic of the bag."""
    parts = [
        f"{name} ({info.msgtype or 'several types'}, {info.msgcount:,} messages)"
        for name, info in sorted(reader.topics.items())
    ]
    return ", ".join(parts) or "none"


@dataclass
class JointArrays:
    """The JointState messages of one topic as arrays (T rows, J joints), like a CSV log."""

    names: list[str]
    t: npt.NDArray[np.float64]
    seq: npt.NDArray[np.int64]
    stamp_ns: npt.NDArray[np.int64]
    position: npt.NDArray[np.float64]
    velocity: npt.NDArray[np.float64]
    torque: npt.NDArray[np.float64]
    log_time: npt.NDArray[np.int64]
    messages: int = 0
    skipped: Counter[str] = field(default_factory=Counter)
    #: joints whose effort or velocity was NaN in every message that had the joint
    all_nan: dict[str, list[str]] = field(default_factory=dict)
    zero_stamps: int = 0

    @property
    def joints(self) -> int:
        return len(self.names)

    def notes(self) -> list[str]:
        """What the summary says of the messages: skipped ones and why, NaN interfaces."""
        out = []
        if self.skipped:
            n = sum(self.skipped.values())
            top = "; ".join(f"{r} ({k:,})" for r, k in self.skipped.most_common(4))
            more = len(self.skipped) - 4
            out.append(
                f"skipped {n:,} of {self.messages:,} messages: {top}"
                + (f"; and {more} other reasons" if more > 0 else "")
            )
        for fld, joints in self.all_nan.items():
            interface = "effort" if fld == "effort" else "velocity"
            out.append(
                f"{fld} is NaN in every message for joint{'s' * (len(joints) > 1)} "
                f"{', '.join(map(repr, joints))}: ros2_control publishes NaN for a state "
                f"interface a joint lacks (does its hardware interface export '{interface}'?)"
            )
        if self.zero_stamps:
            out.append(
                f"{self.zero_stamps:,} messages have a zero header.stamp: their log time is used"
            )
        return out


def resolve_joints(first_names: tuple[str, ...], wanted: list[str] | None, where: str) -> list[str]:
    """Names of the joints asked for (``NAME`` or an ``INDEX`` into the first message's
    names), default all of the first message's."""
    if not wanted:
        return list(first_names)
    names = []
    for w in wanted:
        if w in first_names:
            names.append(w)
        elif w.lstrip("-").isdigit():
            k = int(w)
            if not 0 <= k < len(first_names):
                raise BagError(
                    f"--joint {w}: {where} has joints 0 to {len(first_names) - 1} "
                    f"({', '.join(first_names)})"
                )
            names.append(first_names[k])
        else:
            raise BagError(
                f"--joint {w}: no such joint in {where} (its names: {', '.join(first_names)})"
            )
    dup = next((n for n in names if names.count(n) > 1), None)
    if dup is not None:
        raise BagError(f"--joint: joint {dup!r} asked for twice")
    return names


def read_joint_states(
    path: str,
    topic: str,
    joints: list[str] | None = None,
    torque_sign: float = 1.0,
    progress: bool = False,
) -> JointArrays:
    """The JointState messages on ``topic`` of the bag at ``path`` as :class:`JointArrays`;
    ``torque`` is ``torque_sign * effort``. Raises :class:`BagError` (a missing topic names
    the bag's topics and types) and :class:`vdamp_dash.ros.cdr.EncodingRefused`."""
    reader = open_reader(path)
    try:
        info = reader.topics.get(topic)
        if info is None:
            raise BagError(f"{path}: no topic {topic}; its topics: {describe_topics(reader)}")
        if info.msgtype != JOINT_STATE:
            raise BagError(
                f"{path}: topic {topic} is {info.msgtype}, not {JOINT_STATE} "
                f"(its topics: {describe_topics(reader)})"
            )
        payloads: list[bytes] = []
        log_times: list[int] = []
        from tqdm import tqdm

        with tqdm(
            total=info.msgcount, unit="msg", disable=not progress, delay=1.0, leave=False
        ) as bar:
            for _conn, log_time, data in reader.messages(info.connections):
                payloads.append(bytes(data))
                log_times.append(log_time)
                bar.update()
    finally:
        reader.close()
    return joint_arrays(payloads, log_times, joints, torque_sign, f"{path} {topic}")


def joint_arrays(
    payloads: list[bytes],
    log_times: list[int],
    joints: list[str] | None,
    torque_sign: float,
    where: str,
) -> JointArrays:
    """:class:`JointArrays` of JointState payloads received at ``log_times`` (ns)."""
    if not payloads:
        raise BagError(f"{where}: no messages")
    first = None
    for p in payloads:
        try:
            first = cdr.layout_of(p)
            break
        except cdr.EncodingRefused as exc:
            raise BagError(f"{where}: {exc}") from None
        except cdr.CdrError:
            continue
    if first is None:
        try:
            cdr.layout_of(payloads[0])
        except cdr.CdrError as exc:
            raise BagError(f"{where}: no message can be decoded ({exc})") from None
    names = resolve_joints(first.name, joints, where)
    parts = []
    for start in range(0, len(payloads), BATCH):
        try:
            parts.append(cdr.decode_joint_states(payloads[start : start + BATCH], names))
        except cdr.EncodingRefused as exc:
            raise BagError(f"{where}: {exc}") from None
    stamp = np.concatenate([d.stamp_ns for d in parts])
    ok = np.concatenate([d.ok for d in parts])
    reasons = [r for d in parts for r in d.reason]
    pos, vel, eff = (np.concatenate([getattr(d, f) for d in parts]) for f in _ARRAYS)
    logt = np.asarray(log_times, dtype=np.int64)
    zero = stamp == 0
    stamp = np.where(zero, logt, stamp)
    skipped = Counter(r for r, good in zip(reasons, ok.tolist(), strict=True) if not good and r)
    all_nan: dict[str, list[str]] = {}
    for fld, arr in (("velocity", vel), ("effort", eff)):
        # messages that had the joint and a value for it, and that value NaN in every one
        lacking = [
            n
            for j, n in enumerate(names)
            if np.isnan(arr[:, j]).any()
            and np.isnan(arr[:, j][[r is None or r.startswith(fld) for r in reasons]]).all()
        ]
        if lacking:
            all_nan[fld] = lacking
    keep = np.flatnonzero(ok)
    s = stamp[keep]
    arrays = JointArrays(
        names=names,
        t=(s - s[0]) / 1e9 if s.size else s.astype(np.float64),
        seq=keep.astype(np.int64),
        stamp_ns=s,
        position=pos[keep],
        velocity=vel[keep],
        torque=torque_sign * eff[keep],
        log_time=logt[keep],
        messages=len(payloads),
        skipped=skipped,
        all_nan=all_nan,
        zero_stamps=int(zero[keep].sum()),
    )
    if keep.size == 0:
        notes = arrays.notes()
        hint = " (--joint picks the joints to read)" if arrays.all_nan else ""
        raise BagError(f"{where}: no usable message; " + "; ".join(notes) + hint)
    return arrays


_ARRAYS = ("position", "velocity", "effort")
