"""The publisher task: poses from the pipeline's queue to payloads to Zenoh puts.

Runs on the event loop (a put with congestion control DROP never waits for
the network, see hybridd.output.publisher). Keeps, per component, the next
sequence number, the latest pose and payload (for the state and pose
queryables) and the publication rate. The payload is encoded from the
estimate straight (`encode_pose`); the message form of the latest pose is
built only when the status or a query asks for it. With the ROS 2 output
on (the output's `ros2` table), each pose is also put as a PoseStamped:
stamped with the measurement instant in UTC, in `frame_id`, its ROS
sequence number the pose's `seq` + 1 (rmw_zenoh counts from 1); with `tf`,
also on /tf as the transform from `frame_id` to `<object>/<component>`.
"""

from __future__ import annotations

import asyncio

from hybridd.daemon.pipeline import ComponentState, PosePipeline
from hybridd.fusion.observations import PoseEstimate
from hybridd.output.payload import Encoding, encode_pose
from hybridd.output.publisher import ZenohOutput
from hybridd.output.ros2 import pose_stamped_cdr, stamp_of, tf_message_cdr
from hybridd.output.utc import UtcClock


class PosePublisher:
    def __init__(
        self,
        pipeline: PosePipeline,
        output: ZenohOutput,
        components: dict[tuple[str, str], ComponentState],
        site: str,
        encoding: Encoding,
        utc: UtcClock,
    ) -> None:
        self.pipeline = pipeline
        self.output = output
        self.components = components
        self.site = site
        self.encoding: Encoding = encoding
        self.utc = utc  # its offset is read per pose: it follows the wall clock's steps
        self.unknown = 0  # poses of components not in the configuration (a bug if not 0)
        self.ros2_frame_id = output.ros2.frame_id if output.ros2 is not None else None
        self.ros2_tf = output.ros2 is not None and output.ros2.tf

    def publish_one(self, p: PoseEstimate) -> None:
        cs = self.components.get((p.object, p.component))
        if cs is None:
            self.unknown += 1
            return
        utc_offset_ns = self.utc.offset_ns
        payload = encode_pose(p, self.site, cs.seq, utc_offset_ns, self.encoding)
        cs.published(p, self.site, utc_offset_ns, payload)
        cs.timing.add(p.t_ns)
        self.output.put_pose(p.object, p.component, payload)
        if self.ros2_frame_id is not None:
            msg = cs.last
            assert msg is not None
            w, x, y, z = msg.quat_wxyz
            sec, nanosec = stamp_of(msg.t_utc_ns)
            frame, q_xyzw = self.ros2_frame_id, (x, y, z, w)
            cdr = pose_stamped_cdr(sec, nanosec, frame, msg.pos_m, q_xyzw)
            self.output.put_ros2(p.object, p.component, cdr, msg.seq + 1)
            if self.ros2_tf:
                child = f"{p.object}/{p.component}"
                self.output.put_tf(tf_message_cdr(sec, nanosec, frame, child, msg.pos_m, q_xyzw))

    def drain(self) -> None:
        """Publish every pose the pipeline has queued, oldest first."""
        q = self.pipeline.queue
        while q:
            self.publish_one(q.popleft())

    async def run(self) -> None:
        """Publish what the pipeline queues, until cancelled.

        The pipeline calls the drain from the event loop after it queued poses
        (`PosePipeline.consume`); this task owns it: an error in it ends the
        task (as it would have ended a loop of its own), cancelling it stops it.
        """
        failed: asyncio.Future[None] = asyncio.get_running_loop().create_future()

        def drain() -> None:
            try:
                self.drain()
            except Exception as exc:  # a bug: the task ends with it
                self.pipeline.consume(None)
                if not failed.done():
                    failed.set_exception(exc)

        self.pipeline.consume(drain)
        try:
            await failed
        finally:
            self.pipeline.consume(None)
