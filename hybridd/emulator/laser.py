"""An emulated LBT-1 laser beacon controller: timing, clock, and measurements.

The wire format and command handling live in `hybridd.protocols.lbt1.device`;
this module adds what makes it behave like the real controller in time: a
crystal clock with an offset and a drift (the host must fit it), one cycle
every `period_us` of that clock, each sentence on the wire about 2 ms after
its epoch and paced at the line rate, cycles dropped with `LBERR,3` when the
line is too slow for the period, silence until START and after a power cycle.

Sans-I/O in time: the runner (real time on a pseudo-terminal, or virtual time
offline) tells it the host time of every call; it returns what to write and
when the last byte of each write leaves the line.
"""

from __future__ import annotations

from concurrent.futures import Executor
from dataclasses import dataclass

import numpy as np

from hybridd.emulator.device import EmulatedDevice, Output
from hybridd.emulator.line import LineNoise
from hybridd.emulator.measurements import LaserBlock, LaserScene, sample_laser
from hybridd.emulator.prefetch import BlockCache
from hybridd.emulator.truth import TruthWriter
from hybridd.protocols.lbt1.device import LaserControllerProtocol

BLOCK = 64  # epochs sampled per vectorised call


@dataclass(frozen=True, slots=True)
class LaserTiming:
    period_us: int = 22000
    latency_ns: int = 2_000_000  # epoch to first byte on the wire
    latency_jitter_ns: int = 50_000
    drift_ppm: float = 37.0  # controller clock runs fast by this much
    clock_offset_us: int = 1_234_567_890  # controller clock at power-up


