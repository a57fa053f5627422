"""From decoded records to observations: time stamps mapped, frames applied.

A laser controller serves every object whose PTs it sees: its feed maps each
cycle's epoch to host time once and hands each object the PTs that belong to
it, in the world frame. A magnetic tracker belongs to one object: its feed
gives each reading its measurement instant and a rotation matrix.

Both run once per record, for hundreds of records a second, on a handful of
values: one pass over a cycle's fixes, and numpy only for the one product
that maps the PTs into the world frame.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from hybridd.fusion.kernels import quat3
from hybridd.fusion.observations import LaserObservation, MagneticObservation
from hybridd.records import LaserCycle, MagneticRecord
from hybridd.timebase import LaserClock, SlotClock

QUAT_NORM_TOLERANCE = 0.05  # a reading's quaternion norm this far from 1 is no rotation's


class LaserFeed:
    """One controller's cycles, split per object, in the world frame."""

    def __init__(
        self,
        T_world_beacon: np.ndarray,
        clock: LaserClock,
        objects: dict[str, Iterable[int]],
        port: str = "",
    ) -> None:
        self.R_wb = T_world_beacon[:3, :3].copy()
        self.p_wb = T_world_beacon[:3, 3].copy()
        self._R_wb_T = self.R_wb.T  # rows of beacon-frame points times this: world-frame rows
        self.clock = clock
        self.objects = {name: frozenset(ids) for name, ids in objects.items()}
        self.port = port

    def observations(self, cycle: LaserCycle) -> dict[str, LaserObservation]:
        t_ns = self.clock.epoch_ns(cycle)
        out = {}
        for name, ids in self.objects.items():
            valid = []  # seen by both beacons, with a position
            seen = 0  # reported at all (V, A or B)
            for f in cycle.fixes:
                if f.pt_id in ids and f.status != "N":
                    seen += 1
                    if f.status == "V" and f.pos_m is not None:
                        valid.append(f)
            if valid:
                pts_world = np.array([f.pos_m for f in valid], float) @ self._R_wb_T
                pts_world += self.p_wb
            else:
                pts_world = np.empty((0, 3))
            out[name] = LaserObservation(
                t_ns, tuple([f.pt_id for f in valid]), pts_world, seen, self.port
            )
        return out


class MagneticFeed:
    """One tracker's readings with their measurement instants."""

    def __init__(self, clock: SlotClock, addresses: Sequence[int]) -> None:
        self.clock = clock
        self.addresses = frozenset(addresses)

    def observation(
        self, record: MagneticRecord, maybe_lost: bool = False
    ) -> MagneticObservation | None:
        """The reading, or None for one whose quaternion is not a rotation's (its norm more
        than `QUAT_NORM_TOLERANCE` off 1: bits flipped on the line in a record whose framing
        held; the device's are unit within their 14 bits). It still takes its slot."""
        t_ns = self.clock.measured_ns(record, maybe_lost)
        w, x, y, z = record.quat_wxyz
        if abs(w * w + x * x + y * y + z * z - 1.0) > 2 * QUAT_NORM_TOLERANCE:
            return None
        return MagneticObservation(
            t_ns, record.address, quat3(w, x, y, z), np.array(record.pos_m, float)
        )
