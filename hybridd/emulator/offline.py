"""The emulated shop floor in virtual time: a whole session's bytes, faster than real time.

The same device models as `hybridd simulate`, started by the same host
start-up sequences, but with a clock that jumps from one event to the next.
The result is what a host would have read: per port, the chunks of bytes with
their arrival times, plus the ground truth. Benchmarks and accuracy tests use
it to run minutes of data in seconds with every byte on the real wire format.
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from hybridd.emulator.device import Output
from hybridd.emulator.shopfloor import (
    POSE_RATE_HZ,
    Device,
    ShopFloorOptions,
    build_devices,
    header_event,
    pose_events,
)
from hybridd.emulator.truth import TruthWriter
from hybridd.protocols.actions import Await, FlushInput, Send, Sleep, Startup, StartupResult

T0_NS = 1_000_000_000_000  # virtual host clock at the scenario's start


class MemoryTruth(TruthWriter):
    """Ground truth kept in memory instead of a file."""

    def __init__(self) -> None:
        super().__init__(None)
        self.events: list[dict[str, object]] = []

    def write(self, event: dict[str, object]) -> None:
        self.events.append(event)


@dataclass(slots=True)
class Capture:
    """What a host would have read: `chunks[port]` is a list of (arrival ns, bytes)."""

    chunks: dict[str, list[tuple[int, bytes]]]
    truth: list[dict[str, object]]
    startup: dict[str, StartupResult] = field(default_factory=dict)
    t0_ns: int = T0_NS


class _VirtualPort:
    """Drives one device and one host decoder in virtual time."""

    def __init__(self, device: Device, decoder: object) -> None:
        self.device = device
        self.decoder = decoder
        self.pending: list[tuple[int, int, bytes]] = []
        self._n = itertools.count()
        self.chunks: list[tuple[int, bytes]] = []

    def push(self, outs: list[Output]) -> None:
        for o in outs:
            heapq.heappush(self.pending, (o.t_write_ns, next(self._n), o.data))

    def next_time(self) -> int | None:
        times = [
            t
            for t in (self.device.next_due_ns(), self.pending[0][0] if self.pending else None)
            if t is not None
        ]
        return min(times) if times else None

    def advance(self, t_ns: int, keep: bool) -> list[object]:
        """Deliver everything written up to `t_ns`.

        During the start-up (`keep=False`) the bytes go to the host decoder
        and its events are returned; afterwards they are kept as chunks.
        """
        self.push(self.device.pop_due(t_ns))
        events: list[object] = []
        while self.pending and self.pending[0][0] <= t_ns:
            t, _, data = heapq.heappop(self.pending)
            if keep:
                self.chunks.append((t, data))
            else:
                self.decoder.receive_data(data, t)  # type: ignore[attr-defined]
                events.extend(self.decoder.drain())  # type: ignore[attr-defined]
            self.push(self.device.pop_due(t))
        return events


def _run_startup(port: _VirtualPort, gen: Startup, t_ns: int) -> tuple[StartupResult, int]:
    reply: object | None = None
    try:
        action = next(gen)
        while True:
            if isinstance(action, Send):
                port.push(port.device.on_host_bytes(action.data, t_ns))
                reply = None
            elif isinstance(action, Sleep):
                t_ns += int(action.seconds * 1e9)
                port.advance(t_ns, keep=False)
                reply = None
            elif isinstance(action, FlushInput):
                port.advance(t_ns, keep=False)
                port.decoder.reset()  # type: ignore[attr-defined]
                reply = None
            elif isinstance(action, Await):
                deadline = t_ns + int(action.timeout_s * 1e9)
                reply = None
                while reply is None:
                    nxt = port.next_time()
                    if nxt is None or nxt > deadline:
                        t_ns = deadline
                        break
                    t_ns = max(t_ns, nxt)
                    for ev in port.advance(t_ns, keep=False):
                        if action.match(ev):
                            reply = ev
                            break
            action = gen.send(reply)
    except StopIteration as stop:
        return stop.value, t_ns


def capture(
    opts: ShopFloorOptions,
    startups: dict[str, Callable[[object], Startup]],
    decoders: dict[str, object],
    *,
    poses: bool = True,
) -> Capture:
    """Run the scenario of `opts` to its end in virtual time.

    `startups[port]` builds that port's host start-up from its decoder
    (`decoders[port]`), exactly as the live transport would; the decoders
    are used for the start-up only and are left ready to decode the chunks.
    """
    truth = MemoryTruth()
    workers, devices = build_devices(opts, T0_NS, truth)
    ports = {name: f"virtual:{name}" for name in devices}
    truth.write(header_event(opts, workers, devices, T0_NS, ports))
    vports = {name: _VirtualPort(dev, decoders[name]) for name, dev in devices.items()}
    results = {}
    for name, vp in vports.items():
        results[name], _ = _run_startup(vp, startups[name](vp.decoder), T0_NS)
    end_ns = T0_NS + int(opts.seconds * 1e9)
    for vp in vports.values():
        while (nxt := vp.next_time()) is not None and nxt <= end_ns:
            vp.advance(nxt, keep=True)
    if poses:
        t_s = np.arange(0.0, opts.seconds, 1.0 / POSE_RATE_HZ)
        truth.events.extend(pose_events(workers, T0_NS, t_s))
    return Capture({n: vp.chunks for n, vp in vports.items()}, truth.events, results)
