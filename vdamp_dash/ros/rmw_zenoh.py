"""What rmw_zenoh (ROS 2's Zenoh middleware) puts on Zenoh, as pure functions: no I/O.

Sources (ros2/rmw_zenoh, ``rmw_zenoh_cpp/src/detail/``; see docs/ros2.md):

- ``liveliness_utils.cpp`` (``TopicInfo``): a topic's **data key expression** is
  ``<domain_id>/<topic name without leading/trailing slash>/<type name>/<type hash>``, the type
  name the DDS-mangled one (``sensor_msgs::msg::dds_::JointState_``), the hash ``RIHS01_<sha256
  hex>`` (Jazzy and later) or ``TypeHashNotSupported`` (Humble);
- ``liveliness_utils.cpp`` (``Entity``): every node, publisher and subscription declares a
  **liveliness token** ``@ros2_lv/<domain>/<zid>/<nid>/<id>/<NN|MP|MS|SS|SC>/<enclave>/
  <namespace>/<node>[/<topic>/<type>/<hash>/<qos>]``, names with ``/`` replaced by ``%`` (an
  empty namespace or the root enclave is ``%``), the QoS as
  ``reliability:durability:history,depth:deadline_s,deadline_ns:lifespan_s,lifespan_ns:
  liveliness,lease_s,lease_ns`` with a field empty where it is rmw_zenoh's default
  (``qos_to_keyexpr``); ``zid`` is the session's Zenoh id in hex;
- ``attachment_helpers.cpp``: every message carries an **attachment** serialized with
  zenoh-ext: the sequence number (int64, from 1), the source timestamp (int64 ns since the epoch)
  and the publisher's 16-byte GID (a sequence: its length 16 as a LEB128 byte, then the bytes):
  33 bytes (:func:`encode_attachment`). Earlier 1.x releases put a key before each value
  (``"sequence_number"``, ``"source_timestamp"``, ``"source_gid"``, each a LEB128 length and the
  UTF-8): 77 bytes. :func:`decode_attachment` reads both;
- the GID of an entity is XXH3-128 of its liveliness token's text, the low 64 bits then the high
  64 bits, little-endian (``Entity::Entity``, ``simplified_XXH3_128bits``).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

ADMIN_SPACE = "@ros2_lv"
HUMBLE_HASH = "TypeHashNotSupported"
#: the ROS 2 type hashes (REP 2011) of the types the bridge uses, as rosbags' typestore
#: computes them (``tests/test_ros_rmw_zenoh.py`` checks them against it)
TYPE_HASHES = {
    "sensor_msgs/msg/JointState": (
        "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
    ),
    "std_msgs/msg/Float64MultiArray": (
        "RIHS01_1025ddc6b9552d191f89ef1a8d2f60f3d373e28b283d8891ddcc974e8c55397f"
    ),
}
GID_SIZE = 16
# rmw QoS enums (rmw/types.h)
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2


def dds_type_name(ros_type: str) -> str:
    """``sensor_msgs/msg/JointState`` -> ``sensor_msgs::msg::dds_::JointState_``."""
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def type_hash(ros_type: str, distro: str) -> str:
    """The type-hash chunk of ``ros_type`` for ``distro`` (``humble`` or later)."""
    return HUMBLE_HASH if distro == "humble" else TYPE_HASHES[ros_type]


def check_topic(topic: str, flag: str) -> str:
    """A ROS 2 topic name (absolute, ``/a/b``); ValueError naming ``flag`` otherwise."""
    if not topic.startswith("/") or topic == "/" or "//" in topic or topic.endswith("/"):
        raise ValueError(f"{flag} {topic!r}: a ROS 2 topic name such as /joint_states")
    ok = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_/~{}")
    bad = sorted(set(topic) - ok)
    if bad or any(part[:1].isdigit() for part in topic.split("/")):
        why = f"character {bad[0]!r}" if bad else "a part starting with a digit"
        raise ValueError(f"{flag} {topic!r}: {why} is not allowed in a ROS 2 topic name")
    return topic


def data_key(domain: int, topic: str, ros_type: str, hash_: str) -> str:
    """The key expression rmw_zenoh publishes ``topic``'s messages on."""
    return f"{domain}/{topic.strip('/')}/{dds_type_name(ros_type)}/{hash_}"


def data_key_any_hash(domain: int, topic: str, ros_type: str) -> str:
    """The key expression of ``topic`` with any type hash (Humble's and Jazzy's alike)."""
    return data_key(domain, topic, ros_type, "*")


def hash_of_key(key: str) -> str:
    """The type-hash chunk of a data key expression (its last chunk)."""
    return key.rsplit("/", 1)[-1]


def mangle(name: str) -> str:
    return name.replace("/", "%")


def qos_chunk(
    reliability: int = RELIABLE,
    durability: int = VOLATILE,
    history: int = KEEP_LAST,
    depth: int = 10,
) -> str:
    """The QoS chunk of a token with these values given explicitly and deadline, lifespan and
    liveliness left to rmw_zenoh's defaults (infinite, automatic): explicit values read the
    same whatever the defaults of the reader's release."""
    return f"{reliability}:{durability}:{history},{depth}:,:,:,,"


