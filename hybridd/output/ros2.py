"""ROS 2 output: every pose also as a `geometry_msgs/msg/PoseStamped`, for ROS 2 nodes,
and, with `tf = true`, as a transform on `/tf` (`tf2_msgs/msg/TFMessage`).

Two styles (`[output.ros2] style`), one payload:

- `"rmw_zenoh"`: straight to ROS 2 nodes running on rmw_zenoh (Jazzy and
  later). The key is rmw_zenoh's topic key expression (rmw_zenoh_cpp,
  `liveliness::TopicInfo`):

      <domain_id>/<topic without leading '/'>/geometry_msgs::msg::dds_::PoseStamped_/RIHS01_<hash>

  and every sample carries the attachment rmw_zenoh requires (a sample
  without one is dropped by the subscriber with "Unable to obtain
  attachment"): rmw_zenoh's `AttachmentData`, written with the zenoh-ext
  serializer, 33 bytes little-endian:

      off  type       field
        0  i64        sequence number (per publisher, from 1)
        8  i64        source timestamp: publication time, ns since 1970 (system clock)
       16  u8         0x10: the sequence length (LEB128) of the GID, 16
       17  16 x u8    publisher GID

  For the ROS 2 graph (`ros2 topic list`, `ros2 topic echo` without a type,
  `ros2 node list`), the session also declares rmw_zenoh's liveliness
  tokens: one for a node `<node_name>` and one per publisher
  (`graph_tokens`), in rmw_zenoh's format:

      @ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/%/%/<node_name>
      @ros2_lv/<domain>/<zid>/<nid>/<id>/MP/%/%/<node_name>/<topic, '/' as '%'>/<type>/<hash>/<qos>

  (enclave and namespace "/", mangled to "%"; `<qos>` "::,:,:,:,," is
  rmw_zenoh's default profile: reliable, volatile, keep last, infinite
  deadline, lifespan and lease, automatic liveliness).

- `"bridge"`: for zenoh-bridge-ros2dds (ROS 2 on DDS behind a bridge): the
  same CDR payload on the topic name itself, without the leading '/', and
  no attachment.

The payload is the message in XCDR1 little-endian ("CDR_LE", the
encapsulation header 00 01 00 00), which ROS 2 type support writes; its
field offsets count from after that header:

      0  i32      header.stamp.sec          (the measurement instant in UTC)
      4  u32      header.stamp.nanosec
      8  u32      len(frame_id) + 1, then the bytes, a NUL, padding to 8
      .  3 x f64  pose.position x y z       (world frame, metres)
      .  4 x f64  pose.orientation x y z w  (ROS order: w last)

It is written here by hand with `struct` (the runtime needs no ROS
library); the tests check it byte for byte against the `rosbags`
serializer and the type hash against `rosbags`' RIHS01 hash.

Topic per component: `/<topic_prefix>/<object>/<component>/pose`, so every
chunk must be a valid ROS 2 name token (`name_token_problem`; `hybridd check-config`
reports the names that are not).

`/tf`, where ROS 2 nodes look up frames (tf2's `TransformListener`, rviz,
Nav2): one publisher, a TFMessage per pose holding one TransformStamped,
`frame_id` -> `<object>/<component>` (the child frame), in the same CDR:

      0  u32      transforms: sequence length, 1
      4  i32      header.stamp.sec, then u32 nanosec
     12  u32      len(frame_id) + 1, the bytes, a NUL, padding to 4
      .  u32      len(child_frame_id) + 1, the bytes, a NUL, padding to 8
      .  3 x f64  transform.translation x y z
      .  4 x f64  transform.rotation x y z w
"""

from __future__ import annotations

import hashlib
import re
import struct
from dataclasses import dataclass
from typing import Literal

TYPE_NAME = "geometry_msgs/msg/PoseStamped"
# the type name as rmw_zenoh puts it in the key (its type support's DDS name)
DDS_TYPE_NAME = "geometry_msgs::msg::dds_::PoseStamped_"
# RIHS01 (REP 2011) type hash of geometry_msgs/msg/PoseStamped, from rosbags 0.11.9:
#   get_typestore(Stores.ROS2_JAZZY).hash_rihs01("geometry_msgs/msg/PoseStamped")
# (the same for every store from Humble to the latest; tests/test_output_ros2.py checks it)
TYPE_HASH = "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
TF_TOPIC = "/tf"
TF_TYPE_NAME = "tf2_msgs/msg/TFMessage"
TF_DDS_TYPE_NAME = "tf2_msgs::msg::dds_::TFMessage_"
# its RIHS01 hash, from rosbags 0.11.9 as above (Humble to the latest; tests check it)
TF_TYPE_HASH = "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"

