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
the correspondences further than 3 times the residual RMS from it left out
(a reflection, a PT half seen). The two controllers' epochs are mapped with
their configured latencies; one that is off shifts the other pair's points
along the walk, so the time offset between the pairs is fitted with the
transform (a grid then scipy's `minimize_scalar` over the residual,
re-interpolating the reference at each trial offset) and reported: the
correction to the other pair's `latency_ms`. The first cycles after a
controller (re)starts are left out: its clock mapping is still settling.

The fit is as good as the points' spread: a walk along the overlap spans
metres in one direction but only the fixture's size and the head's motion
in the others, so `BeaconRegistration.extent_m` (the points' standard
deviation along their principal axes) and `rot_sigma_deg` (the rotation's
predicted error about each of those axes) say how well the rotation about
the walk is pinned.
"""

from __future__ import annotations

import bisect
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.spatial.transform import Rotation

from hybridd.records import LaserCycle
from hybridd.timebase.laser_clock import LaserClock

MAX_GAP_NS = 50_000_000  # two reference cycles further apart do not bracket an epoch
REJECT_RMS = 3.0  # a correspondence further than this many residual RMS is left out
SETTLE_CYCLES = 50  # cycles after a controller's (re)start left out: its clock settles
MAX_OFFSET_NS = 5_000_000  # the time offset between two pairs is looked for within this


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
    rejected: int  # ... and left out as far from the fit (`REJECT_RMS`)
    rms_mm: float  # residual RMS of the fitted correspondences (3-D)
    extent_m: tuple[float, float, float]  # the points' spread along their principal axes
    rot_sigma_deg: tuple[float, float, float]  # predicted rotation error about each of them
    # added to the other's epochs, puts them on the reference's clock: negative, they came
    # out late, as from a `latency_ms` short by that much
    time_offset_ns: int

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
        if clock.cycles_mapped <= SETTLE_CYCLES:
            continue
        pts = {f.pt_id: np.array(f.pos_m) for f in cycle.fixes if f.status == "V" and f.pos_m}
        if pts:
            out[port].append(LaserSighting(t_ns, pts))
    for s in out.values():
        s.sort(key=lambda x: x.t_ns)
    return out


def correspondences(
    reference: list[LaserSighting],
    other: list[LaserSighting],
    max_gap_ns: int = MAX_GAP_NS,
    offset_ns: int = 0,
) -> tuple[np.ndarray, np.ndarray, int]:
    """(points in the reference frame (N, 3), the same in the other's (N, 3), cycles matched):
    each PT the other pair saw, where the reference saw it at that instant (the other's
    epoch plus `offset_ns`)."""
    t_ref = [s.t_ns for s in reference]
    ref_pts, other_pts, cycles = [], [], 0
    for s in other:
        t = s.t_ns + offset_ns
        k = bisect.bisect_right(t_ref, t)
        if k == 0 or k == len(t_ref):
            continue
        a, b = reference[k - 1], reference[k]
        if b.t_ns - a.t_ns > max_gap_ns:
            continue
        f = (t - a.t_ns) / (b.t_ns - a.t_ns)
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
    """The other pair's pose in the reference's frame and the time offset between them;
    ValueError if they never both saw the fixture (three correspondences at least, not all
    on a line)."""
    a, b, cycles = correspondences(reference, other, max_gap_ns)
    if len(a) < 3:
        raise ValueError(
            f"{other_name} and {reference_name} saw the fixture at the same time in "
            f"{cycles} cycles ({len(a)} PTs): walk it through the stretch both see"
        )

    def rms_at(offset_ns: float) -> float:
        a, b, _ = correspondences(reference, other, max_gap_ns, round(offset_ns))
        if len(a) < 3:
            return float("inf")
        _, keep, resid = _robust_fit(a, b)
        return float(np.sqrt(np.mean(resid[keep] ** 2)))

    grid = np.arange(-MAX_OFFSET_NS, MAX_OFFSET_NS + 1, 250_000)
    best = float(grid[int(np.argmin([rms_at(o) for o in grid]))])
    res = minimize_scalar(rms_at, bounds=(best - 250_000, best + 250_000), method="bounded",
                          options={"xatol": 1000.0})  # fmt: skip
    offset_ns = round(float(res.x))
    a, b, cycles = correspondences(reference, other, max_gap_ns, offset_ns)
    T, keep, resid = _robust_fit(a, b)
    centred = a[keep] - a[keep].mean(axis=0)
    spread = np.linalg.svd(centred, compute_uv=False) / np.sqrt(keep.sum())
    if spread[1] < 1e-3:
        raise ValueError(f"the points {other_name} and {reference_name} share lie on a line")
    # a rotation about a principal axis moves the points by their spread about it
    sigma_m = np.sqrt(np.mean(resid[keep] ** 2) / 3)  # per axis, per point
    lever2 = np.array([spread[1] ** 2 + spread[2] ** 2, spread[0] ** 2 + spread[2] ** 2,
                       spread[0] ** 2 + spread[1] ** 2])  # fmt: skip
    rot_sigma = np.degrees(sigma_m / np.sqrt(keep.sum() * lever2))
    return BeaconRegistration(
        reference_name,
        other_name,
        T,
        cycles,
        int(keep.sum()),
        int((~keep).sum()),
        float(1e3 * np.sqrt(np.mean(resid[keep] ** 2))),
        tuple(float(x) for x in spread),  # type: ignore[arg-type]
        tuple(float(x) for x in rot_sigma),  # type: ignore[arg-type]
        offset_ns,
    )


def _robust_fit(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T, the correspondences kept, every one's residual norm): the fit, refitted without
    those further than `REJECT_RMS` residual RMS from it until none changes (5 rounds)."""
    keep = np.ones(len(a), dtype=bool)
    for _ in range(5):
        T = _fit(a[keep], b[keep])
        resid = np.linalg.norm(a - (b @ T[:3, :3].T + T[:3, 3]), axis=1)
        rms = np.sqrt(np.mean(resid[keep] ** 2))
        new = resid <= REJECT_RMS * max(rms, 1e-6)
        if np.array_equal(new, keep) or new.sum() < 3:
            break
        keep = new
    T = _fit(a[keep], b[keep])
    return T, keep, np.linalg.norm(a - (b @ T[:3, :3].T + T[:3, 3]), axis=1)


def _fit(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """T minimising sum |a - (R b + t)|^2."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    R, _ = Rotation.align_vectors(a - ca, b - cb)
    T = np.eye(4)
    T[:3, :3] = R.as_matrix()
    T[:3, 3] = ca - T[:3, :3] @ cb
    return T