@dataclass(frozen=True)
class Node:
    """A ROS 2 node as rmw_zenoh announces it."""

    domain: int
    zid: str
    node_id: int
    name: str
    namespace: str = "/"
    enclave: str = "/"

    def _head(self, entity_id: int, kind: str) -> str:
        return "/".join(
            (
                ADMIN_SPACE,
                str(self.domain),
                self.zid,
                str(self.node_id),
                str(entity_id),
                kind,
                mangle(self.enclave),
                mangle(self.namespace),
                mangle(self.name),
            )
        )

    def node_token(self) -> str:
        """The ``NN`` token (the node's entity id is its node id)."""
        return self._head(self.node_id, "NN")

    def topic_token(
        self, kind: str, entity_id: int, topic: str, ros_type: str, hash_: str, qos: str
    ) -> str:
        """The ``MP`` (publisher) or ``MS`` (subscription) token of ``topic``."""
        if kind not in ("MP", "MS"):
            raise ValueError(f"kind: MP or MS, got {kind!r}")
        return "/".join(
            (
                self._head(entity_id, kind),
                mangle(topic),
                mangle(dds_type_name(ros_type)),
                mangle(hash_),
                qos,
            )
        )


@dataclass(frozen=True)
class Token:
    """A parsed liveliness token (the fields the bridge reads)."""

    domain: int
    zid: str
    node_id: str
    entity_id: str
    kind: str
    namespace: str
    node: str
    topic: str | None = None
    type_name: str | None = None
    type_hash: str | None = None
    qos: str | None = None


def parse_token(key: str) -> Token | None:
    """A liveliness token's fields, or None if ``key`` is not one rmw_zenoh would accept."""
    parts = key.split("/")
    if len(parts) < 9 or parts[0] != ADMIN_SPACE or any(not p for p in parts):
        return None
    if parts[5] not in ("NN", "MP", "MS", "SS", "SC") or not parts[1].isdigit():
        return None
    demangle = [p.replace("%", "/") for p in parts]
    head = dict(
        domain=int(parts[1]),
        zid=parts[2],
        node_id=parts[3],
        entity_id=parts[4],
        kind=parts[5],
        namespace=demangle[7],
        node=demangle[8],
    )
    if parts[5] == "NN":
        return Token(**head)
    if len(parts) < 13:
        return None
    return Token(
        **head, topic=demangle[9], type_name=demangle[10], type_hash=parts[11], qos=parts[12]
    )


def gid_of(token: str) -> bytes:
    """The 16-byte GID rmw_zenoh gives the entity of liveliness ``token`` (XXH3-128 of its
    text, low 64 bits then high 64 bits, little-endian)."""
    import xxhash

    h = xxhash.xxh3_128_intdigest(token.encode("utf-8"))
    return (h & (2**64 - 1)).to_bytes(8, "little") + (h >> 64).to_bytes(8, "little")


# --------------------------------------------------------------------------------------------
# Attachments
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Attachment:
    sequence_number: int
    source_timestamp: int
    gid: bytes
    layout: str  # "compact" (33 bytes) or "keyed" (77 bytes)


class AttachmentError(ValueError):
    """An attachment in neither of rmw_zenoh's layouts."""


def encode_attachment(sequence_number: int, source_timestamp_ns: int, gid: bytes) -> bytes:
    """rmw_zenoh's 33-byte attachment: i64 LE, i64 LE, 0x10, the 16-byte GID."""
    if len(gid) != GID_SIZE:
        raise ValueError(f"gid: {GID_SIZE} bytes, got {len(gid)}")
    return struct.pack("<qqB", sequence_number, source_timestamp_ns, GID_SIZE) + bytes(gid)


_KEYS = (b"sequence_number", b"source_timestamp", b"source_gid")


def encode_keyed_attachment(sequence_number: int, source_timestamp_ns: int, gid: bytes) -> bytes:
    """The earlier, keyed layout (77 bytes): each value after its key, a zenoh-ext string."""
    k1, k2, k3 = (bytes([len(k)]) + k for k in _KEYS)
    return (
        k1
        + struct.pack("<q", sequence_number)
        + k2
        + struct.pack("<q", source_timestamp_ns)
        + k3
        + bytes([GID_SIZE])
        + bytes(gid)
    )


def decode_attachment(data: bytes | None) -> Attachment:
    """Read an attachment of either layout (raises :class:`AttachmentError`)."""
    if data is None:
        raise AttachmentError("no attachment")
    if len(data) == 33 and data[16] == GID_SIZE:
        seq, ts = struct.unpack_from("<qq", data, 0)
        return Attachment(seq, ts, bytes(data[17:33]), "compact")
    pos = 0
    values: list[object] = []
    for k, key in enumerate(_KEYS):
        if data[pos : pos + 1 + len(key)] != bytes([len(key)]) + key:
            raise AttachmentError(
                f"attachment of {len(data)} bytes: neither 33 bytes (i64, i64, 0x10, GID) nor "
                f"keyed ({key.decode()!r} expected at byte {pos})"
            )
        pos += 1 + len(key)
        if k < 2:
            if pos + 8 > len(data):
                raise AttachmentError(f"keyed attachment truncated in {key.decode()}")
            values.append(struct.unpack_from("<q", data, pos)[0])
            pos += 8
    if data[pos : pos + 1] != bytes([GID_SIZE]) or len(data) != pos + 1 + GID_SIZE:
        raise AttachmentError("keyed attachment: source_gid is not 16 bytes")
    return Attachment(values[0], values[1], bytes(data[pos + 1 :]), "keyed")  # type: ignore[arg-type]
