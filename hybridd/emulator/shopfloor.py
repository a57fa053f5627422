"""The emulated shop floor: a scenario, its devices, their ports and the ground truth.

A laser controller per beacon pair (one, or two along a longer floor:
`hybridd.emulator.beacons`) and one magnetic tracker per worker (one, or a
crew: `hybridd.emulator.crew`), each on its own pseudo-terminal, driven in real time on
the host's monotonic clock. `hybridd simulate` runs this; tests and the demo
run it in-process or as a subprocess. Offline (virtual-time) captures of the
same devices come from `hybridd.emulator.offline`.
"""

from __future__ import annotations

import asyncio
import contextlib
import heapq
import itertools
import math
import sys
import time
from concurrent.futures import Executor, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hybridd.emulator.beacons import OVERLAP_M, BeaconView, beacon_pairs
from hybridd.emulator.crew import CrewView, Worker, crew
from hybridd.emulator.device import Output
from hybridd.emulator.laser import EmulatedLaserController
from hybridd.emulator.line import LineNoise
from hybridd.emulator.magnetic import EmulatedMagneticTracker
from hybridd.emulator.measurements import LaserScene
from hybridd.emulator.pty_link import PtyLink
from hybridd.emulator.scenario import ScenarioName, component_name
from hybridd.emulator.truth import TruthWriter, matrix, pose7_stack

POSE_RATE_HZ = 100.0


@dataclass(frozen=True, slots=True)
class ShopFloorOptions:
    scenario: ScenarioName = "default"
    seconds: float = 120.0
    seed: int = 1
    receivers: int = 3  # per worker
    workers: int = 1  # each with a fixture and a magnetic tracker (`hybridd.emulator.crew`)
    beacon_pairs: int = 1  # laser controllers along the floor (`hybridd.emulator.beacons`)
    beacon_overlap_m: float = OVERLAP_M  # ... the stretch two of them both see (< 0: a gap)
    laser_baud: int = 115200
    magnetic_baud: int = 115200
    line_noise: LineNoise = field(default_factory=LineNoise)
    directory: Path = Path("/tmp/hybridd-sim")
    truth_path: Path | None = None  # default: directory / "truth.jsonl"


Device = EmulatedLaserController | EmulatedMagneticTracker


def build_devices(
    opts: ShopFloorOptions, t0_ns: int, truth: TruthWriter, executor: Executor | None = None
) -> tuple[list[Worker], dict[str, Device]]:
    """The workers and their devices, seeded from `opts.seed` (one stream per device)."""
    workers = crew(
        opts.scenario,
        seconds=opts.seconds,
        seed=opts.seed,
        receivers=opts.receivers,
        workers=opts.workers,
    )
    pairs = beacon_pairs(workers[0].scenario.site, opts.beacon_pairs, opts.beacon_overlap_m)
    # one stream per device: the first laser's and the first magnetic tracker's as with one
    # pair and one worker, the others' after them
    seeds = np.random.SeedSequence(opts.seed).spawn(len(pairs) + len(workers))
    devices: dict[str, Device] = {}
    pt_ids = tuple(i for w in workers for i in w.pt_ids)
    for k, pair in enumerate(pairs):
        views: list[LaserScene] = [
            w.scenario if len(pairs) == 1 else BeaconView(w.scenario, pair) for w in workers
        ]
        devices[pair.name] = EmulatedLaserController(
            views[0] if len(views) == 1 else CrewView(views),
            t0_ns=t0_ns,
            rng=np.random.default_rng(seeds[0 if k == 0 else 1 + k]),
            baudrate=opts.laser_baud,
            timing=pair.timing,
            noise=opts.line_noise,
            truth=truth,
            pt_ids=pt_ids,
            name=pair.name,
            executor=executor,
        )
    for w in workers:
        devices[w.device] = EmulatedMagneticTracker(
            w.scenario,
            t0_ns=t0_ns,
            rng=np.random.default_rng(seeds[1 if w.index == 1 else len(pairs) + w.index - 1]),
            baudrate=opts.magnetic_baud,
            timing=w.magnetic_timing,
            noise=opts.line_noise,
            truth=truth,
            name=w.device,
            executor=executor,
        )
    return workers, devices


