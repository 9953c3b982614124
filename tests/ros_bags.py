"""ROS 2 bags for the tests, written with ``rosbags`` (CDR from its serializer).

:func:`write_bag` writes a rosbag2 folder (MCAP with zstd or uncompressed chunks, or sqlite3)
with ``rosbags``' Writer; :func:`write_bare_mcap` a bare ROS 2 MCAP file (lz4 chunks or no
chunks, which rosbags' writer does not make) with the ``mcap`` library, from the schema text and
CDR payloads ``rosbags`` makes.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

JS = "sensor_msgs/msg/JointState"


def typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


@dataclass
class Msg:
    """One JointState: ``stamp_ns``, names and arrays (any may be empty or of another length)."""

    stamp_ns: int
    name: Sequence[str]
    position: Sequence[float] = ()
    velocity: Sequence[float] = ()
    effort: Sequence[float] = ()
    frame_id: str = ""
    log_time: int | None = None


@dataclass
class Other:
    """A message of another type on another topic (std_msgs/msg/Float64)."""

    topic: str
    value: float
    log_time: int


@dataclass
class Typed:
    """A message of ``msgtype`` on ``topic``: built by ``make(typestore)`` and serialized by
    rosbags, or ``data`` as given (broken CDR)."""

    topic: str
    msgtype: str
    log_time: int
    make: object = None
    data: bytes | None = None

    def msg(self, ts):
        return self.make(ts)  # type: ignore[operator]


def float64(value: float):
    return lambda ts: ts.types["std_msgs/msg/Float64"](data=value)


def float64_multi_array(values: Sequence[float]):
    def make(ts):
        T = ts.types
        layout = T["std_msgs/msg/MultiArrayLayout"](
            dim=[T["std_msgs/msg/MultiArrayDimension"](label="force", size=len(values), stride=1)],
            data_offset=0,
        )
        return T["std_msgs/msg/Float64MultiArray"](
            layout=layout, data=np.asarray(values, dtype=np.float64)
        )

    return make


def serialize(ts, m: Msg) -> bytes:
    T = ts.types
    sec, nsec = divmod(m.stamp_ns, 1_000_000_000)
    msg = T[JS](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=m.frame_id
        ),
        name=list(m.name),
        position=np.asarray(m.position, dtype=np.float64),
        velocity=np.asarray(m.velocity, dtype=np.float64),
        effort=np.asarray(m.effort, dtype=np.float64),
    )
    return bytes(ts.serialize_cdr(msg, JS))


def serialize_float64(ts, value: float) -> bytes:
    return bytes(
        ts.serialize_cdr(ts.types["std_msgs/msg/Float64"](data=value), "std_msgs/msg/Float64")
    )


def _log_time(m: Msg, k: int) -> int:
    return m.log_time if m.log_time is not None else 1_700_000_000_000_000_000 + k * 1_000_000


def write_bag(
    path: Path,
    msgs: Iterable[Msg],
    *,
    topic: str = "/joint_states",
    storage: str = "mcap",
    compressed: bool = True,
    others: Iterable[Other] = (),
    raw: Iterable[tuple[int, bytes]] = (),
    typed: Iterable[Typed] = (),
) -> Path:
    """A rosbag2 folder at ``path``: ``storage`` ``mcap`` (zstd chunks when ``compressed``,
    else uncompressed chunks) or ``sqlite3``; ``raw`` adds (log_time, payload) messages on
    ``topic`` as given (broken or foreign CDR); ``typed`` messages of any type on other
    topics."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

    ts = typestore()
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    writer = Writer(path, version=9, storage_plugin=plugin)
    if compressed and storage == "mcap":
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        conn = writer.add_connection(topic, JS, typestore=ts)
        extra = {}
        for k, m in enumerate(msgs):
            writer.write(conn, _log_time(m, k), serialize(ts, m))
        for log_time, data in raw:
            writer.write(conn, log_time, data)
        for o in others:
            if o.topic not in extra:
                extra[o.topic] = writer.add_connection(
                    o.topic, "std_msgs/msg/Float64", typestore=ts
                )
            writer.write(extra[o.topic], o.log_time, serialize_float64(ts, o.value))
        for m in typed:
            if m.topic not in extra:
                extra[m.topic] = writer.add_connection(m.topic, m.msgtype, typestore=ts)
            data = m.data if m.data is not None else bytes(ts.serialize_cdr(m.msg(ts), m.msgtype))
            writer.write(extra[m.topic], m.log_time, data)
    return path


def write_bare_mcap(
    path: Path,
    msgs: Iterable[Msg],
    *,
    topic: str = "/joint_states",
    compression: str = "lz4",
    chunked: bool = True,
    profile: str = "ros2",
) -> Path:
    """A bare ROS 2 MCAP file (profile ``ros2``, schema ``ros2msg``, messages ``cdr``)."""
    from mcap.writer import CompressionType, Writer

    ts = typestore()
    text, _ = ts.generate_msgdef(JS, ros_version=2)
    kind = {"lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD, "none": CompressionType.NONE}
    with open(path, "wb") as fh:
        w = Writer(fh, compression=kind[compression], use_chunking=chunked)
        w.start(profile=profile, library="tests")
        schema = w.register_schema(JS, "ros2msg", text.encode())
        channel = w.register_channel(topic, "cdr", schema)
        for k, m in enumerate(msgs):
            t = _log_time(m, k)
            w.add_message(channel, log_time=t, data=serialize(ts, m), publish_time=t, sequence=k)
        w.finish()
    return path


@dataclass
class Motion:
    """A two-joint motion with known damping: effort = D * velocity + noise."""

    names: tuple[str, ...] = ("j1", "j2")
    n: int = 3000
    damping: tuple[float, ...] = (3.0, 1.5)
    seed: int = 1
    msgs: list[Msg] = field(default_factory=list)

    def __post_init__(self) -> None:
        rng = np.random.default_rng(self.seed)
        t = np.arange(self.n) / 1000.0
        for k in range(self.n):
            vel = [np.sin(2 * np.pi * (0.7 + 0.3 * j) * t[k]) * 2.0 for j in range(len(self.names))]
            eff = [self.damping[j] * vel[j] + 0.01 * rng.standard_normal() for j in range(len(vel))]
            pos = [float(np.cos(t[k]) + j) for j in range(len(vel))]
            self.msgs.append(
                Msg(1_700_000_000_000_000_000 + k * 1_000_000, self.names, pos, vel, eff)
            )