Style = Literal["rmw_zenoh", "bridge"]

GRAPH_ADMIN_SPACE = "@ros2_lv"
# rmw_zenoh's qos_to_keyexpr() of a profile equal to its default one (every field left empty)
DEFAULT_QOS = "::,:,:,:,,"

CDR_LE = b"\x00\x01\x00\x00"  # encapsulation: CDR, little-endian, no options
GID_SIZE = 16  # RMW_GID_STORAGE_SIZE since Jazzy
ATTACHMENT = struct.Struct(f"<qqB{GID_SIZE}s")
assert ATTACHMENT.size == 33
_STAMP = struct.Struct("<iI")  # stamp.sec, stamp.nanosec
_POSE = struct.Struct("<7d")
_U32 = struct.Struct("<I")
_TF_HEAD = struct.Struct("<IiI")  # one transform; its stamp
_TOKEN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def _check_stamp(sec: int, nanosec: int) -> None:
    if not -(2**31) <= sec < 2**31 or not 0 <= nanosec < 10**9:
        raise ValueError(f"stamp {sec}.{nanosec:09d} out of builtin_interfaces/Time's range")


def pose_stamped_cdr(
    sec: int,
    nanosec: int,
    frame_id: str,
    position: tuple[float, float, float] | list[float],
    quat_xyzw: tuple[float, float, float, float] | list[float],
) -> bytes:
    """The CDR bytes of a PoseStamped (encapsulation header included).

    By hand, not through a ROS serializer: it is a few fixed fields and one
    string, and the daemon must not depend on ROS packages.
    """
    _check_stamp(sec, nanosec)
    frame, _ = _string(frame_id, _STAMP.size, 8)  # the f64s that follow are 8-aligned
    return b"".join((CDR_LE, _STAMP.pack(sec, nanosec), frame, _POSE.pack(*position, *quat_xyzw)))


def _string(value: str, offset: int, align: int) -> tuple[bytes, int]:
    """A CDR string's bytes with its NUL and the padding after it to `align`, where its
    length field starts at `offset`; and the offset after them."""
    name = value.encode()
    end = offset + 4 + len(name) + 1
    pad = -end % align
    return _U32.pack(len(name) + 1) + name + b"\x00" * (1 + pad), end + pad


def tf_message_cdr(
    sec: int,
    nanosec: int,
    frame_id: str,
    child_frame_id: str,
    translation: tuple[float, float, float] | list[float],
    quat_xyzw: tuple[float, float, float, float] | list[float],
) -> bytes:
    """The CDR bytes of a TFMessage with one transform (encapsulation header included);
    by hand, as `pose_stamped_cdr`."""
    _check_stamp(sec, nanosec)
    frame, end = _string(frame_id, _TF_HEAD.size, 4)
    child, _ = _string(child_frame_id, end, 8)
    head = _TF_HEAD.pack(1, sec, nanosec)
    return b"".join((CDR_LE, head, frame, child, _POSE.pack(*translation, *quat_xyzw)))


def stamp_of(t_utc_ns: int) -> tuple[int, int]:
    """builtin_interfaces/Time (sec, nanosec) of a UTC instant in ns since 1970."""
    sec, nanosec = divmod(t_utc_ns, 10**9)
    return sec, nanosec


def attachment(seq: int, source_timestamp_ns: int, gid: bytes) -> bytes:
    """rmw_zenoh's 33-byte sample attachment (sequence number, source time, GID)."""
    if len(gid) != GID_SIZE:
        raise ValueError(f"a GID is {GID_SIZE} bytes, not {len(gid)}")
    return ATTACHMENT.pack(seq, source_timestamp_ns, GID_SIZE, gid)


def parse_attachment(data: bytes) -> tuple[int, int, bytes]:
    """(sequence number, source timestamp ns, GID) of an rmw_zenoh attachment."""
    if len(data) != ATTACHMENT.size:
        raise ValueError(f"an rmw_zenoh attachment is {ATTACHMENT.size} bytes, not {len(data)}")
    seq, ts, n, gid = ATTACHMENT.unpack(data)
    if n != GID_SIZE:
        raise ValueError(f"GID length {n}, expected {GID_SIZE}")
    return seq, ts, gid


