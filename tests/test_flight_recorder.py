"""The flight recorder: the last seconds kept in memory, written as a capture on request.

A fake clock drives the window; the dump is read back with the capture reader,
event for event in order, and replayed by `hybridd replay` as any capture.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from hybridd.config.emulated import emulated_config
from hybridd.config.toml_out import dumps
from hybridd.fusion.observations import PoseEstimate
from hybridd.recording.capture import read_capture
from hybridd.recording.flight import FlightRecorder, Tee, write_dump
from hybridd.records import MagneticRecord


class Clock:
    def __init__(self) -> None:
        self.t_ns = 1_000_000_000

    def __call__(self) -> int:
        return self.t_ns


def _rec(k: int) -> MagneticRecord:
    return MagneticRecord(2, (0.1 * k, 0.2, 0.3), (1.0, 0.0, 0.0, 0.0), 1_000_000_000 + k, 0)


def _pose(k: int) -> PoseEstimate:
    return PoseEstimate("worker1", "left_hand", 1_000_000_000 + k, np.eye(3), np.full(3, k * 1.0),
                        np.zeros(3), np.zeros(3), np.eye(6) * 1e-6, "laser", 0.0, True)  # fmt: skip


def test_the_window_keeps_the_last_seconds_in_order():
    clock = Clock()
    fr = FlightRecorder(2_000_000_000, clock)
    for k in range(50):  # 5 s, an event of each kind every 100 ms
        clock.t_ns = 1_000_000_000 + k * 100_000_000
        fr.record("worker1/magnetic", _rec(k), k == 7)
        fr.wire("worker1/magnetic", clock.t_ns, "rx", bytes([k]))
        fr.poses([_pose(k)])
        fr.poses([])  # a record that gave no pose: nothing kept
    window = fr.window()
    assert [kind for _, kind, _ in window[:3]] == ["record", "wire", "poses"]
    assert window[-1][0] - window[0][0] <= 2_000_000_000
    assert len(window) == 3 * 21  # 2 s at 10 Hz, both ends in
    assert window[0][2][1].pos_m[0] == 0.1 * 29


def test_a_dump_is_a_capture_and_tee_feeds_both(tmp_path):
    clock = Clock()
    fr = FlightRecorder(10_000_000_000, clock)
    seen: list[str] = []

    class Spy:
        def __getattr__(self, name):
            return lambda *args: seen.append(name)

    tee = Tee([fr, Spy()])
    tee.reset("worker1/magnetic")
    for k in range(3):
        tee.record("worker1/magnetic", _rec(k), False)
        tee.wire("worker1/magnetic", 5 + k, "rx", b"\x01\x02")
        tee.poses([_pose(k)])
    tee.utc(99, 1_780_000_000_000_000_000)
    assert seen == ["reset"] + ["record", "wire", "poses"] * 3 + ["utc"]
    doc = emulated_config({"laser": "/dev/null", "magnetic": "/dev/null"})
    path = tmp_path / "dump.jsonl"
    n = write_dump(path, fr.window(), dumps(doc), tmp_path, {}, 1_780_000_000_000_000_000)
    assert n == 11
    header, events = read_capture(path)
    assert header["utc_offset_ns"] == 1_780_000_000_000_000_000
    events = list(events)
    assert [e["type"] for e in events] == (["reset"] + ["magnetic", "bytes", "pose"] * 3
                                           + ["utc"])  # fmt: skip
    assert events[1]["pos_m"] == [0.0, 0.2, 0.3] and events[-2]["p_m"] == [2.0, 2.0, 2.0]
    # a capture like any: replay reads it (one receiver's records, no laser: no poses)
    out = subprocess.run([sys.executable, "-m", "hybridd", "replay", str(path)],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert out.returncode == 0, out.stderr
