"""Time offset between the laser and magnetic streams, from how fast each turns.

Both sensors see the same head turn: the fixture's angular speed in the
beacon frame and the reference receiver's angular speed relative to the
transmitter rise and fall together (exactly so while the transmitter is
still; closely while it rides on the worker's back, whose own turning adds
an uncorrelated part). The magnitude of the angular speed needs no X and no
common frame. Both magnitudes are resampled on a common 1 kHz grid, lightly
smoothed (a box of `smooth_s`, the same for both, so no relative lag is
added), and cross-correlated (Pearson, over the samples both streams cover,
so laser outages are simply left out); the integer-ms peak is refined by a
parabola through its neighbours and then by a bounded scalar search of the
correlation with the magnetic speed interpolated at fractional lags.

Sign convention: `offset_ms = +d` means the MAGNETIC STAMPS ARE LATE by d ms:
an instant stamped t by the laser is stamped t + d by the magnetic stream;
correct with `t_magnetic_ns - round(d * 1e6)`.

Stop-and-go data (the precalibration's still stations) has no motion to
correlate while it matters: there, average the still windows instead
(`hybridd.calibration.still.still_windows`), which makes the offset
irrelevant for the still poses.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.spatial.transform import Rotation

GRID_HZ = 1000.0
MAX_GAP_S = 0.1  # consecutive samples further apart than this are not differenced


@dataclass(frozen=True, slots=True)
class TimeOffset:
    """`offset_ms` > 0: magnetic stamps are late. `correlation`: Pearson r at the peak."""

    offset_ms: float
    correlation: float
    overlap_s: float
    coarse_ms: float


def angular_velocity(t_ns: np.ndarray, T_a_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(midpoint stamps ns (M,), body-frame angular velocity rad/s (M, 3)) of a pose stream.

    From consecutive poses, `log(R_k^T R_k+1) / dt`; pairs further apart
    than `MAX_GAP_S` (an outage) are dropped.
    """
    t = np.asarray(t_ns, np.int64)
    if len(t) < 2 or np.any(np.diff(t) <= 0):
        raise ValueError("a stream needs two or more strictly increasing time stamps")
    R = Rotation.from_matrix(np.asarray(T_a_b, float)[:, :3, :3])
    dt_s = np.diff(t) / 1e9
    w = (R[:-1].inv() * R[1:]).as_rotvec() / dt_s[:, None]
    keep = dt_s <= MAX_GAP_S
    t_mid = t[:-1] + np.diff(t) // 2
    return t_mid[keep], w[keep]


