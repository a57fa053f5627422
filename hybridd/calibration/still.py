"""Still windows in the two pose streams, and the averaged station poses in each.

Precalibration sets the fixture down at stations (stop and go). A station
is a span where BOTH streams are still: the fixture in the beacon frame and
the reference receiver relative to the transmitter turn slower than
`max_rot_deg_s` and move slower than `max_speed_mm_s`, for at least
`min_still_s`. Speeds are measured between poses averaged over `smooth_s`
(sensor noise would otherwise look like motion), on a common 20 Hz grid.
Each window is trimmed by `smooth_s / 2` at both ends, and the poses of each
stream inside it are averaged (`mean_pose`: chordal rotation mean, mean
position), which makes the streams' time offset irrelevant for the
stations as long as it is much shorter than the trim.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from hybridd.geometry.averaging import mean_pose

GRID_HZ = 20.0


@dataclass(frozen=True, slots=True)
class StillWindow:
    """One station: its time span (ns) and each stream's averaged pose and sample count."""

    start_ns: int
    end_ns: int
    T_beacon_fixture: np.ndarray
    T_transmitter_refrx: np.ndarray
    n_laser: int
    n_magnetic: int

    @property
    def seconds(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9


def _smoothed_speeds(
    t_ns: np.ndarray, T_a_b: np.ndarray, grid_ns: np.ndarray, half_ns: int
) -> tuple[np.ndarray, np.ndarray]:
    """(rad/s, m/s) on the grid between poses averaged over [g - half, g) and [g, g + half).

    The rotation mean is scipy's (`Rotation.mean`: the principal eigenvector of
    the summed quaternion outer products), taken for every grid point at once
    from running sums: the live collector asks every second, and one
    `Rotation.mean` per grid point cost it a second of the event loop per look
    at 45 s of data (it now also searches only past its settled stations).
    """
    rot = np.full(len(grid_ns), np.inf)
    lin = np.full(len(grid_ns), np.inf)
    lo = np.searchsorted(t_ns, grid_ns - half_ns)
    mid = np.searchsorted(t_ns, grid_ns)
    hi = np.searchsorted(t_ns, grid_ns + half_ns)
    ok = (mid - lo >= 2) & (hi - mid >= 2)
    if not ok.any():
        return rot, lin
    lo, mid, hi = lo[ok], mid[ok], hi[ok]
    q = Rotation.from_matrix(T_a_b[:, :3, :3]).as_quat()
    sum_qq = np.concatenate([np.zeros((1, 4, 4)), np.cumsum(q[:, :, None] * q[:, None, :], 0)])
    sum_p = np.concatenate([np.zeros((1, 3)), np.cumsum(T_a_b[:, :3, 3], 0)])
    q_before = np.linalg.eigh(sum_qq[mid] - sum_qq[lo])[1][..., -1]
    q_after = np.linalg.eigh(sum_qq[hi] - sum_qq[mid])[1][..., -1]
    dt_s = half_ns / 1e9
    turn = Rotation.from_quat(q_before).inv() * Rotation.from_quat(q_after)
    rot[ok] = turn.magnitude() / dt_s  # scipy's own angle (arccos loses it near still)
    p_before = (sum_p[mid] - sum_p[lo]) / (mid - lo)[:, None]
    p_after = (sum_p[hi] - sum_p[mid]) / (hi - mid)[:, None]
    lin[ok] = np.linalg.norm(p_after - p_before, axis=1) / dt_s
    return rot, lin


def still_windows(
    t_laser_ns: np.ndarray,
    T_beacon_fixture: np.ndarray,
    t_magnetic_ns: np.ndarray,
    T_transmitter_refrx: np.ndarray,
    *,
    max_rot_deg_s: float = 2.0,
    max_speed_mm_s: float = 5.0,
    min_still_s: float = 1.0,
    smooth_s: float = 1.0,
    grid_origin_ns: int | None = None,
) -> list[StillWindow]:
    """Spans where both streams are still for `min_still_s`, with their averaged poses.

    `grid_origin_ns`: the streams are the tail of longer ones that started there; the
    grid keeps their phase, so that a window whose first still point comes after a
    moving point at least half a smoothing span past the tail's start is the one the
    whole streams give (the live collector's searches past its settled stations).
    """
    tl = np.asarray(t_laser_ns, np.int64)
    tm = np.asarray(t_magnetic_ns, np.int64)
    lo, hi = max(tl[0], tm[0]), min(tl[-1], tm[-1])
    step = round(1e9 / GRID_HZ)
    if grid_origin_ns is not None:
        lo = grid_origin_ns + -(-(lo - grid_origin_ns) // step) * step  # the next grid point
    grid = np.arange(lo, hi, step, dtype=np.int64)
    half = round(smooth_s * 1e9 / 2)
    rl, vl = _smoothed_speeds(tl, T_beacon_fixture, grid, half)
    rm, vm = _smoothed_speeds(tm, T_transmitter_refrx, grid, half)
    max_rot = np.radians(max_rot_deg_s)
    max_lin = max_speed_mm_s / 1000.0
    still = (rl < max_rot) & (rm < max_rot) & (vl < max_lin) & (vm < max_lin)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], still.astype(int), [0]])))
    out: list[StillWindow] = []
    trim = round(smooth_s * 1e9 / 2)
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        start, end = int(grid[a]) + trim, int(grid[b - 1]) - trim
        if (end - start) / 1e9 < min_still_s:
            continue
        ml = (tl >= start) & (tl <= end)
        mm = (tm >= start) & (tm <= end)
        if ml.sum() < 2 or mm.sum() < 2:
            continue
        out.append(
            StillWindow(
                start,
                end,
                mean_pose(T_beacon_fixture[ml]),
                mean_pose(T_transmitter_refrx[mm]),
                int(ml.sum()),
                int(mm.sum()),
            )
        )
    return out
