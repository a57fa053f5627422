"""Records in, poses queued for the publisher: the estimator's side of the daemon.

The serial ports call `on_record` synchronously from their read callbacks
(the tracker is fast and deterministic, so records are applied in arrival
order with no queue in front of it). The poses it returns go into a bounded
queue towards the publisher: when the publisher falls behind, the oldest
poses are dropped and counted, so the estimator is never slowed by its
consumers. The publisher's drain is a callback the event loop runs soon
after poses were queued (`consume`), once per batch: waking a task through
an `asyncio.Event` instead cost 1.4 µs per record, the callback 0.35. An
exception from the tracker (a bug) is counted and logged, never raised into
the transport, which would close the port. The poses of a
component carrying cameras (the fixture) also go into its bounded history,
before the queue, for the cameras' `pose_at` queries.
"""

from __future__ import annotations

import asyncio
import logging
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from hybridd.fusion.observations import PoseEstimate
from hybridd.fusion.pose_history import PoseHistory
from hybridd.fusion.tracker import Tracker
from hybridd.output.payload import PoseMessage, message_of
from hybridd.recording.flight import Recorder
from hybridd.transport.stats import SourceTiming

log = logging.getLogger("hybridd.daemon")


@dataclass(slots=True)
class QueueStats:
    capacity: int
    enqueued: int = 0
    dropped: int = 0
    max_depth: int = 0

    def as_dict(self, depth: int) -> dict[str, int]:
        return {
            "capacity": self.capacity,
            "depth": depth,
            "max_depth": self.max_depth,
            "enqueued": self.enqueued,
            "dropped": self.dropped,
        }


@dataclass(slots=True)
class ComponentState:
    """What has been published for one (object, component).

    The latest pose is kept as its estimate and becomes a PoseMessage only when
    asked for (`last`: the status, the state query, the demo's table, a few
    times a second), not for each of the thousands of poses a second.
    """

    seq: int = 0  # the next sequence number
    timing: SourceTiming = field(default_factory=SourceTiming)
    last_payload: bytes = b""
    # (estimate, site, its seq, utc offset ns): message_of's arguments for `last`
    _last_pose: tuple[PoseEstimate, str, int, int] | None = field(default=None, repr=False)
    _last_message: PoseMessage | None = field(default=None, repr=False)

    def published(self, p: PoseEstimate, site: str, utc_offset_ns: int, payload: bytes) -> None:
        """`p` went out as `payload` with sequence number `seq`, which moves on by one."""
        self._last_pose = (p, site, self.seq, utc_offset_ns)
        self._last_message = None
        self.last_payload = payload
        self.seq += 1

    def track_restarted(self) -> None:
        """Its object is tracked anew (a reload remade it): its last pose, from the old
        track, is no longer given as the latest; the sequence numbers carry on."""
        self._last_pose = self._last_message = None
        self.last_payload = b""

    @property
    def last(self) -> PoseMessage | None:
        """The latest published pose as a message (None before the first)."""
        if self._last_message is None and self._last_pose is not None:
            self._last_message = message_of(*self._last_pose)
        return self._last_message


class PosePipeline:
    def __init__(
        self,
        tracker: Tracker,
        capacity: int,
        histories: dict[tuple[str, str], PoseHistory] | None = None,
    ) -> None:
        """`histories`: (object, component) -> the history its poses are kept in."""
        self.tracker = tracker
        self.histories = histories or {}
        self.queue: deque[PoseEstimate] = deque()
        self.capacity = capacity
        self.stats = QueueStats(capacity)
        self.tracker_errors = 0
        self._drain: Callable[[], None] | None = None  # the queue's consumer (`consume`)
        self._drain_due = False  # a call of it is scheduled
        self._loop: asyncio.AbstractEventLoop | None = None
        self._last_discarded: dict[str, int] = {}
        # `hybridd run --record FILE` and the flight recorder (hybridd.recording.flight)
        self.recorder: Recorder | None = None

    def on_record(self, port: str, record: object, discarded_bytes: int) -> None:
        """One decoded record from `port`; `discarded_bytes` is its decoder's counter now."""
        lost = discarded_bytes != self._last_discarded.get(port, discarded_bytes)
        self._last_discarded[port] = discarded_bytes
        rec = self.recorder
        if rec is not None:
            rec.record(port, record, lost)  # type: ignore[arg-type]
        try:
            poses = self.tracker.on_record(port, record, maybe_lost=lost)
            if rec is not None:
                rec.poses(poses)
        except Exception:
            self.tracker_errors += 1
            if self.tracker_errors <= 10 or self.tracker_errors % 1000 == 0:
                log.exception("tracker failed on a record from %s (%d)", port, self.tracker_errors)
            return
        if not poses:
            return
        if self.histories:
            for p in poses:
                h = self.histories.get((p.object, p.component))
                if h is not None:
                    h.add(p)
        q = self.queue
        for p in poses:
            if len(q) >= self.capacity:
                q.popleft()
                self.stats.dropped += 1
            q.append(p)
        self.stats.enqueued += len(poses)
        self.stats.max_depth = max(self.stats.max_depth, len(q))
        if not self._drain_due and self._drain is not None:
            self._schedule_drain()

    def consume(self, drain: Callable[[], None] | None) -> None:
        """From the event loop: have it call `drain` soon after poses were queued (the queue
        not empty), once for all the poses queued until then; None: no longer."""
        self._drain = drain
        self._loop = asyncio.get_running_loop() if drain is not None else None
        if drain is None:
            # a call still pending on a loop that may never run it must not block the next
            # consumer's scheduling (a spare call of a drain finds the queue empty)
            self._drain_due = False
        elif self.queue and not self._drain_due:
            self._schedule_drain()

    def _schedule_drain(self) -> None:
        assert self._loop is not None
        self._drain_due = True
        self._loop.call_soon(self._run_drain)

    def _run_drain(self) -> None:
        self._drain_due = False
        if self._drain is not None:
            self._drain()

    def reset_port(self, port: str) -> None:
        """The device on `port` (re)starts: its clock mapping and loss detection start again."""
        self.tracker.reset_port(port)
        self._last_discarded.pop(port, None)
        if self.recorder is not None:
            self.recorder.reset(port)
