"""The flight recorder: the daemon's last seconds, kept in memory, written as a capture on request.

Something goes wrong on the floor (a hand jumps, a worker's poses stop) and
nobody was recording. The daemon keeps every record, every byte on the
wire and every pose of the last `[service] flight_recorder_s` seconds, and
on `SIGUSR1` (`systemctl kill -s USR1 hybridd`) writes them into
`[service] dump_dir` as a capture, the file `hybridd run --record` would
have written for those seconds, with each port's last start-up exchange
in front (however long ago it was) so that `decode --port` decodes the
bytes as live, at the scale the device reported. `replay`, `evaluate` and
`export` read it too. Its replay starts fresh estimators and clock mappings
at the window's first record: its poses come within a fraction of a
millimetre of the live ones it holds once it has a laser fix and has placed
the transmitter, but not bit for bit (their time stamps differ by the
clock mapping's few microseconds), so `replay --check` always reports
differences on a dump.

Kept as plain tuples of numbers, strings, bytes and arrays, which the
garbage collector stops tracking once they have survived a few collections
(a nesting level each): a window of some 100 000 events kept as the
records' and poses' own objects would lengthen every full collection the
daemon's start-up freeze keeps short (`hybridd.daemon.gc_pauses`; four
workers' 30 s, synthetic: the longest full collection 14 ms kept as
objects, 4 ms as tuples). The loop pays a tuple an event and encodes
nothing; a dump copies the window's references on the loop and encodes and
writes it in a thread that gives the GIL back every few events, so the loop
is held up by a few milliseconds at most, not for the seconds the encoding
takes.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Protocol

from hybridd.fusion.observations import PoseEstimate
from hybridd.recording.capture import CaptureWriter
from hybridd.records import LaserCycle, MagneticRecord, TransponderFix

Event = tuple[int, str, tuple]  # (host monotonic ns when kept, kind, its fields)
YIELD_EVERY = 64  # events the dump writer encodes between giving the GIL back


class Recorder(Protocol):
    """What the daemon tells a recorder (`CaptureWriter`, `FlightRecorder`, `Tee`)."""

    def record(self, port: str, rec: LaserCycle | MagneticRecord, lost: bool) -> None: ...
    def wire(self, port: str, t_ns: int, direction: str, data: bytes) -> None: ...
    def reset(self, port: str) -> None: ...
    def poses(self, poses: list[PoseEstimate]) -> None: ...
    def utc(self, t_ns: int, offset_ns: int) -> None: ...
    def config(self, t_ns: int, text: str, files: dict[str, str]) -> None: ...


class FlightRecorder:
    """A capture's events of the last `span_ns`, oldest first, and each port's start-up."""

    def __init__(
        self,
        span_ns: int,
        utc_offset_ns: int | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.span_ns = int(span_ns)
        self._clock = clock
        self.events: deque[Event] = deque()
        # the UTC offset in force at the window's first event (a capture header's)
        self.utc_offset_ns = utc_offset_ns
        # the configuration in force then, and its calibration files, if a reload changed
        # it (None: the daemon's own)
        self.config_text: str | None = None
        self.config_files: dict[str, str] | None = None
        # per port, its last start-up: from its `reset` to its first record
        self._startup: dict[str, list[Event]] = {}
        self._starting: set[str] = set()
        self.dumps = 0
        self.dump_errors = 0
        self.last_dump: str | None = None
        self.last_error: str | None = None

    def _add(self, kind: str, fields: tuple) -> Event:
        now = self._clock()
        ev = self.events
        event = (now, kind, fields)
        ev.append(event)
        horizon = now - self.span_ns
        while ev[0][0] < horizon:
            _, old_kind, old = ev.popleft()
            if old_kind == "utc":
                self.utc_offset_ns = old[1]
            elif old_kind == "config":
                self.config_text, self.config_files = old[1], old[2]
        return event

    def record(self, port: str, rec: LaserCycle | MagneticRecord, lost: bool) -> None:
        if isinstance(rec, MagneticRecord):
            fields = (port, lost, "m", rec.address, rec.pos_m, rec.quat_wxyz, rec.t_rx_ns,
                      rec.button)  # fmt: skip
        else:
            fixes = tuple((f.pt_id, f.status, f.pos_m) for f in rec.fixes)
            fields = (port, lost, "l", rec.seq, rec.t_us, rec.t_device_us, fixes, rec.t_rx_ns,
                      rec.lost_cycles, rec.wire_bytes)  # fmt: skip
        self._add("record", fields)
        self._starting.discard(port)

    def wire(self, port: str, t_ns: int, direction: str, data: bytes) -> None:
        event = self._add("wire", (port, t_ns, direction, data))
        if port in self._starting:
            self._startup[port].append(event)

    def reset(self, port: str) -> None:
        self._startup[port] = [self._add("reset", (port,))]
        self._starting.add(port)

    def poses(self, poses: list[PoseEstimate]) -> None:
        if poses:
            self._add("poses", tuple(
                (p.object, p.component, p.t_ns, p.R_world, p.p_world_m, p.v_world_m_s,
                 p.w_world_rad_s, p.cov, p.source, p.bridged_ms, p.accuracy_ok)
                for p in poses
            ))  # fmt: skip

    def utc(self, t_ns: int, offset_ns: int) -> None:
        self._add("utc", (t_ns, offset_ns))

    def config(self, t_ns: int, text: str, files: dict[str, str]) -> None:
        self._add("config", (t_ns, text, files))

    def window(self) -> list[Event]:
        """What a dump holds: each port's start-up from before the window, then the window
        (references copied: cheap, on the loop)."""
        events = list(self.events)
        first = events[0][0] if events else None
        earlier = [
            e for start in self._startup.values() for e in start if first is None or e[0] < first
        ]
        return sorted(earlier, key=lambda e: e[0]) + events


def _capture_call(writer: CaptureWriter, kind: str, fields: tuple) -> None:
    """One kept event, as the `CaptureWriter` call it stands for."""
    if kind == "record":
        port, lost, form, *rest = fields
        if form == "m":
            rec: LaserCycle | MagneticRecord = MagneticRecord(*rest)
        else:
            seq, t_us, t_device_us, fixes, t_rx_ns, lost_cycles, wire_bytes = rest
            rec = LaserCycle(seq, t_us, t_device_us,
                             tuple(TransponderFix(*f) for f in fixes), t_rx_ns, lost_cycles,
                             wire_bytes)  # fmt: skip
        writer.record(port, rec, lost)
    elif kind == "poses":
        writer.poses([PoseEstimate(*p) for p in fields])
    else:
        getattr(writer, kind)(*fields)


def write_dump(
    path: str | Path,
    events: Sequence[Event],
    config_text: str,
    config_dir: str | Path,
    files: dict[str, str],
    utc_offset_ns: int | None,
) -> int:
    """`events` as a capture at `path`; the number of events written. Run it in a thread:
    it gives the GIL back every `YIELD_EVERY` events."""
    writer = CaptureWriter(path, config_text, config_dir, files, utc_offset_ns)
    try:
        for i, (_, kind, fields) in enumerate(events):
            _capture_call(writer, kind, fields)
            if i % YIELD_EVERY == YIELD_EVERY - 1:
                time.sleep(0)  # let the event loop run
    finally:
        writer.close()
    return len(events)


class Tee:
    """The recorder calls, to each of several recorders (`--record` and the flight recorder)."""

    def __init__(self, recorders: Sequence[Recorder]) -> None:
        self.recorders = list(recorders)

    def record(self, port: str, rec: LaserCycle | MagneticRecord, lost: bool) -> None:
        for r in self.recorders:
            r.record(port, rec, lost)

    def wire(self, port: str, t_ns: int, direction: str, data: bytes) -> None:
        for r in self.recorders:
            r.wire(port, t_ns, direction, data)

    def reset(self, port: str) -> None:
        for r in self.recorders:
            r.reset(port)

    def poses(self, poses: list[PoseEstimate]) -> None:
        for r in self.recorders:
            r.poses(poses)

    def utc(self, t_ns: int, offset_ns: int) -> None:
        for r in self.recorders:
            r.utc(t_ns, offset_ns)

    def config(self, t_ns: int, text: str, files: dict[str, str]) -> None:
        for r in self.recorders:
            r.config(t_ns, text, files)

    def close(self) -> None:
        for r in self.recorders:
            close = getattr(r, "close", None)
            if close is not None:
                close()
