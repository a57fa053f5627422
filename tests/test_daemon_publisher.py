"""The publisher drains the pipeline's queue from a loop callback, owned by its task.

The pipeline schedules the publisher's drain once per batch of queued poses
(`PosePipeline.consume`) instead of waking a task per record; these check
that every pose still goes out in order, that poses queued before the task
started go out too, that an error in the drain ends the task (as it ended
the task's own loop before), and that a cancelled task stops draining.
"""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from hybridd.daemon.pipeline import ComponentState, PosePipeline
from hybridd.daemon.publisher import PosePublisher
from hybridd.fusion.observations import PoseEstimate
from hybridd.output.utc import UtcClock


def _pose(t_ns: int) -> PoseEstimate:
    return PoseEstimate(
        "worker1", "head", t_ns, np.eye(3), np.zeros(3), np.zeros(3), np.zeros(3),
        np.eye(6) * 1e-6, "laser", 0.0, True,
    )  # fmt: skip


class _Tracker:
    """One pose per record, at the record's value as its time."""

    def on_record(self, port: str, record: object, maybe_lost: bool = False):
        return [_pose(int(record))]  # type: ignore[call-overload]


class _Output:
    ros2 = None

    def __init__(self, fail_at: int | None = None) -> None:
        self.payloads: list[bytes] = []
        self.fail_at = fail_at

    def put_pose(self, obj: str, component: str, payload: bytes) -> None:
        if len(self.payloads) == self.fail_at:
            raise RuntimeError("a bug in the output")
        self.payloads.append(payload)


def _setup(fail_at: int | None = None) -> tuple[PosePipeline, PosePublisher, _Output]:
    pipeline = PosePipeline(_Tracker(), 100)  # type: ignore[arg-type]
    out = _Output(fail_at)
    comps = {("worker1", "head"): ComponentState()}
    return pipeline, PosePublisher(pipeline, out, comps, "site", "json", UtcClock.fixed(0)), out  # type: ignore[arg-type]


def test_every_pose_goes_out_in_order_including_those_queued_before_the_task():
    async def main() -> list[int]:
        pipeline, publisher, out = _setup()
        pipeline.on_record("p", 1, 0)  # before the publisher runs
        task = asyncio.create_task(publisher.run())
        for t in range(2, 6):
            pipeline.on_record("p", t, 0)
            if t % 2:
                await asyncio.sleep(0)  # two records, then the loop turns
        for _ in range(3):
            await asyncio.sleep(0)
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        pipeline.on_record("p", 9, 0)  # the task has stopped: queued, not published
        await asyncio.sleep(0)
        assert list(pipeline.queue) and pipeline.queue[0].t_ns == 9
        return [int(p.split(b'"t_mono_ns":')[1].split(b",")[0]) for p in out.payloads]

    assert asyncio.run(main()) == [1, 2, 3, 4, 5]


def test_an_error_in_the_drain_ends_the_task_with_it():
    async def main() -> None:
        pipeline, publisher, _ = _setup(fail_at=1)
        task = asyncio.create_task(publisher.run())
        await asyncio.sleep(0)
        pipeline.on_record("p", 1, 0)
        pipeline.on_record("p", 2, 0)
        await asyncio.wait_for(task, 1.0)

    with pytest.raises(RuntimeError, match="a bug in the output"):
        asyncio.run(main())
