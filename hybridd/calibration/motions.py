"""Station input checks and the relative motions between stations.

A station i is a pair of still poses `(T_beacon_fixture_i, T_transmitter_refrx_i)`
taken with the transmitter and the beacon unmoved. Between stations a and b
the fixture moves by `B_ab = inv(T_beacon_fixture_a) @ T_beacon_fixture_b` and
the receiver by `A_ab = inv(T_transmitter_refrx_a) @ T_transmitter_refrx_b`,
and `B_ab @ X = X @ A_ab` (eqs (2)-(5), see `hybridd.geometry.chain`).

This module rejects input that cannot determine X (too few stations, broken
matrices, small or single-axis rotations) with a `CalibrationError` saying
what motion to add, and checks each pair's screw invariants (rotation angle
and translation along the axis are the same for B_ab and A_ab whatever X
is) to find grossly wrong stations before any X is computed.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from hybridd.calibration.errors import DegenerateMotionError, InvalidPoseError, TooFewStationsError
from hybridd.geometry.se3 import T_inv, rigidity_error

Pairs = Literal["all", "consecutive"]

MIN_STATIONS = 3
RIGID_TOL = 1e-6
MIN_PAIR_ROTATION_DEG = 10.0  # a pair rotating less than this carries little information
MIN_AXIS_SPREAD_DEG = 5.0  # the rotation axes must differ by more than this
ADVICE_ROTATE = "rotate the fixture by at least 20 degrees between stations"
ADVICE_AXIS = (
    "add a rotation about another axis (tilt the fixture by 20 degrees or more about an "
    "axis at least 30 degrees away from the others)"
)


def check_stations(T_beacon_fixture: np.ndarray, T_transmitter_refrx: np.ndarray) -> None:
    """Raise `TooFewStationsError` / `InvalidPoseError` unless both are (N >= 3, 4, 4) rigid."""
    for name, T in (
        ("T_beacon_fixture", T_beacon_fixture),
        ("T_transmitter_refrx", T_transmitter_refrx),
    ):
        if T.ndim != 3 or T.shape[1:] != (4, 4):
            raise InvalidPoseError(
                f"{name} must be a stack of 4x4 transforms (N, 4, 4), got {T.shape}"
            )
    if len(T_beacon_fixture) != len(T_transmitter_refrx):
        raise InvalidPoseError(
            f"{len(T_beacon_fixture)} fixture poses but {len(T_transmitter_refrx)} receiver poses: "
            "one of each per station"
        )
    n = len(T_beacon_fixture)
    if n < MIN_STATIONS:
        raise TooFewStationsError(
            f"{n} station(s): need at least {MIN_STATIONS} (two motions about different axes); "
            f"add stations and {ADVICE_ROTATE}"
        )
    for name, T in (
        ("T_beacon_fixture", T_beacon_fixture),
        ("T_transmitter_refrx", T_transmitter_refrx),
    ):
        err = rigidity_error(T)
        bad = np.flatnonzero(~(err <= RIGID_TOL))
        if len(bad):
            i = int(bad[0])
            what = "has NaN or inf" if not np.isfinite(err[i]) else f"is not rigid ({err[i]:.2g})"
            raise InvalidPoseError(
                f"station {i}: {name} {what}; stations {bad.tolist()} are bad - re-measure or "
                "drop them"
            )


def pair_indices(n: int, pairs: Pairs = "all") -> np.ndarray:
    """(M, 2) station index pairs: every pair a < b, or consecutive ones (a, a+1) only."""
    if pairs == "all":
        return np.array(list(combinations(range(n), 2)), int).reshape(-1, 2)
    if pairs == "consecutive":
        return np.column_stack([np.arange(n - 1), np.arange(1, n)])
    raise ValueError(f"pairs must be 'all' or 'consecutive', got {pairs!r}")


@dataclass(frozen=True, slots=True)
class Motions:
    """Relative motions for station pairs `ij` (M, 2): B (fixture) and A (receiver), (M, 4, 4)."""

    ij: np.ndarray
    B_ab: np.ndarray
    A_ab: np.ndarray

    @property
    def angle_B_deg(self) -> np.ndarray:
        return np.degrees(Rotation.from_matrix(self.B_ab[:, :3, :3]).magnitude())


def motions(
    T_beacon_fixture: np.ndarray, T_transmitter_refrx: np.ndarray, ij: np.ndarray
) -> Motions:
    """B_ab and A_ab for the station pairs `ij`."""
    a, b = ij[:, 0], ij[:, 1]
    B_ab = T_inv(T_beacon_fixture[a]) @ T_beacon_fixture[b]
    A_ab = T_inv(T_transmitter_refrx[a]) @ T_transmitter_refrx[b]
    return Motions(ij, B_ab, A_ab)


def informative(m: Motions, min_rotation_deg: float = MIN_PAIR_ROTATION_DEG) -> Motions:
    """The motions that rotate enough to carry information."""
    keep = m.angle_B_deg >= min_rotation_deg
    return Motions(m.ij[keep], m.B_ab[keep], m.A_ab[keep])


def check_observable(
    m_all: Motions,
    min_rotation_deg: float = MIN_PAIR_ROTATION_DEG,
    min_axis_spread_deg: float = MIN_AXIS_SPREAD_DEG,
) -> Motions:
    """The informative motions, or `DegenerateMotionError` if they cannot fix X.

    X is observable when two or more motions rotate by a useful angle about
    axes that are not parallel. Parallel axes (a turntable, or any planar
    motion: rotations about one vertical axis, translations in the floor
    plane) leave the rotation of X about that axis's conjugate and the
    translation of X along it undetermined.
    """
    m = informative(m_all, min_rotation_deg)
    if len(m.ij) == 0:
        biggest = float(m_all.angle_B_deg.max()) if len(m_all.ij) else 0.0
        raise DegenerateMotionError(
            f"rotations too small: the largest rotation between stations is {biggest:.1f} deg "
            f"(< {min_rotation_deg:g} deg); {ADVICE_ROTATE}"
        )
    axes = Rotation.from_matrix(m.B_ab[:, :3, :3]).as_rotvec()
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    # spread of the axis directions (sign-free): the smallest angle that bounds them all
    s = np.linalg.svd(axes, compute_uv=False)
    spread_deg = np.degrees(np.arctan2(s[1], s[0])) if len(s) > 1 else 0.0
    if len(m.ij) < 2 or spread_deg < min_axis_spread_deg:
        raise DegenerateMotionError(
            "all rotation axes between stations are parallel (within "
            f"{spread_deg:.1f} deg): planar or single-axis motion leaves X's translation along "
            f"that axis unobservable; {ADVICE_AXIS}"
        )
    return m


def screw_mismatch(
    m: Motions,
    sigma_rot_rad: np.ndarray,
    sigma_trans_m: np.ndarray,
) -> np.ndarray:
    """Per pair: the larger of |angle_B - angle_A| and |d_B - d_A| in sigmas (M,).

    The screw invariants of a motion, its rotation angle and its translation
    along the rotation axis, are unchanged by conjugation, so `B_ab` and
    `A_ab` share them whatever X is. `sigma_*` (M,) are the pairs' expected
    1-sigma errors of the two differences.
    """
    rvB = Rotation.from_matrix(m.B_ab[:, :3, :3]).as_rotvec()
    rvA = Rotation.from_matrix(m.A_ab[:, :3, :3]).as_rotvec()
    thB = np.linalg.norm(rvB, axis=1)
    thA = np.linalg.norm(rvA, axis=1)
    nB = rvB / np.maximum(thB, 1e-12)[:, None]
    nA = rvA / np.maximum(thA, 1e-12)[:, None]
    dB = np.einsum("ij,ij->i", nB, m.B_ab[:, :3, 3])
    dA = np.einsum("ij,ij->i", nA, m.A_ab[:, :3, 3])
    return np.maximum(np.abs(thB - thA) / sigma_rot_rad, np.abs(dB - dA) / sigma_trans_m)


def screw_outliers(
    T_beacon_fixture: np.ndarray,
    T_transmitter_refrx: np.ndarray,
    cov_fixture: np.ndarray,
    cov_refrx: np.ndarray,
    threshold_sigma: float = 6.0,
    scale_from_data: bool = False,
) -> np.ndarray:
    """Stations (N,) bool that fail the screw check with most of the others, X-free.

    Every pair is checked; a station whose pairs fail in the majority is
    dropped, worst first, and the rest re-counted, while three stations
    remain. The pair's sigmas come from the stations' covariances: the
    angle difference has variance of about the four rotation noises, the
    axial translation also picks up the rotation noise times the lever
    (the distance moved). With `scale_from_data` (the covariances are only
    typical figures) the mismatches are first divided by their median's
    excess over its expected value (about 1.05), if above 1.
    """
    n = len(T_beacon_fixture)
    ij = pair_indices(n, "all")
    m = motions(T_beacon_fixture, T_transmitter_refrx, ij)
    var_r = (
        np.trace(cov_fixture[:, :3, :3], axis1=1, axis2=2) / 3
        + np.trace(cov_refrx[:, :3, :3], axis1=1, axis2=2) / 3
    )
    var_t = (
        np.trace(cov_fixture[:, 3:, 3:], axis1=1, axis2=2) / 3
        + np.trace(cov_refrx[:, 3:, 3:], axis1=1, axis2=2) / 3
    )
    a, b = ij[:, 0], ij[:, 1]
    lever_B = np.linalg.norm(m.B_ab[:, :3, 3], axis=1)
    lever_A = np.linalg.norm(m.A_ab[:, :3, 3], axis=1)
    lever2 = np.maximum(lever_A, lever_B) ** 2
    sig_r = np.sqrt(2.0 * (var_r[a] + var_r[b]))
    sig_t = np.sqrt(2.0 * (var_t[a] + var_t[b]) + lever2 * (var_r[a] + var_r[b]))
    z = screw_mismatch(m, sig_r, sig_t)
    if scale_from_data:
        z = z / max(1.0, float(np.median(z)) / 1.05)
    fail = z > threshold_sigma
    out = np.zeros(n, bool)
    while n - out.sum() > MIN_STATIONS:
        live = ~out[a] & ~out[b]
        frac = np.zeros(n)
        for k in range(n):
            if out[k]:
                continue
            mine = live & ((a == k) | (b == k))
            frac[k] = fail[mine].mean() if mine.any() else 0.0
        worst = int(np.argmax(frac))
        if frac[worst] <= 0.5:
            break
        out[worst] = True
    return out