class EmulatedLaserController(EmulatedDevice):
    """One controller with its beacon pair, seeing the scenario's fixture PTs (through a
    `BeaconView`, one of several pairs along the floor; every worker's, `CrewView`)."""

    def __init__(
        self,
        scenario: LaserScene,
        *,
        t0_ns: int,
        rng: np.random.Generator,
        baudrate: int = 115200,
        timing: LaserTiming | None = None,
        noise: LineNoise | None = None,
        truth: TruthWriter | None = None,
        pt_ids: tuple[int, ...] = (1, 2, 3),
        name: str = "laser",
        executor: Executor | None = None,
    ) -> None:
        super().__init__(
            scenario, t0_ns=t0_ns, rng=rng, baudrate=baudrate, noise=noise, truth=truth, name=name
        )
        self.timing = timing or LaserTiming()
        self.pt_ids = pt_ids
        self.proto = LaserControllerProtocol(period_us=self.timing.period_us)
        self._blocks: BlockCache[LaserBlock] = BlockCache(self._sample_block, BLOCK, executor)
        self.cycles_sent = 0
        self.cycles_dropped = 0
        self._power_up(t0_ns)

    # ------------------------------------------------------------ clock

    def _power_up(self, t_ns: int) -> None:
        self.proto.power_cycle()
        self._clock_ref_ns = t_ns
        self._clock_ref_us = float(self.timing.clock_offset_us)
        self._seq = int(self.noise_rng.integers(0, 2**32))
        self._next_k = 0
        self._first_epoch_us: float | None = None
        self._blocks.clear()
        self._overrun_reported = False
        self.line.reset()

    def device_clock_us(self, t_ns: int) -> float:
        """The controller clock (unwrapped, float µs) at host time `t_ns`."""
        rate = 1.0 + self.timing.drift_ppm * 1e-6
        return self._clock_ref_us + (t_ns - self._clock_ref_ns) * rate / 1000.0

    def host_ns(self, device_us: float) -> int:
        rate = 1.0 + self.timing.drift_ppm * 1e-6
        return self._clock_ref_ns + round((device_us - self._clock_ref_us) * 1000.0 / rate)

    # ------------------------------------------------------------ host side

    def on_host_bytes(self, data: bytes, t_ns: int) -> list[Output]:
        """Commands from the host; replies go out as soon as the line is free."""
        was_started = self.proto.started
        reply = self.proto.receive_data(data)
        if self.proto.pop_clock_reset():
            self._clock_ref_ns, self._clock_ref_us = t_ns, 0.0
            if self._first_epoch_us is not None:  # keep cycling on the new clock
                self._first_epoch_us = self.timing.period_us * 1.0
                self._next_k = 0
                self._blocks.clear()
        if self.proto.started and not was_started:
            self._first_epoch_us = self.device_clock_us(t_ns) + self.timing.period_us
            self._next_k = 0
            self._blocks.clear()
            self.truth.write(
                {"type": "device", "device": self.name, "event": "start", "t_ns": t_ns}
            )
        if not self.proto.started and was_started:
            self._first_epoch_us = None
            self.truth.write({"type": "device", "device": self.name, "event": "stop", "t_ns": t_ns})
        if not reply:
            return []
        _, end = self.line.schedule(t_ns, len(reply))
        return [Output(end, reply)]

    def power_cycle(self, t_ns: int) -> None:
        """Unplugged and plugged back: stopped, and the clock starts from power-up."""
        self._power_up(t_ns)

    # ------------------------------------------------------------ measurements

    def _epoch_ns(self, k: int) -> int:
        assert self._first_epoch_us is not None
        return self.host_ns(self._first_epoch_us + k * self.timing.period_us)

    def next_due_ns(self) -> int | None:
        """Host time at which the next sentence is handed to the line, or None."""
        if self._first_epoch_us is None:
            return None
        return self._epoch_ns(self._next_k) + self.timing.latency_ns

    def _sample_block(self, k0: int) -> LaserBlock:
        epochs = np.array([self._epoch_ns(j) for j in range(k0, k0 + BLOCK)])
        return sample_laser(self.scenario, (epochs - self.t0_ns) / 1e9, self.rng)

    def pop_due(self, t_ns: int) -> list[Output]:
        """Every sentence whose time has come by host time `t_ns`."""
        out: list[Output] = []
        while (due := self.next_due_ns()) is not None and due <= t_ns:
            k = self._next_k
            self._next_k += 1
            epoch_ns = self._epoch_ns(k)
            block, i = self._blocks.get(k)
            seq = self._seq
            self._seq = (self._seq + 1) % 2**32
            t_us = int(self.device_clock_us(epoch_ns)) % 2**32
            fixes = []
            for j, pt_id in enumerate(self.pt_ids):
                st = str(block.status[i, j])
                fixes.append((pt_id, st, tuple(block.pts_m[i, j]) if st == "V" else None))
            sentence = self.proto.encode_cycle(seq, t_us, fixes)
            jitter = int(abs(self.noise_rng.normal(0.0, self.timing.latency_jitter_ns)))
            start, end = self.line.schedule(due + jitter, len(sentence))
            if start > epoch_ns + self.timing.period_us * 1000:  # the line cannot keep up
                self.line.free_at_ns = start  # undo: this cycle is never sent
                self.cycles_dropped += 1
                if not self._overrun_reported:
                    self._overrun_reported = True
                    err = self.proto.encode_error(3, "controller overrun")
                    _, e_end = self.line.schedule(start, len(err))
                    out.append(Output(e_end, err))
                continue
            self._overrun_reported = False
            wire, corrupted = self.noise.apply(sentence, self.noise_rng)
            out.append(Output(end, wire))
            self.cycles_sent += 1
            self.truth.write(
                {
                    "type": "laser",
                    "device": self.name,
                    "seq": seq,
                    "t_us": t_us,
                    "t_ns": epoch_ns,
                    "t_write_ns": end,
                    "status": "".join(f[1] for f in fixes),
                    "pts_beacon_m": [[round(float(v), 9) for v in p] for p in block.true_pts_m[i]],
                    "sent_pts_beacon_m": [[round(float(v), 9) for v in p] for p in block.pts_m[i]],
                    **({"corrupted": True} if corrupted else {}),
                }
            )
        return out
