"""A session as a ROS 2 bag (rosbag2, MCAP storage): to look at in Foxglove, or play to ROS 2.

`hybridd export` writes one: the poses (of a capture, a replay or `hybridd
echo`), the laser's PT fixes and beacon frames (from a capture), and the
ground truth when there is one, on the topics and in the messages a ROS
user already has tools for. The bag folder holds `metadata.yaml` and one
`.mcap` file; Foxglove opens the `.mcap` (its 3-D panel draws the frames,
its plots any field), `ros2 bag play` the folder.

Written with rosbags (a pure-Python rosbag2 writer and CDR serialiser, also
the tests' reference for the live ROS 2 output), so no ROS install is needed
to write or read one. Nothing here is hand-written but the topic layout and
one message type of hybridd's own, `hybridd_msgs/msg/PoseQuality`, whose
definition travels in the bag (Foxglove decodes it from there; `ros2 bag
play` publishes its topics only where the type is built).

Topics (characters ROS 2 names do not allow become one `_`; two names that
would share a topic are refused). `world` is the world frame's id, the live
output's `[output.ros2] frame_id` (default `world`):

- `/tf` (`tf2_msgs/msg/TFMessage`): every pose as `world` -> `<object>/<component>`,
  the truth as `world` -> `truth/<body>`;
- `/tf_static` (offered transient-local, as tf2's static listener asks): `world` ->
  `laser/<name>`, each beacon pair's `T_world_beacon` (a capture);
- `/hybridd/<object>/<component>/pose` (`geometry_msgs/msg/PoseWithCovarianceStamped`),
  the covariance in ROS's order: position x y z, then rotation about the world's x y z
  (hybridd's payload has the rotation first);
- `/hybridd/<object>/<component>/quality` (`hybridd_msgs/msg/PoseQuality`): source,
  time bridged, the accuracy flag, the predicted RMS errors;
- `/hybridd/laser/<name>/fixes` (`sensor_msgs/msg/PointCloud2`, frame `laser/<name>`):
  the PTs each laser cycle saw, at its epoch (`x y z pt_id`, float32);
- `/truth/<body>/pose` (`geometry_msgs/msg/PoseStamped`).

Stamps are host monotonic time plus one UTC offset, the best known for the
session: where the wall clock was stepped while it was recorded (NTP's first
sync after a boot with a wrong clock), the last offset, which holds for the
whole session since the monotonic clock never steps; so the bag's time never
runs backwards and the early poses get the UTC time they had (the live
stamps before the step were off by it). Without an offset (a replay's
output) stamps are host monotonic ns (Foxglove shows 1970 plus the host's
uptime; order and spacing are right either way).
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

QUALITY_TYPE = "hybridd_msgs/msg/PoseQuality"
QUALITY_MSG = """\
# hybridd's account of one pose
std_msgs/Header header
string source        # laser, bridged, magnetic-only or stale
float64 bridged_ms   # since the laser last saw the object; NaN: never
bool accuracy_ok     # the predicted error is within the component's limits
float64 pos_rms_mm   # predicted RMS position error (the position block's trace)
float64 rot_rms_deg  # predicted RMS rotation error
"""

_ROS_ORDER = [3, 4, 5, 0, 1, 2]  # hybridd's [rot, pos] covariance to ROS's [pos, rot]
_ROS_FLAT = np.array([6 * i + j for i in _ROS_ORDER for j in _ROS_ORDER])  # the same, flat
_NOT_A_TOKEN = re.compile(r"[^A-Za-z0-9_]")


_INFINITE = QosTime(0, 0)  # deadline, lifespan, lease: none (rosbag2's default profile)


def _qos(depth: int, durability: QosDurability) -> Qos:
    return Qos(QosHistory.KEEP_LAST, depth, QosReliability.RELIABLE, durability, _INFINITE,
               _INFINITE, QosLiveliness.AUTOMATIC, _INFINITE, False)  # fmt: skip


# what `ros2 bag play` offers each topic with: tf2's own profiles for /tf and /tf_static
_QOS_STATIC = _qos(1, QosDurability.TRANSIENT_LOCAL)
_QOS_TF = _qos(100, QosDurability.VOLATILE)
_QOS = _qos(10, QosDurability.VOLATILE)


def token(name: str) -> str:
    """`name` as one chunk of a ROS 2 topic name."""
    t = re.sub("_+", "_", _NOT_A_TOKEN.sub("_", name))
    return f"n{t}" if not t or t[0].isdigit() else t


class TopicClashError(ValueError):
    """Two names that would share one topic (their characters ROS 2 does not allow)."""


class SessionBag:
    """Writes a session's messages into a new rosbag2 folder (module docstring)."""

    def __init__(
        self, path: str | Path, utc_offset_ns: int | None = None, world: str = "world"
    ) -> None:
        """`utc_offset_ns`: added to every host monotonic stamp (None: stamps stay
        monotonic); `world`: the world frame's id."""
        self.path = Path(path)
        self.utc_offset_ns = utc_offset_ns
        self.world = world
        ts = get_typestore(Stores.ROS2_JAZZY)
        ts.register(get_types_from_msg(QUALITY_MSG, QUALITY_TYPE))
        self.ts: Typestore = ts
        t = ts.types
        self._Time, self._Header = t["builtin_interfaces/msg/Time"], t["std_msgs/msg/Header"]
        self._Point, self._Quat = t["geometry_msgs/msg/Point"], t["geometry_msgs/msg/Quaternion"]
        self._Pose = t["geometry_msgs/msg/Pose"]
        self._Vec3 = t["geometry_msgs/msg/Vector3"]
        self._Transform = t["geometry_msgs/msg/Transform"]
        self._TransformStamped = t["geometry_msgs/msg/TransformStamped"]
        self._TF = t["tf2_msgs/msg/TFMessage"]
        self._PoseCov = t["geometry_msgs/msg/PoseWithCovariance"]
        self._PoseCovStamped = t["geometry_msgs/msg/PoseWithCovarianceStamped"]
        self._PoseStamped = t["geometry_msgs/msg/PoseStamped"]
        self._Quality = t[QUALITY_TYPE]
        self._Cloud, self._Field = t["sensor_msgs/msg/PointCloud2"], t["sensor_msgs/msg/PointField"]
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)  # chunks
        self._writer.open()
        self._connections: dict[str, object] = {}
        self._owner: dict[str, str] = {}  # topic -> the name it was made from
        self.messages = 0

    def stamp(self, t_ns: int) -> int:
        """The bag's stamp of a host monotonic instant."""
        return t_ns if self.utc_offset_ns is None else t_ns + self.utc_offset_ns

    def _topic(self, name: str, topic: str) -> str:
        """`topic`, made from `name`; TopicClashError if another name made it before."""
        owner = self._owner.setdefault(topic, name)
        if owner != name:
            raise TopicClashError(f"{owner!r} and {name!r} would both be {topic} in the bag")
        return topic

    # ------------------------------------------------------------ plumbing

    def _write(self, topic: str, msg: object, stamp_ns: int) -> None:
        conn = self._connections.get(topic)
        if conn is None:
            msgtype = msg.__msgtype__  # type: ignore[attr-defined]
            qos = {"/tf_static": _QOS_STATIC, "/tf": _QOS_TF}.get(topic, _QOS)
            conn = self._writer.add_connection(
                topic, msgtype, typestore=self.ts, offered_qos_profiles=[qos]
            )
            self._connections[topic] = conn
        data = self.ts.serialize_cdr(msg, msg.__msgtype__)  # type: ignore[attr-defined]
        self._writer.write(conn, stamp_ns, data)  # type: ignore[arg-type]
        self.messages += 1

    def _header(self, stamp_ns: int, frame_id: str) -> object:
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        return self._Header(stamp=self._Time(sec=sec, nanosec=nanosec), frame_id=frame_id)

    def _pose(self, p_m: Sequence[float], quat_wxyz: Sequence[float]) -> object:
        w, x, y, z = (float(q) for q in quat_wxyz)
        return self._Pose(
            position=self._Point(x=float(p_m[0]), y=float(p_m[1]), z=float(p_m[2])),
            orientation=self._Quat(x=x, y=y, z=z, w=w),
        )

    def _transform(
        self, stamp_ns: int, child: str, p_m: Sequence[float], quat_wxyz: Sequence[float]
    ) -> object:
        w, x, y, z = (float(q) for q in quat_wxyz)
        return self._TransformStamped(
            header=self._header(stamp_ns, self.world),
            child_frame_id=child,
            transform=self._Transform(
                translation=self._Vec3(x=float(p_m[0]), y=float(p_m[1]), z=float(p_m[2])),
                rotation=self._Quat(x=x, y=y, z=z, w=w),
            ),
        )

    def _frame(
        self, stamp_ns: int, child: str, p_m: Sequence[float], quat_wxyz: Sequence[float]
    ) -> None:
        tf = self._TF(transforms=[self._transform(stamp_ns, child, p_m, quat_wxyz)])
        self._write("/tf", tf, stamp_ns)

    # ------------------------------------------------------------ what a session holds

    def pose(
        self,
        obj: str,
        component: str,
        t_ns: int,
        p_world_m: np.ndarray,
        quat_wxyz: np.ndarray,
        cov: np.ndarray,
        source: str,
        bridged_ms: float,
        accuracy_ok: bool,
    ) -> None:
        """One published pose: its frame on /tf, its pose with covariance, its quality."""
        stamp = self.stamp(int(t_ns))
        frame = f"{obj}/{component}"
        base = self._topic(frame, f"/hybridd/{token(obj)}/{token(component)}")
        self._frame(stamp, frame, p_world_m, quat_wxyz)
        flat = np.asarray(cov, float).reshape(36)
        pose = self._PoseCov(pose=self._pose(p_world_m, quat_wxyz), covariance=flat[_ROS_FLAT])
        header = self._header(stamp, self.world)
        self._write(f"{base}/pose", self._PoseCovStamped(header, pose), stamp)
        d = flat[::7].tolist()  # the diagonal
        quality = self._Quality(
            header=self._header(stamp, frame),
            source=source,
            bridged_ms=float(bridged_ms) if math.isfinite(bridged_ms) else math.nan,
            accuracy_ok=bool(accuracy_ok),
            pos_rms_mm=math.sqrt(max(d[3] + d[4] + d[5], 0.0)) * 1e3,
            rot_rms_deg=math.degrees(math.sqrt(max(d[0] + d[1] + d[2], 0.0))),
        )
        self._write(f"{base}/quality", quality, stamp)

    def truth(
        self, body: str, t_ns: int, p_world_m: Sequence[float], quat_wxyz: Sequence[float]
    ) -> None:
        """One ground-truth sample of a body."""
        stamp = self.stamp(int(t_ns))
        frame = f"truth/{body}"
        self._frame(stamp, frame, p_world_m, quat_wxyz)
        msg = self._PoseStamped(self._header(stamp, self.world), self._pose(p_world_m, quat_wxyz))
        topic = self._topic(frame, f"/truth/{'/'.join(token(c) for c in body.split('/'))}")
        self._write(f"{topic}/pose", msg, stamp)

    def beacon_frames(self, frames: Iterable[tuple[str, np.ndarray]], t_ns: int) -> None:
        """Each laser's `T_world_beacon` (4x4), once, on /tf_static."""
        from scipy.spatial.transform import Rotation

        stamp = self.stamp(int(t_ns))
        tfs = []
        for name, T in frames:
            q = Rotation.from_matrix(T[:3, :3]).as_quat(scalar_first=True)
            tfs.append(self._transform(stamp, f"laser/{name}", T[:3, 3], q))
        if tfs:
            self._write("/tf_static", self._TF(transforms=tfs), stamp)

    def laser_fixes(
        self, laser: str, t_ns: int, fixes: Sequence[tuple[int, tuple[float, float, float]]]
    ) -> None:
        """The PTs one laser cycle saw, (pt_id, position in the beacon frame, m), at its epoch."""
        stamp = self.stamp(int(t_ns))
        pts = np.array([[*pos, pt] for pt, pos in fixes], dtype="<f4").reshape(-1, 4)
        F = self._Field
        fields = [
            F(name=n, offset=4 * i, datatype=F.FLOAT32, count=1)
            for i, n in enumerate(("x", "y", "z", "pt_id"))
        ]
        cloud = self._Cloud(
            header=self._header(stamp, f"laser/{laser}"),
            height=1,
            width=len(pts),
            fields=fields,
            is_bigendian=False,
            point_step=16,
            row_step=16 * len(pts),
            data=np.frombuffer(pts.tobytes(), np.uint8),
            is_dense=True,
        )
        topic = self._topic(f"laser/{laser}", f"/hybridd/laser/{token(laser)}")
        self._write(f"{topic}/fixes", cloud, stamp)

    def close(self) -> None:
        self._writer.close()
