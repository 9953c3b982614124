"""``vdamp ros-bridge --device D``: a live ROS 2 robot on rmw_zenoh as vdamp device ``D``, and
its damping estimates back as a ROS 2 topic.

:class:`BridgeCore` is the sans-IO part: it turns JointState payloads (CDR, with rmw_zenoh's
attachment) into samples of the joints, and estimates (``vdamp/D/estimate``) into the CDR
payload and attachment of a ROS 2 message; it counts what it ignores, and why.
:class:`RosBridge` puts it on Zenoh (formats: :mod:`vdamp_dash.ros.rmw_zenoh`):

- a subscriber on the JointState topic's data key with any type hash, so that Humble's
  ``TypeHashNotSupported`` and Jazzy's ``RIHS01_...`` both match; samples are published on
  ``vdamp/D/sample`` by :class:`vdamp_dash.live.publisher.DevicePublisher` (as ``vdamp play-csv``
  does), from a worker thread fed through a bounded queue;
- a publisher of the damping on the damping topic's data key, each message with rmw_zenoh's
  attachment;
- the liveliness tokens of a node (``NN``), its subscription (``MS``) and its publisher
  (``MP``), so that ``ros2 node list``, ``ros2 topic list`` and ``ros2 topic echo`` on the
  robot see the bridge. With ``--ros-distro auto`` the type hash of the tokens and of the
  damping key is that of the first JointState received (Humble's or a later distro's), and the
  subscription and publisher tokens are declared then.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from vdamp_dash import wire
from vdamp_dash.live.publisher import DevicePublisher
from vdamp_dash.ros import cdr
from vdamp_dash.ros import rmw_zenoh as rz

log = logging.getLogger("vdamp.ros-bridge")

JOINT_STATE = "sensor_msgs/msg/JointState"
MSG_TYPES = {"joint_state": JOINT_STATE, "float64_multi_array": "std_msgs/msg/Float64MultiArray"}
#: JointStates waiting for the worker; beyond, they are dropped (and counted)
QUEUE_SIZE = 10_000


@dataclass
class BridgeCore:
    """JointState payloads in, samples out; estimates in, ROS 2 payloads out. No I/O.

    Parameters
    ----------
    joints : list of str or None
        The joints, by name; None: those of the first JointState decoded.
    msg_type : str
        ``joint_state`` or ``float64_multi_array``: the type of the damping messages.
    torque_sign : float
        torque = ``torque_sign`` * effort.
    gid : bytes
        The GID of the damping publisher, in every attachment.
    """

    joints: list[str] | None = None
    msg_type: str = "joint_state"
    torque_sign: float = 1.0
    gid: bytes = bytes(16)
    counts: Counter[str] = field(default_factory=Counter)
    ignored: Counter[str] = field(default_factory=Counter)
    attachments: Counter[str] = field(default_factory=Counter)
    distro: str | None = None  # "humble" or "jazzy" once a JointState's key said so
    _seq: int = 0

    def on_joint_state(
        self, key: str, payload: bytes, attachment: bytes | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int] | None:
        """``(position, velocity, torque, stamp_ns)`` of the joints, or None (counted in
        ``ignored`` with the reason) for a message that cannot be used."""
        self.counts["joint_states"] += 1
        try:
            self.attachments[rz.decode_attachment(attachment).layout] += 1
        except rz.AttachmentError:
            self.attachments["none" if attachment is None else "unreadable"] += 1
        if self.distro is None:
            self.distro = "humble" if rz.hash_of_key(key) == rz.HUMBLE_HASH else "jazzy"
        if self.joints is None:
            try:
                self.joints = list(cdr.layout_of(payload).name)
            except cdr.CdrError as exc:
                self.ignored[_reason(exc)] += 1
                return None
            if not self.joints:
                self.joints = None
                self.ignored["name: empty"] += 1
                return None
        try:
            d = cdr.decode_joint_states([payload], self.joints)
        except cdr.EncodingRefused as exc:
            self.ignored[_reason(exc)] += 1
            return None
        if not d.ok[0]:
            self.ignored[d.reason[0] or "unknown"] += 1
            return None
        self.counts["samples"] += 1
        stamp = int(d.stamp_ns[0]) or time.time_ns()
        pos = np.where(np.isfinite(d.position[0]), d.position[0], 0.0)
        return pos, d.velocity[0], self.torque_sign * d.effort[0], stamp

    def on_estimate(self, payload: bytes, now_ns: int) -> tuple[bytes, bytes] | None:
        """The ROS 2 payload and attachment of an estimate, or None (counted) if it is not
        one of the joints' (an estimate of another joint count)."""
        try:
            e = wire.read_estimate(payload)
        except wire.WireError:
            self.ignored["estimate: not a valid vdamp estimate"] += 1
            return None
        damping = np.asarray(e.damping, dtype=np.float64)
        if self.joints is None or damping.size != len(self.joints):
            self.ignored["estimate: another joint count than the JointStates"] += 1
            return None
        if self.msg_type == "joint_state":
            data = cdr.encode_joint_state(e.stamp_ns, self.joints, effort=damping)
        else:
            data = cdr.encode_float64_multi_array(damping, "damping")
        self._seq += 1
        self.counts["damping_published"] += 1
        return data, rz.encode_attachment(self._seq, now_ns, self.gid)

    def status(self) -> dict[str, Any]:
        return {
            "counts": {
                **{k: int(v) for k, v in self.counts.items()},
                "ignored": int(sum(self.ignored.values())),
            },
            "extra": {
                "joint_names": self.joints or [],
                "ros_distro": self.distro or "unknown",
                "ignored": dict(self.ignored.most_common(8)),
                "attachments": dict(self.attachments),
            },
        }


