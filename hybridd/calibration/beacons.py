"""Where one beacon pair stands relative to another, from the fixture that both have seen.

A floor covered by several beacon pairs needs each pair's `T_world_beacon`.
Surveyed one by one, they disagree where the pairs overlap (0.05 deg of yaw
is 35 mm at 40 m), and there each pair's fixes pull the head its own way.
Walking the fixture through the overlap gives the same PTs in both pairs'
beacon frames at nearly the same instants. Each cycle of the other pair is
matched with the reference pair's PT positions at its epoch: linear
interpolation between the reference's two cycles around it (22 ms apart; a
head walking at 1.2 m/s curves off a straight line by well under 0.1 mm in
that time), both epochs on the host clock (`LaserClock`, as the tracker maps
them). The rigid transform between the two point sets is their least-squares
fit (scipy's `Rotation.align_vectors`, the Kabsch solution), refitted with
the correspondences further than 3 sigma from it left out (a reflection, a
PT half seen).

The fit is as good as the points' spread: a walk along the overlap spans
metres in one direction but only the fixture's size and the head's motion
in the others, so `BeaconRegistration.extent_m` (the points' standard
deviation along their principal axes) says how well the rotation about
the walk is pinned.
"""

from __future__ import annotations

import bisect
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from hybridd.records import LaserCycle
from hybridd.timebase.laser_clock import LaserClock

MAX_GAP_NS = 50_000_000  # two reference cycles further apart do not bracket an epoch
REJECT_SIGMA = 3.0


@dataclass(frozen=True)
class LaserSighting:
    """One cycle's valid PTs (seen by both beacons), at its epoch on the host clock."""

    t_ns: int
    pts_beacon_m: dict[int, np.ndarray]


@dataclass(frozen=True)
class BeaconRegistration:
    """`T_ref_other`: the other pair's beacon A in the reference pair's frame."""

    reference: str
    other: str
    T_ref_other: np.ndarray
    cycles: int  # the other pair's cycles matched with the reference's
    points: int  # PT correspondences fitted
    rejected: int  # ... and left out as further than 3 sigma from the fit
    rms_mm: float  # residual RMS of the fitted correspondences (3-D)
    extent_m: tuple[float, float, float]  # the points' spread along their principal axes

    def T_world_other(self, T_world_ref: np.ndarray) -> np.ndarray:
        """The other pair's `T_world_beacon`, given the reference's."""
        return np.asarray(T_world_ref, float) @ self.T_ref_other


def sightings(
    cycles: Iterable[tuple[str, LaserCycle]], clocks: Mapping[str, LaserClock]
) -> dict[str, list[LaserSighting]]:
    """Each port's cycles (in arrival order, as recorded) as sightings on the host clock; a
    port without a clock is left out."""
    out: dict[str, list[LaserSighting]] = {port: [] for port in clocks}
    for port, cycle in cycles:
        clock = clocks.get(port)
        if clock is None:
            continue
        t_ns = clock.epoch_ns(cycle)
        pts = {f.pt_id: np.array(f.pos_m) for f in cycle.fixes if f.status == "V" and f.pos_m}
        if pts:
            out[port].append(LaserSighting(t_ns, pts))
    for s in out.values():
        s.sort(key=lambda x: x.t_ns)
    return out


def correspondences(
    reference: list[LaserSighting], other: list[LaserSighting], max_gap_ns: int = MAX_GAP_NS
) -> tuple[np.ndarray, np.ndarray, int]:
    """(points in the reference frame (N, 3), the same in the other's (N, 3), cycles matched):
    each PT the other pair saw, where the reference saw it at that instant."""
    t_ref = [s.t_ns for s in reference]
    ref_pts, other_pts, cycles = [], [], 0
    for s in other:
        k = bisect.bisect_right(t_ref, s.t_ns)
        if k == 0 or k == len(t_ref):
            continue
        a, b = reference[k - 1], reference[k]
        if b.t_ns - a.t_ns > max_gap_ns:
            continue
        f = (s.t_ns - a.t_ns) / (b.t_ns - a.t_ns)
        matched = False
        for pt, p_other in s.pts_beacon_m.items():
            if pt in a.pts_beacon_m and pt in b.pts_beacon_m:
                ref_pts.append((1 - f) * a.pts_beacon_m[pt] + f * b.pts_beacon_m[pt])
                other_pts.append(p_other)
                matched = True
        cycles += matched
    return np.array(ref_pts).reshape(-1, 3), np.array(other_pts).reshape(-1, 3), cycles


def register(
    reference_name: str,
    reference: list[LaserSighting],
    other_name: str,
    other: list[LaserSighting],
    max_gap_ns: int = MAX_GAP_NS,
) -> BeaconRegistration:
    """The other pair's pose in the reference's frame; ValueError if they never both saw the
    fixture (three correspondences at least, not all on a line)."""
    a, b, cycles = correspondences(reference, other, max_gap_ns)
    if len(a) < 3:
        raise ValueError(
            f"{other_name} and {reference_name} saw the fixture at the same time in "
            f"{cycles} cycles ({len(a)} PTs): walk it through the stretch both see"
        )
    keep = np.ones(len(a), dtype=bool)
    for _ in range(5):
        T = _fit(a[keep], b[keep])
        resid = np.linalg.norm(a - (b @ T[:3, :3].T + T[:3, 3]), axis=1)
        sigma = np.sqrt(np.mean(resid[keep] ** 2) / 3)  # per axis
        new = resid <= REJECT_SIGMA * np.sqrt(3) * max(sigma, 1e-6)
        if np.array_equal(new, keep) or new.sum() < 3:
            break
        keep = new
    T = _fit(a[keep], b[keep])
    resid = np.linalg.norm(a[keep] - (b[keep] @ T[:3, :3].T + T[:3, 3]), axis=1)
    spread = np.linalg.svd(a[keep] - a[keep].mean(axis=0), compute_uv=False)
    extent = tuple(float(x) for x in spread / np.sqrt(keep.sum()))
    if extent[1] < 1e-3:
        raise ValueError(f"the points {other_name} and {reference_name} share lie on a line")
    return BeaconRegistration(
        reference_name,
        other_name,
        T,
        cycles,
        int(keep.sum()),
        int((~keep).sum()),
        float(1e3 * np.sqrt(np.mean(resid**2))),
        extent,  # type: ignore[arg-type]
    )


def _fit(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """T minimising sum |a - (R b + t)|^2."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    R, _ = Rotation.align_vectors(a - ca, b - cb)
    T = np.eye(4)
    T[:3, :3] = R.as_matrix()
    T[:3, 3] = ca - T[:3, :3] @ cb
    return T
