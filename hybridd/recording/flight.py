"""The flight recorder: the daemon's last seconds, kept in memory, written as a capture on request.

Something goes wrong on the floor (a hand jumps, a worker's poses stop) and
nobody was recording. The daemon keeps every record, every byte on the
wire and every pose of the last `[service] flight_recorder_s` seconds, and
on `SIGUSR1` (`systemctl kill -s USR1 hybridd`) writes them into
`[service] dump_dir` as a capture, the file `hybridd run --record` would
have written for those seconds: `decode --port`, `replay`, `evaluate`,
`export` read it. Its replay starts a fresh estimator at the window's first
record, so its poses differ from the live ones it holds until the replay
has its first laser fix and has placed the transmitter (a second or so).

Kept as the objects themselves, a reference and a time stamp an event, so
the event loop pays an append and nothing is encoded until a dump; a dump
copies the window on the loop (a list of references) and encodes and
writes it in a thread, so the loop never waits for the file.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Protocol

from hybridd.fusion.observations import PoseEstimate
from hybridd.recording.capture import CaptureWriter
from hybridd.records import LaserCycle, MagneticRecord

Event = tuple[int, str, tuple]  # (host monotonic ns when kept, kind, the call's arguments)


class Recorder(Protocol):
    """What the daemon tells a recorder (`CaptureWriter`, `FlightRecorder`, `Tee`)."""

    def record(self, port: str, rec: LaserCycle | MagneticRecord, lost: bool) -> None: ...
    def wire(self, port: str, t_ns: int, direction: str, data: bytes) -> None: ...
    def reset(self, port: str) -> None: ...
    def poses(self, poses: list[PoseEstimate]) -> None: ...
    def utc(self, t_ns: int, offset_ns: int) -> None: ...


class FlightRecorder:
    """A capture's events of the last `span_ns`, oldest first (the `CaptureWriter` calls)."""

    def __init__(self, span_ns: int, clock: Callable[[], int] = time.monotonic_ns) -> None:
        self.span_ns = int(span_ns)
        self._clock = clock
        self.events: deque[Event] = deque()
        self.dumps = 0
        self.last_dump: str | None = None

    def _add(self, kind: str, args: tuple) -> None:
        now = self._clock()
        ev = self.events
        ev.append((now, kind, args))
        horizon = now - self.span_ns
        while ev[0][0] < horizon:
            ev.popleft()

    def record(self, port: str, rec: LaserCycle | MagneticRecord, lost: bool) -> None:
        self._add("record", (port, rec, lost))

    def wire(self, port: str, t_ns: int, direction: str, data: bytes) -> None:
        self._add("wire", (port, t_ns, direction, data))

    def reset(self, port: str) -> None:
        self._add("reset", (port,))

    def poses(self, poses: list[PoseEstimate]) -> None:
        if poses:
            self._add("poses", (poses,))

    def utc(self, t_ns: int, offset_ns: int) -> None:
        self._add("utc", (t_ns, offset_ns))

    def window(self) -> list[Event]:
        """The events kept now (a copy of the references: cheap, on the loop)."""
        return list(self.events)


def write_dump(
    path: str | Path,
    events: Sequence[Event],
    config_text: str,
    config_dir: str | Path,
    files: dict[str, str],
    utc_offset_ns: int | None,
) -> int:
    """`events` as a capture at `path`; the number of events written (run it in a thread)."""
    writer = CaptureWriter(path, config_text, config_dir, files, utc_offset_ns)
    try:
        for _, kind, args in events:
            getattr(writer, kind)(*args)
    finally:
        writer.close()
    return len(events)


class Tee:
    """The recorder calls, to each of several recorders (`--record` and the flight recorder)."""

    def __init__(self, recorders: Sequence[object]) -> None:
        self.recorders = list(recorders)

    def record(self, port: str, rec: LaserCycle | MagneticRecord, lost: bool) -> None:
        for r in self.recorders:
            r.record(port, rec, lost)  # type: ignore[attr-defined]

    def wire(self, port: str, t_ns: int, direction: str, data: bytes) -> None:
        for r in self.recorders:
            r.wire(port, t_ns, direction, data)  # type: ignore[attr-defined]

    def reset(self, port: str) -> None:
        for r in self.recorders:
            r.reset(port)  # type: ignore[attr-defined]

    def poses(self, poses: list[PoseEstimate]) -> None:
        for r in self.recorders:
            r.poses(poses)  # type: ignore[attr-defined]

    def utc(self, t_ns: int, offset_ns: int) -> None:
        for r in self.recorders:
            r.utc(t_ns, offset_ns)  # type: ignore[attr-defined]

    def close(self) -> None:
        for r in self.recorders:
            close = getattr(r, "close", None)
            if close is not None:
                close()