def topic_name(topic_prefix: str, obj: str, component: str) -> str:
    """The fully qualified ROS 2 topic of a component's poses."""
    return f"/{topic_prefix}/{obj}/{component}/pose"


def rmw_zenoh_key(
    domain_id: int, topic: str, dds_type: str = DDS_TYPE_NAME, type_hash: str = TYPE_HASH
) -> str:
    """rmw_zenoh's data key expression of a topic (a PoseStamped topic by default)."""
    return f"{domain_id}/{topic.strip('/')}/{dds_type}/{type_hash}"


def bridge_key(topic: str) -> str:
    """The key zenoh-bridge-ros2dds routes a ROS 2 topic on (its namespace option unset)."""
    return topic.strip("/")


def gid_of(zid: str, key: str) -> bytes:
    """A 16-byte publisher GID, stable for one session and key, distinct between them.

    rmw_zenoh hashes its entity's liveliness key into the GID; subscribers use
    it only to tell publishers apart, so any unique 16 bytes do.
    """
    return hashlib.blake2b(f"{zid}/{key}".encode(), digest_size=GID_SIZE).digest()


def name_token_problem(token: str) -> str | None:
    """Why `token` cannot be one chunk of a ROS 2 topic name; None if it can."""
    if not _TOKEN.match(token):
        return "not a ROS 2 name token (letters, digits and '_', not starting with a digit)"
    if "__" in token:
        return "a ROS 2 name may not contain '__'"
    return None


def mangle(name: str) -> str:
    """A ROS name as one key chunk, rmw_zenoh's way: every '/' becomes '%'."""
    return name.replace("/", "%")


def graph_tokens(
    domain_id: int, zid: str, node_name: str, topics: list[str], tf: bool = False
) -> list[str]:
    """rmw_zenoh liveliness keys for a node `node_name` publishing PoseStamped on `topics`
    (and, with `tf`, a TFMessage on /tf).

    The node is entity 0 of the session; its publishers are entities 1, 2, ...
    """
    node = node_token(domain_id, zid, node_name)
    pubs = [publisher_token(domain_id, zid, node_name, i, topic)
            for i, topic in enumerate(topics, start=1)]  # fmt: skip
    if tf:
        pubs.append(publisher_token(domain_id, zid, node_name, len(pubs) + 1, TF_TOPIC,
                                    TF_DDS_TYPE_NAME, TF_TYPE_HASH))  # fmt: skip
    return [node, *pubs]


def node_token(domain_id: int, zid: str, node_name: str) -> str:
    """The rmw_zenoh liveliness key of the node `node_name`, entity 0 of the session."""
    return f"{GRAPH_ADMIN_SPACE}/{domain_id}/{zid}/0/0/NN/%/%/{node_name}"


def publisher_token(
    domain_id: int,
    zid: str,
    node_name: str,
    entity: int,
    topic: str,
    dds_type: str = DDS_TYPE_NAME,
    type_hash: str = TYPE_HASH,
) -> str:
    """The rmw_zenoh liveliness key of the node's publisher number `entity` (from 1, unique
    in the session) on `topic`: one per topic at start, one more per component a reload
    adds."""
    return (
        f"{GRAPH_ADMIN_SPACE}/{domain_id}/{zid}/0/{entity}/MP/%/%/{node_name}/{mangle(topic)}/"
        f"{dds_type}/{type_hash}/{DEFAULT_QOS}"
    )


@dataclass(frozen=True, slots=True)
class Ros2Keys:
    """Where the ROS 2 copies of the poses go, for one configuration."""

    style: Style
    domain_id: int
    topic_prefix: str

    def topic(self, obj: str, component: str) -> str:
        return topic_name(self.topic_prefix, obj, component)

    def key(self, obj: str, component: str) -> str:
        topic = self.topic(obj, component)
        if self.style == "rmw_zenoh":
            return rmw_zenoh_key(self.domain_id, topic)
        return bridge_key(topic)

    @property
    def tf_key(self) -> str:
        """Where the transforms go: /tf's key in this style."""
        if self.style == "rmw_zenoh":
            return rmw_zenoh_key(self.domain_id, TF_TOPIC, TF_DDS_TYPE_NAME, TF_TYPE_HASH)
        return bridge_key(TF_TOPIC)

    @property
    def with_attachment(self) -> bool:
        return self.style == "rmw_zenoh"
