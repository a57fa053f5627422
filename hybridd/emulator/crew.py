"""Several workers on one floor: each with a fixture of their own, and a magnetic tracker.

The shop floor's users track a crew, not one worker. Each emulated worker
walks the same loop, spread out along it and through their own stops and
occlusions (the default scenario's timeline, led by a share of its cycle:
`Scenario(lead_s=...)`), with their own seeded drift, partial occlusions
and field. Every worker's fixture carries three PTs with ids of their own
(1-3, 4-6, ...), all reported by the floor's laser controller(s) in one
sentence; every worker has their own magnetic tracker on their own port
(`magnetic`, `magnetic2`, ...) with its own crystal. Worker 1 is the
one-worker floor's: the same motion, and their tracker's bytes the same
(the controller's sentences carry every worker's PTs, so its bytes are not).

An LBT-1 sentence holds at most 16 transponders in 512 bytes, and twelve
always fit (`hybridd.protocols.lbt1.budget`), so the emulated floor has four
workers at most; and the line must carry a cycle's sentence within the
period: at 115200 baud a second worker's PTs already overrun it at the far
end of the laser's range (on the emulated floor, from a third), and
lengthen every cycle's delay, so a crew wants the controller faster.

Magnetic trackers of workers who come close interfere (pulsed-DC
transmitters must be synchronised); that is not emulated.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from hybridd.emulator.magnetic import MagneticTiming
from hybridd.emulator.measurements import LaserScene
from hybridd.emulator.scenario import CYCLE_S, Scenario, ScenarioName

PTS_PER_FIXTURE = 3
# a crew's PTs in one sentence: 5-11 ms on the wire here, 22-42 ms at 115200
CREW_LASER_BAUD = 460800
MAX_WORKERS = 4  # three PTs each: twelve always fit an LBT-1 sentence (`budget`)


@dataclass(frozen=True, slots=True)
class Worker:
    """One emulated worker: their motion (`scenario`) and their devices' names."""

    index: int  # 1, 2, ...
    scenario: Scenario

    @property
    def name(self) -> str:
        return worker_name(self.index)

    @property
    def pt_ids(self) -> tuple[int, ...]:
        return worker_pt_ids(self.index)

    @property
    def device(self) -> str:
        """The magnetic tracker's device and port name."""
        return magnetic_device(self.index)

    @property
    def body_prefix(self) -> str:
        """Prefix of this worker's bodies in the truth's pose lines (worker 1: none, as on a
        one-worker floor)."""
        return "" if self.index == 1 else f"{self.name}/"

    @property
    def magnetic_timing(self) -> MagneticTiming:
        """Each tracker its own crystal: worker 1's is the one-worker floor's."""
        base = MagneticTiming()
        return MagneticTiming(crystal_ppm=base.crystal_ppm + 13.0 * (self.index - 1))


def default_laser_baud(workers: int) -> int:
    """The emulated controller's line speed: the LBT-1's default for one worker, faster for
    a crew."""
    return 115200 if workers == 1 else CREW_LASER_BAUD


def worker_name(index: int) -> str:
    """Worker `index`'s tracked object's name in the emulated configuration."""
    return f"worker{index}"


def worker_pt_ids(index: int) -> tuple[int, ...]:
    """Worker `index`'s PT ids: 1-3, 4-6, ..."""
    first = PTS_PER_FIXTURE * (index - 1) + 1
    return tuple(range(first, first + PTS_PER_FIXTURE))


def workers_in(ports: Mapping[str, object]) -> int:
    """How many workers' magnetic ports a floor's `ports` has (1 if none)."""
    n = 1
    while magnetic_device(n + 1) in ports:
        n += 1
    return n


def magnetic_device(index: int) -> str:
    """Worker `index`'s magnetic tracker's device and port name: `magnetic`, `magnetic2`..."""
    return "magnetic" if index == 1 else f"magnetic{index}"


def worker_seed(seed: int, index: int) -> int:
    """Worker `index`'s scenario seed: worker 1 has the floor's own."""
    if index == 1:
        return seed
    return int(np.random.SeedSequence((seed, index)).generate_state(1)[0])


def crew(
    scenario: ScenarioName, *, seconds: float, seed: int, receivers: int, workers: int
) -> list[Worker]:
    """The floor's workers, spread along the loop: worker k leads the timeline by
    (k - 1) / workers of its cycle."""
    if not 1 <= workers <= MAX_WORKERS:
        raise ValueError(f"the emulated floor has 1 to {MAX_WORKERS} workers, not {workers}")
    if workers > 1 and scenario != "default":
        raise ValueError(f"the {scenario} scenario has one fixture: one worker")
    return [
        Worker(
            k,
            Scenario(
                scenario,
                seconds=seconds,
                seed=worker_seed(seed, k),
                receivers=receivers,
                lead_s=(k - 1) * CYCLE_S / workers,
            ),
        )
        for k in range(1, workers + 1)
    ]


class CrewView:
    """Every worker's PTs as one controller sees them, in id order: what `sample_laser`
    asks of a scene."""

    def __init__(self, views: list[LaserScene]) -> None:
        self.views = views

    def pts_beacon_m(self, t_s: np.ndarray) -> np.ndarray:
        return np.concatenate([v.pts_beacon_m(t_s) for v in self.views], axis=1)

    def pt_status(self, t_s: np.ndarray) -> np.ndarray:
        return np.concatenate([v.pt_status(t_s) for v in self.views], axis=1)
