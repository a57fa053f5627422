"""An emulated Ascension-style magnetic tracker (one transmitter, K receivers on one line).

Command handling and the record format live in
`hybridd.protocols.ascension.device`; this module adds the timing of the
MotionStar of the seed paper: receivers measured one after another in 5 ms
slots (a cycle of K receivers takes 5K ms), each record handed to the line
when its slot ends, its measurement instant in the middle of the slot, paced
at the line rate. The slot clock has its own crystal error; there is no
device time stamp on this wire, so the host has only arrival times and the
known cycle to go by.
"""

from __future__ import annotations

from concurrent.futures import Executor
from dataclasses import dataclass

import numpy as np

from hybridd.emulator.device import EmulatedDevice, Output
from hybridd.emulator.line import LineNoise
from hybridd.emulator.measurements import MagneticBlock, sample_magnetic
from hybridd.emulator.prefetch import BlockCache
from hybridd.emulator.scenario import Scenario
from hybridd.emulator.truth import TruthWriter
from hybridd.protocols.ascension.device import AscensionDeviceProtocol

BLOCK_SLOTS = 128


@dataclass(frozen=True, slots=True)
class MagneticTiming:
    slot_ns: int = 5_000_000
    crystal_ppm: float = -21.0
    measure_to_slot_end_ns: int = 2_500_000  # the reading's instant lies mid-slot


class EmulatedMagneticTracker(EmulatedDevice):
    """A MotionStar-like flock; addresses are the receivers' FBB addresses."""

    def __init__(
        self,
        scenario: Scenario,
        *,
        t0_ns: int,
        rng: np.random.Generator,
        addresses: tuple[int, ...] | None = None,
        baudrate: int = 115200,
        timing: MagneticTiming | None = None,
        noise: LineNoise | None = None,
        truth: TruthWriter | None = None,
        name: str = "magnetic",
        model_id: str = "MOTIONSTAR",
        executor: Executor | None = None,
    ) -> None:
        super().__init__(
            scenario, t0_ns=t0_ns, rng=rng, baudrate=baudrate, noise=noise, truth=truth, name=name
        )
        self.addresses = tuple(addresses or scenario.addresses)
        self.timing = timing or MagneticTiming()
        self.proto = AscensionDeviceProtocol(list(self.addresses), model_id=model_id)
        self.records_sent = 0
        self.records_dropped = 0
        self._stream_start_ns: int | None = None
        self._points_left = 0
        self._slot = 0
        self._blocks: BlockCache[MagneticBlock] = BlockCache(
            self._sample_block, BLOCK_SLOTS, executor
        )

    @property
    def slot_ns(self) -> float:
        return self.timing.slot_ns * (1.0 + self.timing.crystal_ppm * 1e-6)

    # ------------------------------------------------------------ host side

    def on_host_bytes(self, data: bytes, t_ns: int) -> list[Output]:
        was_streaming = self.proto.streaming
        reply = self.proto.receive_data(data)
        if self.proto.streaming and not was_streaming:
            self._start_slots(t_ns)
            self.truth.write(
                {"type": "device", "device": self.name, "event": "stream", "t_ns": t_ns}
            )
        elif was_streaming and not self.proto.streaming:
            self._stream_start_ns = None
            self.truth.write(
                {"type": "device", "device": self.name, "event": "point", "t_ns": t_ns}
            )
        points = self.proto.take_point_requests()
        if points and not self.proto.streaming:
            if self._stream_start_ns is None:
                self._start_slots(t_ns)
            self._points_left += points * len(self.proto.reporting_addresses())
        if not reply:
            return []
        _, end = self.line.schedule(t_ns, len(reply))
        return [Output(end, reply)]

    def _start_slots(self, t_ns: int) -> None:
        self._stream_start_ns = t_ns
        self._slot = 0
        self._blocks.clear()

    def power_cycle(self, t_ns: int) -> None:
        self.proto.reset()
        self._stream_start_ns = None
        self._points_left = 0
        self._blocks.clear()
        self.line.reset()

    # ------------------------------------------------------------ measurements

    def _slot_end_ns(self, j: int) -> int:
        assert self._stream_start_ns is not None
        return self._stream_start_ns + round((j + 1) * self.slot_ns)

    def next_due_ns(self) -> int | None:
        if self._stream_start_ns is None:
            return None
        if not self.proto.streaming and self._points_left <= 0:
            return None
        return self._slot_end_ns(self._slot)

    def _sample_block(self, j0: int) -> MagneticBlock:
        addrs = self.proto.reporting_addresses()
        js = range(j0, j0 + BLOCK_SLOTS)
        t_meas = np.array([self._slot_end_ns(j) for j in js]) - self.timing.measure_to_slot_end_ns
        address = np.array([addrs[j % len(addrs)] for j in js])
        return sample_magnetic(self.scenario, (t_meas - self.t0_ns) / 1e9, address, self.rng)

    def pop_due(self, t_ns: int) -> list[Output]:
        out: list[Output] = []
        while (due := self.next_due_ns()) is not None and due <= t_ns:
            j = self._slot
            self._slot += 1
            if not self.proto.streaming:
                self._points_left -= 1
                if self._points_left <= 0:
                    self._stream_start_ns = None
            block, i = self._blocks.get(j)
            address = int(block.address[i])
            record = self.proto.encode_record(
                address, tuple(block.pos_m[i]), tuple(block.quat_wxyz[i])
            )
            start, end = self.line.schedule(due, len(record))
            if start - due > 2 * self.timing.slot_ns:  # the line is too slow: the device skips
                self.line.free_at_ns = start
                self.records_dropped += 1
                continue
            wire, corrupted = self.noise.apply(record, self.noise_rng)
            out.append(Output(end, wire))
            self.records_sent += 1
            t_meas = due - self.timing.measure_to_slot_end_ns
            self.truth.write(
                {
                    "type": "magnetic",
                    "device": self.name,
                    "address": address,
                    "t_ns": t_meas,
                    "t_write_ns": end,
                    "pose_tx": _pose7(block.true_pos_m[i], block.true_quat_wxyz[i]),
                    "sent_pose_tx": _pose7(block.pos_m[i], block.quat_wxyz[i]),
                    **({"corrupted": True} if corrupted else {}),
                }
            )
        return out


def _pose7(pos_m: np.ndarray, quat_wxyz: np.ndarray) -> list[float]:
    return [round(float(v), 9) for v in (*pos_m, *quat_wxyz)]