def header_event(
    opts: ShopFloorOptions,
    workers: list[Worker],
    devices: dict[str, Device],
    t0_ns: int,
    ports: dict[str, str],
) -> dict[str, object]:
    """The truth's first line. Its one-worker fields (`seed`, `pt_ids`, `outages`, ...) are
    worker 1's; `workers` describes every worker."""
    laser = devices["laser"]
    magnetic = devices["magnetic"]
    assert isinstance(laser, EmulatedLaserController)
    assert isinstance(magnetic, EmulatedMagneticTracker)
    scenario = workers[0].scenario
    site = scenario.site
    return {
        "type": "header",
        "format": "hybridd-truth/1",
        "scenario": opts.scenario,
        "seed": opts.seed,
        "seconds": opts.seconds,
        "t0_ns": t0_ns,
        "ports": ports,
        "T_world_beacon": matrix(site.T_world_beacon),
        "X_fixture_refrx": matrix(site.X_fixture_refrx),
        "fixture_pts_m": scenario.fixture_pts_m.round(9).tolist(),
        "pt_ids": list(workers[0].pt_ids),
        "receivers": {str(a): component_name(a) for a in scenario.addresses},
        "laser": {
            "baud": opts.laser_baud,
            "pt_ids": list(laser.pt_ids),  # every worker's: what each cycle reports
            "period_us": laser.timing.period_us,
            "latency_ns": laser.timing.latency_ns,
            "drift_ppm": laser.timing.drift_ppm,
        },
        "magnetic": {
            "baud": opts.magnetic_baud,
            "slot_ns": magnetic.timing.slot_ns,
            "crystal_ppm": magnetic.timing.crystal_ppm,
            "measure_to_slot_end_ns": magnetic.timing.measure_to_slot_end_ns,
        },
        "beacon_pairs": [
            {
                "name": p.name,
                "T_world_beacon": matrix(p.T_world_beacon),
                "x_range_m": [x if math.isfinite(x) else None for x in p.x_range_m],
                "drift_ppm": p.timing.drift_ppm,
                "latency_ns": p.timing.latency_ns,
            }
            for p in beacon_pairs(site, opts.beacon_pairs, opts.beacon_overlap_m)
        ],
        "outages": [[o.start_s, o.end_s] for o in scenario.outages],
        "partials": [[p.start_s, p.end_s, list(p.hidden), p.status] for p in scenario.partials],
        "stations": [list(w) for w in scenario.station_windows_s],
        **({"workers": [_worker_entry(w, devices) for w in workers]} if len(workers) > 1 else {}),
    }


def _worker_entry(w: Worker, devices: dict[str, Device]) -> dict[str, object]:
    magnetic = devices[w.device]
    assert isinstance(magnetic, EmulatedMagneticTracker)
    return {
        "name": w.name,
        "seed": w.scenario.seed,
        "lead_s": w.scenario.lead_s,
        "pt_ids": list(w.pt_ids),
        "device": w.device,
        "body_prefix": w.body_prefix,
        "crystal_ppm": magnetic.timing.crystal_ppm,
        "outages": [[o.start_s, o.end_s] for o in w.scenario.outages],
        "partials": [[p.start_s, p.end_s, list(p.hidden), p.status] for p in w.scenario.partials],
    }


def pose_events(workers: list[Worker], t0_ns: int, t_s: np.ndarray) -> list[dict[str, object]]:
    """Ground-truth `pose` events at scenario times `t_s`: every worker's bodies, named with
    the worker's `body_prefix`."""
    bodies: dict[str, list[list[float]]] = {}
    for w in workers:
        parts = w.scenario.body(t_s)
        names = ["fixture", "transmitter", *(f"rx{a}" for a in w.scenario.addresses)]
        for n in names:
            bodies[w.body_prefix + n] = pose7_stack(parts[n])
    return [
        {
            "type": "pose",
            "t_ns": t0_ns + round(float(t) * 1e9),
            **{n: poses[i] for n, poses in bodies.items()},
        }
        for i, t in enumerate(t_s)
    ]


