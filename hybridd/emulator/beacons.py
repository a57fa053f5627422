"""Several laser beacon pairs along a longer floor, each seeing its own stretch of it.

A beacon pair's beams reach so far; a floor longer than that gets several
pairs, each with its own controller, its own surveyed `T_world_beacon`, its
own clock, and the daemon fuses them all (the design's "several beacon
pairs for a longer floor"). The emulator's floor is the default scenario's
40 m racetrack: one pair covers it all (`beacon_pairs(site, 1)`, the
default, the site's own beacon A); with two, the first covers the floor
up to x = 42 m and a second pair, at the far end facing back, from x = 38
m, so the worker walks out of one pair's reach into the other's, crossing
a 4 m stretch both see twice a lap.

`BeaconView` is the scenario as one pair sees it (the PTs in its beacon
frame, every PT `N` where the fixture is outside its stretch), what its
emulated controller samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hybridd.emulator.laser import LaserTiming
from hybridd.emulator.scenario import Scenario, Site
from hybridd.geometry import T_from_rotvec

SPLIT_X_M = 40.0  # the racetrack's centre line across: where the two stretches meet
OVERLAP_M = 4.0


@dataclass(frozen=True, slots=True)
class BeaconPair:
    name: str  # the controller's device and port name
    T_world_beacon: np.ndarray
    x_range_m: tuple[float, float]  # the stretch of floor (world x) its beams reach
    timing: LaserTiming = field(default_factory=LaserTiming)  # its own crystal and clock


def beacon_pairs(site: Site, n: int, overlap_m: float = OVERLAP_M) -> list[BeaconPair]:
    """The emulated floor's beacon pairs: one (the site's, everywhere) or two, whose
    stretches overlap by `overlap_m` (negative: a gap neither sees, which a worker walks
    through unseen)."""
    if n == 1:
        return [BeaconPair("laser", site.T_world_beacon, (-math.inf, math.inf))]
    if n == 2:
        far = T_from_rotvec([80.0, 0.0, 3.0], [0.0, 0.0, np.radians(195.0)])
        half = overlap_m / 2
        return [
            BeaconPair("laser", site.T_world_beacon, (-math.inf, SPLIT_X_M + half)),
            BeaconPair(
                "laser2",
                far,
                (SPLIT_X_M - half, math.inf),
                LaserTiming(latency_ns=2_500_000, drift_ppm=-21.0, clock_offset_us=987_654_321),
            ),
        ]
    raise ValueError(f"the emulated floor has 1 or 2 beacon pairs, not {n}")


class BeaconView:
    """The scenario through one beacon pair: what `sample_laser` asks of a scenario."""

    def __init__(self, scenario: Scenario, pair: BeaconPair) -> None:
        self.scenario = scenario
        self.pair = pair
        self.fixture_pts_m = scenario.fixture_pts_m

    def covered(self, t_s: np.ndarray) -> np.ndarray:
        """(N,) is the fixture inside the pair's stretch at `t_s`?"""
        x = self.scenario.body(np.atleast_1d(t_s))["fixture"][:, 0, 3]
        lo, hi = self.pair.x_range_m
        return (x >= lo) & (x <= hi)

    def pt_status(self, t_s: np.ndarray) -> np.ndarray:
        st = self.scenario.pt_status(t_s)
        st[~self.covered(t_s)] = "N"
        return st

    def pts_beacon_m(self, t_s: np.ndarray) -> np.ndarray:
        return self.scenario.pts_beacon_m(t_s, self.pair.T_world_beacon)
