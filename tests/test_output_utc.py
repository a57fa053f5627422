"""UTC stamps: one offset from host monotonic time, following the wall clock's steps.

Fake clocks stand in for the host's: the wall clock reads with jitter below
the step threshold (no step), then is set 37 s forward (NTP's first sync
after a boot with a wrong clock); the publisher's poses go out with the new
UTC time from the step on, and their monotonic stamps are untouched.
"""

from __future__ import annotations

import json

import numpy as np

from hybridd.daemon.pipeline import ComponentState
from hybridd.daemon.publisher import PosePublisher
from hybridd.fusion.observations import PoseEstimate
from hybridd.output.utc import STEP_NS, UtcClock

BOOT_UTC_NS = 1_780_000_000_000_000_000


class FakeHost:
    """A monotonic clock advanced by hand and a wall clock `offset_ns` past it, each
    wall reading off by the next of `jitter_ns` (cycled)."""

    def __init__(self, jitter_ns: list[int]) -> None:
        self.mono_ns = 5_000_000_000
        self.offset_ns = BOOT_UTC_NS
        self.jitter_ns = jitter_ns
        self.reads = 0

    def monotonic_ns(self) -> int:
        self.mono_ns += 300  # each read takes a little time
        return self.mono_ns

    def wall_ns(self) -> int:
        self.reads += 1
        return self.mono_ns + self.offset_ns + self.jitter_ns[self.reads % len(self.jitter_ns)]


def test_reads_jitter_is_not_a_step_and_a_set_clock_is():
    host = FakeHost(jitter_ns=[0, 40_000, -40_000, 15_000])
    utc = UtcClock(host.monotonic_ns, host.wall_ns)
    assert abs(utc.offset_ns - BOOT_UTC_NS) <= 50_000
    first = utc.offset_ns
    for _ in range(20):
        host.mono_ns += 1_000_000_000
        assert utc.follow() is None
    assert utc.offset_ns == first and utc.steps == 0
    assert utc.as_dict(host.mono_ns)["last_step_age_s"] is None
    assert utc.as_dict(host.mono_ns)["last_step_ms"] is None

    host.offset_ns += 37_000_000_000  # set 37 s forward
    step_ns = utc.follow()
    assert step_ns is not None and abs(step_ns - 37_000_000_000) <= 100_000
    assert utc.steps == 1 and abs(utc.offset_ns - (BOOT_UTC_NS + 37_000_000_000)) <= 50_000
    host.mono_ns += 2_000_000_000
    doc = utc.as_dict(host.mono_ns)
    assert doc["steps"] == 1 and abs(doc["last_step_ms"] - 37_000.0) < 0.2
    assert abs(doc["last_step_age_s"] - 2.0) < 0.01
    assert utc.follow() is None and utc.steps == 1  # the new offset holds


def test_a_step_just_above_the_threshold_is_taken_and_one_below_is_not():
    host = FakeHost(jitter_ns=[0])
    utc = UtcClock(host.monotonic_ns, host.wall_ns)
    host.offset_ns -= STEP_NS - 10_000
    assert utc.follow() is None
    host.offset_ns -= 20_000  # now STEP_NS + 10 us behind the first offset
    assert utc.follow() is not None and utc.last_step_ns < 0


class _Output:
    ros2 = None

    def __init__(self) -> None:
        self.payloads: list[bytes] = []

    def put_pose(self, obj: str, component: str, payload: bytes) -> None:
        self.payloads.append(payload)


def _pose(t_ns: int) -> PoseEstimate:
    return PoseEstimate(
        "worker1", "head", t_ns, np.eye(3), np.zeros(3), np.zeros(3), np.zeros(3),
        np.eye(6) * 1e-6, "laser", 0.0, True,
    )  # fmt: skip


def test_poses_after_a_step_carry_the_new_utc_time():
    host = FakeHost(jitter_ns=[0])
    utc = UtcClock(host.monotonic_ns, host.wall_ns)
    out = _Output()
    comps = {("worker1", "head"): ComponentState()}
    publisher = PosePublisher(None, out, comps, "site", "json", utc)  # type: ignore[arg-type]
    t_ns = host.mono_ns
    publisher.publish_one(_pose(t_ns))
    host.offset_ns += 37_000_000_000
    assert utc.follow() is not None
    publisher.publish_one(_pose(t_ns + 5_000_000))
    before, after = (json.loads(p) for p in out.payloads)
    assert after["t_mono_ns"] - before["t_mono_ns"] == 5_000_000
    assert abs(after["t_utc_ns"] - before["t_utc_ns"] - 37_005_000_000) <= 1_000
    assert comps[("worker1", "head")].last.t_utc_ns == after["t_utc_ns"]


def test_a_reading_stretched_by_preemption_is_not_taken_for_a_step():
    """Every (monotonic, wall, monotonic) triple 2 ms wide: the offset is not known to the
    step threshold, so nothing is adopted; once the reads are tight again, the step is."""
    host = FakeHost(jitter_ns=[0])
    utc = UtcClock(host.monotonic_ns, host.wall_ns)
    host.offset_ns += 5_000_000
    tight = host.monotonic_ns

    def stretched() -> int:
        host.mono_ns += 1_000_000  # the thread lost the CPU between reads
        return host.mono_ns

    utc._monotonic_ns = stretched
    assert utc.follow() is None and utc.steps == 0
    utc._monotonic_ns = tight
    assert utc.follow() is not None and utc.steps == 1


def test_the_daemon_records_a_step_in_its_capture():
    """`Daemon._follow_wall_clock`: a step adopted is written to the capture being recorded
    (where `hybridd export` takes the session's last offset from)."""
    from types import SimpleNamespace

    from hybridd.daemon.app import Daemon

    host = FakeHost(jitter_ns=[0])
    utc = UtcClock(host.monotonic_ns, host.wall_ns)
    written: list[tuple[int, int]] = []
    recorder = SimpleNamespace(utc=lambda t_ns, offset_ns: written.append((t_ns, offset_ns)))
    daemon = SimpleNamespace(utc=utc, pipeline=SimpleNamespace(recorder=recorder))
    Daemon._follow_wall_clock(daemon)  # type: ignore[arg-type]
    assert written == []
    host.offset_ns += 37_000_000_000
    Daemon._follow_wall_clock(daemon)  # type: ignore[arg-type]
    assert written == [(utc.last_step_at_ns, utc.offset_ns)]