class ShopFloor:
    """Real-time emulation on pseudo-terminals. Use as an async context manager."""

    def __init__(self, opts: ShopFloorOptions) -> None:
        self.opts = opts
        opts.directory.mkdir(parents=True, exist_ok=True)
        self.t0_ns = time.monotonic_ns()
        self.truth_path = opts.truth_path or opts.directory / "truth.jsonl"
        self.truth = TruthWriter(self.truth_path)
        # the devices' sampling runs here, off the loop that paces the devices; the truth
        # poses on a thread of their own: queued behind them, a device's next block kept
        # the loop waiting (stalls of 0.2-0.4 s every 2 s with three workers on a slow host)
        self._executor = ThreadPoolExecutor(1, thread_name_prefix="hybridd-sim")
        self._truth_executor = ThreadPoolExecutor(1, thread_name_prefix="hybridd-sim-truth")
        self.workers, self.devices = build_devices(opts, self.t0_ns, self.truth, self._executor)
        self.scenario = self.workers[0].scenario
        self.links = {name: PtyLink(opts.directory / name) for name in self.devices}
        self.ports = {name: str(link.path) for name, link in self.links.items()}
        self.truth.write(header_event(opts, self.workers, self.devices, self.t0_ns, self.ports))
        self._pending: dict[str, list[tuple[int, int, bytes]]] = {n: [] for n in self.devices}
        self._wake: dict[str, asyncio.Event] = {}
        self._counter = itertools.count()
        self._tasks: list[asyncio.Task[None]] = []
        self.muted: set[str] = set()

    # ------------------------------------------------------------ control

    def unplug(self, name: str) -> None:
        loop = asyncio.get_running_loop()
        link = self.links[name]
        if link.master_fd is not None:
            loop.remove_reader(link.master_fd)
        link.unplug()
        self._pending[name].clear()
        self.truth.write(
            {"type": "device", "device": name, "event": "unplug", "t_ns": time.monotonic_ns()}
        )

    def mute(self, name: str) -> None:
        """The device hangs: the port stays open but nothing comes out of it."""
        self.muted.add(name)
        self._pending[name].clear()
        self.truth.write(
            {"type": "device", "device": name, "event": "mute", "t_ns": time.monotonic_ns()}
        )

    def unmute(self, name: str) -> None:
        """The hung device comes back (as after a power cycle: stopped)."""
        if name in self.muted:
            self.muted.discard(name)
            t = time.monotonic_ns()
            self.devices[name].power_cycle(t)
            self.truth.write({"type": "device", "device": name, "event": "unmute", "t_ns": t})
            self._wake[name].set()

    def replug(self, name: str) -> None:
        link = self.links[name]
        if link.plugged:
            return
        t = time.monotonic_ns()
        self.devices[name].power_cycle(t)
        link.plug()
        self._watch_commands(name)
        self.truth.write({"type": "device", "device": name, "event": "plug", "t_ns": t})
        self._wake[name].set()

    # ------------------------------------------------------------ running

    def _push(self, name: str, outs: list[Output]) -> None:
        for o in outs:
            heapq.heappush(self._pending[name], (o.t_write_ns, next(self._counter), o.data))

    def _watch_commands(self, name: str) -> None:
        link = self.links[name]
        assert link.master_fd is not None

        def readable() -> None:
            data = link.read()
            if data and name not in self.muted:
                self._push(name, self.devices[name].on_host_bytes(data, time.monotonic_ns()))
                self._wake[name].set()

        asyncio.get_running_loop().add_reader(link.master_fd, readable)

    async def _drive(self, name: str) -> None:
        device, link, pending, wake = (
            self.devices[name],
            self.links[name],
            self._pending[name],
            self._wake[name],
        )
        while True:
            now = time.monotonic_ns()
            if link.plugged:
                self._push(name, device.pop_due(now))
            while pending and pending[0][0] <= now:
                _, _, data = heapq.heappop(pending)
                if name not in self.muted:
                    link.write(data)
            nxt = [t for t in (device.next_due_ns(), pending[0][0] if pending else None) if t]
            timeout = max(0.0, (min(nxt) - time.monotonic_ns()) / 1e9) if nxt else None
            wake.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(wake.wait(), timeout)

    async def _write_poses(self) -> None:
        step_s = 1.0 / POSE_RATE_HZ
        loop = asyncio.get_running_loop()
        k = 0
        while True:
            now_s = (time.monotonic_ns() - self.t0_ns) / 1e9
            k_end = int(min(now_s, self.opts.seconds) / step_s)
            if k_end > k:
                t_s = np.arange(k, k_end) * step_s
                events = await loop.run_in_executor(
                    self._truth_executor, pose_events, self.workers, self.t0_ns, t_s
                )
                for ev in events:
                    self.truth.write(ev)
                k = k_end
            self.truth.flush()
            await asyncio.sleep(1.0)

    async def __aenter__(self) -> ShopFloor:
        # the sampling thread must hand the GIL back quickly to the writers
        sys.setswitchinterval(0.0005)
        for name in self.devices:
            self._wake[name] = asyncio.Event()
            self._watch_commands(name)
            self._tasks.append(asyncio.create_task(self._drive(name)))
        self._tasks.append(asyncio.create_task(self._write_poses()))
        return self

    async def __aexit__(self, *exc: object) -> None:
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await t
        loop = asyncio.get_running_loop()
        for link in self.links.values():
            if link.master_fd is not None:
                loop.remove_reader(link.master_fd)
            link.close()
        self._executor.shutdown(wait=True, cancel_futures=True)
        self._truth_executor.shutdown(wait=True, cancel_futures=True)
        self.truth.close()

    async def run_until_done(self) -> None:
        """Sleep until the scenario's duration has passed."""
        end_ns = self.t0_ns + int(self.opts.seconds * 1e9)
        while (left := end_ns - time.monotonic_ns()) > 0:
            await asyncio.sleep(min(left / 1e9, 0.5))