def angular_speed(t_ns: np.ndarray, T_a_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(midpoint stamps ns, angular speed rad/s) between consecutive poses of a stream."""
    t_mid, w = angular_velocity(t_ns, T_a_b)
    return t_mid, np.linalg.norm(w, axis=1)


def _on_grid(t_ns: np.ndarray, v: np.ndarray, grid_ns: np.ndarray, box: int) -> np.ndarray:
    """Linear resampling of (M,) samples onto the grid, NaN across gaps, then a box mean."""
    out = np.interp(grid_ns, t_ns, v, left=np.nan, right=np.nan)
    k = np.clip(np.searchsorted(t_ns, grid_ns), 1, len(t_ns) - 1)
    out[(t_ns[k] - t_ns[k - 1]) > MAX_GAP_S * 1e9] = np.nan
    if box > 1:
        valid = np.isfinite(out)
        num = _box_sum(np.where(valid, out, 0.0), box)
        cnt = _box_sum(valid.astype(float), box)
        out = np.where(cnt > box - 0.5, num / box, np.nan)
    return out


def _box_sum(x: np.ndarray, box: int) -> np.ndarray:
    """Centred moving sum over `box` samples (running sums: O(n) for any box)."""
    c = np.concatenate([[0.0], np.cumsum(x)])
    lo = np.clip(np.arange(len(x)) - box // 2, 0, len(x))
    hi = np.clip(lo + box, 0, len(x))
    return c[hi] - c[lo]


def _speed_on_grid(t_ns: np.ndarray, w: np.ndarray, grid_ns: np.ndarray, box: int) -> np.ndarray:
    """|box-smoothed angular velocity| on the grid: smoothing before the magnitude averages
    the sensor noise out instead of rectifying it into the signal."""
    comps = [_on_grid(t_ns, w[:, j], grid_ns, box) for j in range(3)]
    return np.sqrt(comps[0] ** 2 + comps[1] ** 2 + comps[2] ** 2)


def _pearson(a: np.ndarray, b: np.ndarray) -> float:
    m = np.isfinite(a) & np.isfinite(b)
    if m.sum() < 10:
        return -1.0
    a, b = a[m] - a[m].mean(), b[m] - b[m].mean()
    den = np.sqrt((a @ a) * (b @ b))
    return float(a @ b / den) if den > 0 else -1.0


def _masked_pearson_lags(a: np.ndarray, b: np.ndarray, max_lag: int) -> np.ndarray:
    """Pearson r of (a[i], b[i + k]) over the samples finite in both, k = -max_lag..max_lag.

    The six sums per lag (count, means, squares, product) are cross-
    correlations, done at once with real FFTs.
    """
    va, vb = np.isfinite(a), np.isfinite(b)
    a0, b0 = np.where(va, a, 0.0), np.where(vb, b, 0.0)
    n = len(a)
    L = 1 << int(np.ceil(np.log2(2 * n)))
    fa = {
        k: np.conj(np.fft.rfft(x, L))
        for k, x in {"v": va.astype(float), "a": a0, "aa": a0 * a0}.items()
    }
    fb = {k: np.fft.rfft(x, L) for k, x in {"v": vb.astype(float), "b": b0, "bb": b0 * b0}.items()}

    def xc(x: str, y: str) -> np.ndarray:  # sum_i x[i] y[i + k] for k = -max_lag..max_lag
        c = np.fft.irfft(fa[x] * fb[y], L)
        return np.concatenate([c[L - max_lag :], c[: max_lag + 1]])

    cnt = np.maximum(np.round(xc("v", "v")), 1.0)
    sa, sb = xc("a", "v"), xc("v", "b")
    cov = xc("a", "b") - sa * sb / cnt
    var_a = xc("aa", "v") - sa * sa / cnt
    var_b = xc("v", "bb") - sb * sb / cnt
    r = cov / np.sqrt(np.maximum(var_a * var_b, 1e-300))
    return np.where(cnt >= 10, r, -1.0)


def settled(t_ns: np.ndarray, T: np.ndarray, skip_s: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A live stream's samples without its first `skip_s` (the clock mapping settles over
    them: a magnetic stamp there came 5.6 ms after the next one, and one such pair's speed
    swamped the correlation, which read anything from -1.6 to +9.7 ms where the truth was
    0) and without any stamp not after the one before it."""
    t_ns = np.asarray(t_ns, np.int64)
    if not len(t_ns):
        return t_ns, np.asarray(T)
    keep = t_ns >= t_ns[0] + round(skip_s * 1e9)
    keep &= t_ns > np.maximum.accumulate(np.r_[np.iinfo(np.int64).min, t_ns[:-1]])
    return t_ns[keep], np.asarray(T)[keep]


def estimate_time_offset(
    t_laser_ns: np.ndarray,
    T_beacon_fixture: np.ndarray,
    t_magnetic_ns: np.ndarray,
    T_transmitter_refrx: np.ndarray,
    *,
    max_offset_ms: float = 200.0,
    smooth_s: float = 0.08,
    grid_hz: float = GRID_HZ,
) -> TimeOffset:
    """The magnetic stream's lateness in ms (see the module docstring), during motion."""
    tl, wl = angular_velocity(t_laser_ns, T_beacon_fixture)
    tm, wm = angular_velocity(t_magnetic_ns, T_transmitter_refrx)
    step_ns = round(1e9 / grid_hz)
    lo, hi = max(tl[0], tm[0]), min(tl[-1], tm[-1])
    if hi - lo < 2e9:
        raise ValueError("the streams overlap by less than 2 s: cannot estimate an offset")
    grid = np.arange(lo, hi, step_ns, dtype=np.int64)
    box = max(1, round(smooth_s * grid_hz))
    gl = _speed_on_grid(tl, wl, grid, box)

    def corr_at(lag_ms: float) -> float:  # magnetic stamp t + lag matches laser stamp t
        shifted = _speed_on_grid(tm - round(lag_ms * 1e6), wm, grid, box)
        return _pearson(gl, shifted)

    step_ms = 1e3 / grid_hz
    max_lag = round(max_offset_ms / step_ms)
    gm = _speed_on_grid(tm, wm, grid, box)
    c = _masked_pearson_lags(gl, gm, max_lag)
    j = int(np.argmax(c))
    coarse = float(j - max_lag) * step_ms
    frac = 0.0
    if 0 < j < len(c) - 1:
        den = c[j - 1] - 2 * c[j] + c[j + 1]
        if den < 0:
            frac = float(np.clip(0.5 * (c[j - 1] - c[j + 1]) / den, -0.5, 0.5)) * step_ms
    # continuous refinement: the magnetic samples re-gridded at fractional lags
    res = minimize_scalar(
        lambda lag: -corr_at(lag),
        bounds=(coarse + frac - step_ms, coarse + frac + step_ms),
        method="bounded",
        options={"xatol": 1e-3},
    )
    best = coarse + frac
    lag = float(res.x) if -res.fun >= corr_at(best) else best
    return TimeOffset(
        offset_ms=lag, correlation=corr_at(lag), overlap_s=(hi - lo) / 1e9, coarse_ms=coarse
    )


def offset_uncertainty_ms(
    t_laser_ns: np.ndarray,
    T_beacon_fixture: np.ndarray,
    t_magnetic_ns: np.ndarray,
    T_transmitter_refrx: np.ndarray,
    pieces: int = 4,
    min_correlation: float = 0.5,
) -> tuple[float, list[float]]:
    """The offset's standard error (ms) from `pieces` disjoint stretches of the streams,
    and their own offsets: the spread of the estimates where the motion differs. Stop-and-
    go moves correlate as well as 0.996 and still land 2-4 ms apart, so the correlation
    alone does not say how far to trust one. NaN with fewer than two stretches that give
    one (each needs 2 s of both and `min_correlation`)."""
    t_l, t_m = np.asarray(t_laser_ns, np.int64), np.asarray(t_magnetic_ns, np.int64)
    lo, hi = max(t_l[0], t_m[0]), min(t_l[-1], t_m[-1])
    edges = np.linspace(lo, hi, pieces + 1)
    found: list[float] = []
    for a, b in itertools.pairwise(edges):
        ml, mm = (t_l >= a) & (t_l < b), (t_m >= a) & (t_m < b)
        try:
            est = estimate_time_offset(
                t_l[ml], T_beacon_fixture[ml], t_m[mm], T_transmitter_refrx[mm]
            )
        except (ValueError, IndexError):
            continue
        if est.correlation >= min_correlation:
            found.append(est.offset_ms)
    if len(found) < 2:
        return math.nan, found
    return float(np.std(found, ddof=1) / math.sqrt(len(found))), found
