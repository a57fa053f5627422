"""What every emulated device shares: its scenario, clock origin, random streams, line, truth.

The device models (`laser`, `magnetic`) are sans-I/O in time: the runner
tells them the host time of every call, and they return `Output`s, the bytes
to write and when their last byte leaves the line.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hybridd.emulator.line import Line, LineNoise
from hybridd.emulator.measurements import LaserScene
from hybridd.emulator.scenario import Scenario
from hybridd.emulator.truth import TruthWriter


@dataclass(frozen=True, slots=True)
class Output:
    """Bytes to write, and when their last byte leaves the line (host ns)."""

    t_write_ns: int
    data: bytes


class EmulatedDevice:
    """Base of the emulated devices: the state they all keep."""

    def __init__(
        self,
        scenario: Scenario | LaserScene,
        *,
        t0_ns: int,
        rng: np.random.Generator,
        baudrate: int,
        noise: LineNoise | None,
        truth: TruthWriter | None,
        name: str,
    ) -> None:
        self.scenario = scenario
        self.t0_ns = t0_ns
        self.rng = rng
        # line noise draws apart from the readings: those run ahead in a worker thread
        self.noise_rng = np.random.default_rng(int(rng.integers(2**63)))
        self.noise = noise or LineNoise()
        self.truth = truth or TruthWriter(None)
        self.name = name
        self.line = Line(baudrate)
