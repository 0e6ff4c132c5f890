"""ROS 2 interop without a bridge: CDR payloads on the key expressions rmw_zenoh uses.

A ROS 2 robot running ``rmw_zenoh_cpp`` (Jazzy or Kilted) subscribes to ``/<robot>/cmd_vel``
(``geometry_msgs/msg/Twist``) and ``/<robot>/plan`` (``nav_msgs/msg/Path``) as usual; the
planner publishes there directly with Zenoh:

* key expression ``<domain_id>/<fully qualified name without the leading '/'>/<DDS type
  name>/<RIHS01 type hash>``, e.g.
  ``0/robot0/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_9c45bf16...``
  (rmw_zenoh ``docs/design.md``, "Topic and Service name mapping to Zenoh key expressions");
* payload: the message serialised as CDR (little endian, with the 4-byte encapsulation
  header) by :mod:`rosbags`;
* attachment: ``int64`` sequence number, ``int64`` source timestamp [ns since the UNIX epoch],
  both little endian, then the publisher GID as a length-prefixed byte array (1-byte length 16,
  16 bytes) -- the ``zenoh::ext::Serializer`` layout of rmw_zenoh ``AttachmentData``
  (``rmw_zenoh_cpp/src/detail/attachment_helpers.cpp``);
* optionally, liveliness tokens of a node (``NN``) and of each publisher (``MP``) under
  ``@ros2_lv/<domain_id>/...`` so that ``ros2 node list`` / ``ros2 topic list`` see them.

Type hashes (REP-2016 ``RIHS01``) come from :data:`TYPE_HASHES`. They were computed with
``rosbags`` (``get_typestore(Stores.ROS2_JAZZY).hash_rihs01``; the same for Kilted), which
reproduces the ``std_msgs/msg/String`` hash quoted in rmw_zenoh's design document
(``RIHS01_df668c74...``); the Twist hash also matches the ``ros2 topic info --verbose`` output
of Jazzy. The test suite recomputes all of them.

Frames: ROS ``cmd_vel`` is in the robot's body frame. For the unicycle model the twist is
(forward speed, yaw rate); for the holonomic model the world-frame velocity is rotated into the
body frame with the robot's last reported heading (0 when it reports none).
"""

from __future__ import annotations

import hashlib
import math
import struct
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

__all__ = [
    "GID_SIZE",
    "TYPE_HASHES",
    "RosTopic",
    "attachment",
    "dds_type_name",
    "decode_attachment",
    "decode_path",
    "decode_twist",
    "encode_path",
    "encode_twist",
    "gid_for",
    "mangle",
    "node_token",
    "publisher_token",
    "topic_key",
]

TWIST = "geometry_msgs/msg/Twist"
PATH = "nav_msgs/msg/Path"
#: REP-2016 type hashes per distribution (Jazzy and Kilted define these types identically).
TYPE_HASHES: dict[str, dict[str, str]] = {
    "jazzy": {
        TWIST: "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
        PATH: "RIHS01_1957a5bb3cee5da65c4e52e52b65a93df227efce4c20f8458b36e73066ca334b",
    },
    "kilted": {
        TWIST: "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
        PATH: "RIHS01_1957a5bb3cee5da65c4e52e52b65a93df227efce4c20f8458b36e73066ca334b",
    },
}
#: Size of an rmw_zenoh GID [bytes].
GID_SIZE = 16


def dds_type_name(type_name: str) -> str:
    """``pkg/msg/Name`` -> ``pkg::msg::dds_::Name_`` (the DDS name rmw_zenoh puts in keys)."""
    package, kind, name = type_name.split("/")
    return f"{package}::{kind}::dds_::{name}_"


def mangle(name: str) -> str:
    """rmw_zenoh name mangling for liveliness tokens: ``/`` -> ``%`` (empty -> ``%``)."""
    return name.replace("/", "%") if name else "%"


@dataclass(frozen=True, slots=True, kw_only=True)
class RosTopic:
    """One ROS 2 topic published by the planner.

    Attributes
    ----------
    name : str
        Fully qualified topic name, e.g. ``/robot0/cmd_vel``.
    type_name : str
        ``geometry_msgs/msg/Twist`` or ``nav_msgs/msg/Path``.
    domain_id : int
        ROS_DOMAIN_ID.
    distro : str
        Key of :data:`TYPE_HASHES`.
    """

    name: str
    type_name: str
    domain_id: int = 0
    distro: str = "jazzy"

    def __post_init__(self) -> None:
        if not self.name.startswith("/") or "//" in self.name or self.name.endswith("/"):
            raise ValueError(
                f"RosTopic.name must be a fully qualified name like /a/b; got {self.name!r}"
            )
        if self.distro not in TYPE_HASHES or self.type_name not in TYPE_HASHES[self.distro]:
            raise ValueError(
                f"RosTopic: no type hash for {self.type_name!r} on {self.distro!r}; known "
                f"{sorted(TYPE_HASHES.get(self.distro, {}))}"
            )

    @property
    def type_hash(self) -> str:
        """The RIHS01 hash of the type."""
        return TYPE_HASHES[self.distro][self.type_name]

    @property
    def key(self) -> str:
        """The rmw_zenoh data key expression."""
        return topic_key(self.domain_id, self.name, self.type_name, self.type_hash)


def topic_key(domain_id: int, name: str, type_name: str, type_hash: str) -> str:
    """``<domain_id>/<name without leading and trailing '/'>/<dds type>/<hash>``."""
    return f"{int(domain_id)}/{name.strip('/')}/{dds_type_name(type_name)}/{type_hash}"