def _reason(exc: Exception) -> str:
    text = str(exc)
    return text if isinstance(exc, cdr.EncodingRefused) else f"malformed CDR: {text}"


class RosBridge:
    """The bridge on an open Zenoh session (a context manager; see the module's docstring).

    Parameters
    ----------
    session : zenoh.Session
    device : str
        The vdamp device name ``D``.
    joint_states, damping_topic : str
        The ROS 2 topics read and written.
    joints, msg_type, torque_sign
        As :class:`BridgeCore`.
    domain : int
        The ROS domain id.
    distro : str
        ``auto``, ``humble`` or ``jazzy`` (any distro after Humble: RIHS01 type hashes).
    node_name, namespace : str
        The ROS 2 node the bridge announces.
    """

    def __init__(
        self,
        session: zenoh.Session,
        device: str,
        *,
        joint_states: str = "/joint_states",
        damping_topic: str = "/vdamp/damping",
        joints: list[str] | None = None,
        msg_type: str = "joint_state",
        torque_sign: float = 1.0,
        domain: int = 0,
        distro: str = "auto",
        node_name: str = "vdamp_bridge",
        namespace: str = "/",
    ) -> None:
        wire.check_device(device)
        try:
            import xxhash  # noqa: F401  (rmw_zenoh's GIDs: rmw_zenoh.gid_of)
        except ImportError:
            raise ValueError('vdamp ros-bridge needs xxhash: pip install "vdamp[ros]"') from None
        rz.check_topic(joint_states, "--joint-states")
        rz.check_topic(damping_topic, "--damping-topic")
        if msg_type not in MSG_TYPES:
            raise ValueError(f"--msg-type {msg_type!r}: one of {', '.join(MSG_TYPES)}")
        if distro not in ("auto", "humble", "jazzy"):
            raise ValueError(f"--ros-distro {distro!r}: auto, humble or jazzy")
        self.session = session
        self.device = device
        self.joint_states = joint_states
        self.damping_topic = damping_topic
        self.domain = domain
        self.node = rz.Node(domain, str(session.info.zid()), 0, node_name, namespace)
        self.msg_type = msg_type
        self._distro_flag = distro
        self.core = BridgeCore(joints, msg_type, torque_sign)
        if distro != "auto":
            self.core.distro = distro
        self._queue: queue.Queue[tuple[str, Any]] = queue.Queue(QUEUE_SIZE)
        self._stop = threading.Event()
        self._tokens: list[Any] = []
        self._declared = False
        self._pub: DevicePublisher | None = None
        self._ros_pub: Any = None
        self._subs: list[Any] = []
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        self.data_key_in = rz.data_key_any_hash(domain, joint_states, JOINT_STATE)

    # -- keys and tokens -------------------------------------------------------------------------

    def _hash(self, ros_type: str) -> str:
        return rz.type_hash(ros_type, self.core.distro or "jazzy")

    def damping_key(self) -> str:
        t = MSG_TYPES[self.msg_type]
        return rz.data_key(self.domain, self.damping_topic, t, self._hash(t))

    def tokens(self) -> list[str]:
        """The liveliness tokens of the node, its subscription and its publisher."""
        qos = rz.qos_chunk()
        t = MSG_TYPES[self.msg_type]
        return [
            self.node.node_token(),
            self.node.topic_token(
                "MS", 1, self.joint_states, JOINT_STATE, self._hash(JOINT_STATE), qos
            ),
            self.node.topic_token("MP", 2, self.damping_topic, t, self._hash(t), qos),
        ]

    def _declare_topics(self) -> None:
        """The MS and MP tokens and the damping publisher (once the type hash is known)."""
        node, sub, pub = self.tokens()
        self.core.gid = rz.gid_of(pub)
        for key in (sub, pub):
            self._tokens.append(self.session.liveliness().declare_token(key))
        self._ros_pub = self.session.declare_publisher(self.damping_key())
        self._declared = True
        log.info("publishing the damping on %s (%s)", self.damping_topic, self.damping_key())

    # -- life cycle ------------------------------------------------------------------------------

    def __enter__(self) -> RosBridge:
        self._tokens.append(self.session.liveliness().declare_token(self.node.node_token()))
        if self.core.distro is not None:
            self._declare_topics()
        self._subs.append(self.session.declare_subscriber(self.data_key_in, self._on_joint_state))
        self._subs.append(
            self.session.declare_subscriber(wire.estimate_key(self.device), self._on_estimate)
        )
        self._thread = threading.Thread(target=self._work, name="vdamp-ros-bridge", daemon=True)
        self._thread.start()
        log.info("reading %s (%s) as device %s", self.joint_states, self.data_key_in, self.device)
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        for s in self._subs:
            s.undeclare()
        if self._thread is not None:
            self._thread.join(5)
        for t in self._tokens:
            t.undeclare()
        if self._ros_pub is not None:
            self._ros_pub.undeclare()
        if self._pub is not None:
            self._pub.close()

    # -- Zenoh callbacks: hand over only ---------------------------------------------------------

    def _on_joint_state(self, sample: zenoh.Sample) -> None:
        att = sample.attachment
        item = (
            str(sample.key_expr),
            sample.payload.to_bytes(),
            None if att is None else att.to_bytes(),
        )
        try:
            self._queue.put_nowait(("js", item))
        except queue.Full:
            self.core.ignored["queue full: dropped"] += 1

    def _on_estimate(self, sample: zenoh.Sample) -> None:
        try:
            self._queue.put_nowait(("est", sample.payload.to_bytes()))
        except queue.Full:
            self.core.ignored["queue full: estimate dropped"] += 1

    # -- the worker ------------------------------------------------------------------------------

    def _work(self) -> None:
        try:
            while not self._stop.is_set():
                try:
                    kind, item = self._queue.get(timeout=0.1)
                except queue.Empty:
                    continue
                if kind == "js":
                    self._forward(*item)
                else:
                    self._publish_damping(item)
        except BaseException as exc:  # reported by the command, not lost in a thread
            self.error = exc
            log.exception("the bridge stopped")

    def _forward(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        out = self.core.on_joint_state(key, payload, attachment)
        if not self._declared and self.core.distro is not None:
            self._declare_topics()
        if out is None:
            return
        if self._pub is None:
            self._pub = DevicePublisher(
                self.session,
                self.device,
                len(self.core.joints or []),
                service="ros-bridge",
                status_fields=self.core.status,
            )
            log.info("joints %s as device %s", ", ".join(self.core.joints or []), self.device)
        self._pub.publish(*out[:3], stamp_ns=out[3])

    def _publish_damping(self, payload: bytes) -> None:
        if self._ros_pub is None:
            self.core.ignored["estimate: before the first JointState"] += 1
            return
        out = self.core.on_estimate(payload, time.time_ns())
        if out is not None:
            self._ros_pub.put(out[0], attachment=out[1])
