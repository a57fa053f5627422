"""The flight recorder: the last seconds kept in memory, written as a capture on request.

A fake clock drives the window; the dump is read back with the capture reader,
event for event in order, and replayed by `hybridd replay` as any capture.
"""

from __future__ import annotations

import gc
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
    fr = FlightRecorder(2_000_000_000, clock=clock)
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
    assert window[0][2][4] == (0.1 * 29, 0.2, 0.3)  # the record's position
    # kept as plain tuples: the collector stops tracking them, a nesting level a collection
    # (so they do not lengthen the full collections; old objects would stay tracked)
    for _ in range(3):
        gc.collect()
    assert not any(gc.is_tracked(e) for e in window)


def test_a_dump_is_a_capture_and_tee_feeds_both(tmp_path):
    clock = Clock()
    fr = FlightRecorder(10_000_000_000, 1_780_000_000_000_000_000, clock=clock)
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
    doc = emulated_config({"laser": "/dev/null", "magnetic": "/dev/null"})
    tee.config(100, dumps(doc), {})  # a reload's file
    assert seen == ["reset"] + ["record", "wire", "poses"] * 3 + ["utc", "config"]
    path = tmp_path / "dump.jsonl"
    n = write_dump(path, fr.window(), dumps(doc), tmp_path, {}, 1_780_000_000_000_000_000)
    assert n == 12
    header, events = read_capture(path)
    assert header["utc_offset_ns"] == 1_780_000_000_000_000_000
    events = list(events)
    assert [e["type"] for e in events] == (["reset"] + ["magnetic", "bytes", "pose"] * 3
                                           + ["utc", "config"])  # fmt: skip
    assert events[1]["pos_m"] == [0.0, 0.2, 0.3] and events[-3]["p_m"] == [2.0, 2.0, 2.0]
    assert events[-1] == {"type": "config", "t_ns": 100, "config": dumps(doc), "files": {}}
    # a capture like any: replay reads it (one receiver's records, no laser: no poses)
    out = subprocess.run([sys.executable, "-m", "hybridd", "replay", str(path)],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert out.returncode == 0, out.stderr


def test_a_window_after_a_reload_is_dumped_with_the_file_in_force_at_its_start():
    """A reload's `config` event that has left the window is what its header must say."""
    clock = Clock()
    fr = FlightRecorder(1_000_000_000, clock=clock)
    assert fr.config_text is None  # the daemon's own, until a reload
    fr.config(clock.t_ns, "the reloaded file", {})
    for k in range(30):
        clock.t_ns += 100_000_000
        fr.record("worker1/magnetic", _rec(k), False)
    assert fr.config_text == "the reloaded file"
    assert all(kind == "record" for _, kind, _ in fr.window())


def test_a_dump_starts_with_each_ports_start_up_and_the_windows_utc_offset(tmp_path):
    """The start-up exchange (reset, commands, replies up to the first record) long before
    the window is put in front, so the bytes decode as live; the header's UTC offset is
    the one in force at the window's first event, not the latest."""
    clock = Clock()
    fr = FlightRecorder(1_000_000_000, 100, clock=clock)
    fr.reset("worker1/magnetic")
    fr.wire("worker1/magnetic", 1, "tx", b"startup")
    fr.wire("worker1/magnetic", 2, "rx", b"reply")
    clock.t_ns += 1_000
    fr.record("worker1/magnetic", _rec(0), False)  # streaming: the start-up ends here
    fr.wire("worker1/magnetic", 3, "rx", b"stream")  # not start-up
    clock.t_ns += 5_000_000_000
    fr.utc(clock.t_ns, 200)  # a step, then trimmed away below
    clock.t_ns += 2_000_000_000
    for k in range(1, 4):
        clock.t_ns += 100_000_000
        fr.record("worker1/magnetic", _rec(k), False)
    assert fr.utc_offset_ns == 200  # the step left the window: its offset is the window's
    kinds = [(kind, f[2] if kind == "wire" else None) for _, kind, f in fr.window()]
    assert kinds == [("reset", None), ("wire", "tx"), ("wire", "rx")] + [("record", None)] * 3
    doc = emulated_config({"laser": "/dev/null", "magnetic": "/dev/null"})
    path = tmp_path / "dump.jsonl"
    write_dump(path, fr.window(), dumps(doc), tmp_path, {}, fr.utc_offset_ns)
    header, events = read_capture(path)
    assert header["utc_offset_ns"] == 200
    assert [e["type"] for e in events] == ["reset", "bytes", "bytes"] + ["magnetic"] * 3


def test_dump_files_never_share_a_name(tmp_path):
    from hybridd.daemon.app import _new_dump_file

    a = _new_dump_file(tmp_path / "new" / "dir")  # made if missing
    b = _new_dump_file(tmp_path / "new" / "dir")
    assert a != b and a.exists() and b.exists() and a.name.startswith("hybridd-dump-")


def test_only_the_newest_dumps_are_kept(tmp_path):
    import os

    from hybridd.daemon.app import prune_dumps

    names = [f"hybridd-dump-20261222T0900{k:02d}Z.jsonl" for k in range(5)]
    for k, name in enumerate(names):
        (tmp_path / name).write_text("{}")
        os.utime(tmp_path / name, (1_000_000 + k, 1_000_000 + k))
    (tmp_path / "session.jsonl").write_text("{}")  # not a dump: left alone
    gone = prune_dumps(tmp_path, 2)
    assert [p.name for p in gone] == names[:3]
    assert sorted(p.name for p in tmp_path.iterdir()) == [*names[3:], "session.jsonl"]


def test_the_command_ignores_sigusr1_before_its_imports():
    """A dump asked for while the service starts (its imports take a second) must not kill
    it: the command sets SIGUSR1 aside before numpy is even imported."""
    spy = (
        "import signal, sys\n"
        "set_signal = signal.signal\n"
        "def spy(sig, handler):\n"
        "    if sig == signal.SIGUSR1:\n"
        "        print(handler == signal.SIG_IGN, 'numpy' in sys.modules, flush=True)\n"
        "    return set_signal(sig, handler)\n"
        "signal.signal = spy\n"
        "import hybridd.cli\n"
    )
    out = subprocess.run([sys.executable, "-c", spy], capture_output=True, text=True, check=True)
    assert out.stdout.splitlines() == ["True False"], out.stdout  # SIGHUP left as it was
    # `hybridd run`: SIGHUP too (it reloads once the daemon runs), as early
    spy = spy.replace("sig == signal.SIGUSR1", "sig in (signal.SIGUSR1, signal.SIGHUP)")
    spy = spy.replace("import hybridd.cli", "sys.argv[1:] = ['-v', 'run']\nimport hybridd.cli")
    out = subprocess.run([sys.executable, "-c", spy], capture_output=True, text=True, check=True)
    assert out.stdout.splitlines() == ["True False", "True False"], out.stdout