def node_token(domain_id: int, zid: str, node_id: int, node_name: str, namespace: str = "") -> str:
    """Liveliness key of a ROS 2 node (entity kind ``NN``), as rmw_zenoh declares it."""
    return (
        f"@ros2_lv/{int(domain_id)}/{zid}/{node_id}/{node_id}/NN/%/{mangle(namespace)}/{node_name}"
    )


def publisher_token(
    topic: RosTopic,
    *,
    zid: str,
    node_id: int,
    entity_id: int,
    node_name: str,
    namespace: str = "",
) -> str:
    """Liveliness key of a publisher (``MP``) with default QoS except keep-last depth 1."""
    qos = "::,1:,:,:,,"  # reliability:durability:history,depth:deadline:lifespan:liveliness
    return (
        f"@ros2_lv/{topic.domain_id}/{zid}/{node_id}/{entity_id}/MP/%/{mangle(namespace)}/"
        f"{node_name}/{mangle(topic.name)}/{dds_type_name(topic.type_name)}/{topic.type_hash}/{qos}"
    )


def gid_for(token: str) -> bytes:
    """A stable 16-byte GID for a publisher, derived from its liveliness key (BLAKE2b)."""
    return hashlib.blake2b(token.encode(), digest_size=GID_SIZE).digest()


def attachment(sequence_number: int, timestamp_ns: int, gid: bytes) -> bytes:
    """The rmw_zenoh publication attachment (sequence number, source timestamp, GID)."""
    if len(gid) != GID_SIZE:
        raise ValueError(f"gid must have {GID_SIZE} bytes; got {len(gid)}")
    return struct.pack("<qqB", int(sequence_number), int(timestamp_ns), GID_SIZE) + bytes(gid)


def decode_attachment(data: bytes) -> tuple[int, int, bytes]:
    """Inverse of :func:`attachment`: (sequence number, timestamp [ns], gid)."""
    if len(data) != 17 + GID_SIZE or data[16] != GID_SIZE:
        raise ValueError(f"not an rmw_zenoh attachment: {len(data)} bytes")
    sequence, stamp = struct.unpack_from("<qq", data)
    return sequence, stamp, bytes(data[17:])


@lru_cache(maxsize=4)
def _typestore(distro: str):  # heavy import, done once and only when ROS interop is used
    from rosbags.typesys import Stores, get_typestore

    return get_typestore({"jazzy": Stores.ROS2_JAZZY, "kilted": Stores.ROS2_KILTED}[distro])


def _time(store, stamp: float):
    sec = math.floor(stamp)
    nanosec = min(int(round((stamp - sec) * 1e9)), 999_999_999)
    return store.types["builtin_interfaces/msg/Time"](sec=int(sec), nanosec=nanosec)


def encode_twist(
    linear_x: float, linear_y: float, angular_z: float, *, distro: str = "jazzy"
) -> bytes:
    """CDR bytes of a ``geometry_msgs/msg/Twist`` (body frame: x forward, y left, z up)."""
    store = _typestore(distro)
    vector = store.types["geometry_msgs/msg/Vector3"]
    message = store.types[TWIST](
        linear=vector(x=float(linear_x), y=float(linear_y), z=0.0),
        angular=vector(x=0.0, y=0.0, z=float(angular_z)),
    )
    return bytes(store.serialize_cdr(message, TWIST))


def decode_twist(data: bytes, *, distro: str = "jazzy") -> tuple[float, float, float]:
    """(linear.x, linear.y, angular.z) of CDR Twist bytes."""
    message = _typestore(distro).deserialize_cdr(data, TWIST)
    return message.linear.x, message.linear.y, message.angular.z


def encode_path(
    positions: np.ndarray,
    headings: np.ndarray,
    *,
    stamp: float,
    dt: float,
    frame_id: str,
    distro: str = "jazzy",
) -> bytes:
    """CDR bytes of a ``nav_msgs/msg/Path``: pose k at ``stamp + k dt``, yaw = heading k.

    Parameters
    ----------
    positions : ndarray, shape (K, 2)
        World positions [m] (z = 0).
    headings : ndarray, shape (K,)
        Yaw [rad].
    """
    store = _typestore(distro)
    types = store.types
    header = types["std_msgs/msg/Header"]
    poses = [
        types["geometry_msgs/msg/PoseStamped"](
            header=header(stamp=_time(store, stamp + k * dt), frame_id=frame_id),
            pose=types["geometry_msgs/msg/Pose"](
                position=types["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
                orientation=types["geometry_msgs/msg/Quaternion"](
                    x=0.0, y=0.0, z=math.sin(0.5 * yaw), w=math.cos(0.5 * yaw)
                ),
            ),
        )
        for k, ((x, y), yaw) in enumerate(
            zip(np.asarray(positions), np.asarray(headings), strict=True)
        )
    ]
    message = types[PATH](header=header(stamp=_time(store, stamp), frame_id=frame_id), poses=poses)
    return bytes(store.serialize_cdr(message, PATH))


def decode_path(data: bytes, *, distro: str = "jazzy") -> tuple[np.ndarray, np.ndarray, float, str]:
    """(positions (K, 2), yaws (K,), header stamp [s], frame_id) of CDR Path bytes."""
    message = _typestore(distro).deserialize_cdr(data, PATH)
    positions = np.array([[p.pose.position.x, p.pose.position.y] for p in message.poses]).reshape(
        -1, 2
    )
    yaws = np.array(
        [2.0 * math.atan2(p.pose.orientation.z, p.pose.orientation.w) for p in message.poses]
    )
    stamp = message.header.stamp.sec + 1e-9 * message.header.stamp.nanosec
    return positions, yaws, stamp, message.header.frame_id
