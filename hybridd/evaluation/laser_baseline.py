"""A laser-only reference for the head: what extrapolating the laser alone achieves.

Most head poses are published at reference readings, 11 to 33 ms after
the newest laser epoch that has arrived: an LBT-1 sentence reaches the host
about 12.5 ms after its epoch (2 ms of processing and 10.4 ms on the wire
at 115200 baud), and a reference reading about 3.8 ms after its own
measurement. Every such pose extrapolates the laser's last fix. This
module measures how well a generic motion model does that on the laser
alone, as a yardstick for the estimator's head:

a constant-acceleration Kalman filter per channel (position x y z, and
the four quaternion components, renormalised), driven by white jerk, fed
the very PT positions the controller sent (registered into fixture poses
with the same registration the estimator uses), with the truth's
knowledge of which cycles saw the whole fixture, tuned with the truth
(the best of a sweep of jerk densities, scored on the very stamps it is
asked at), and asked at the estimator's own head time stamps with only
the laser cycles that had arrived by the time that pose was published. It
runs "with latency" (the real arrival times) and "without" (each cycle
usable from its own epoch), the second showing how much of the error the
laser's latency makes.

A reference, not a bound: the estimator also has the reference receiver,
and a model that knew the gait's rhythm could extrapolate better. Written
with numpy because every channel shares one covariance recursion (the noise
and the intervals are the same), which filterpy's per-filter objects would
repeat seven times; the recursion is the textbook one.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from hybridd.emulator.scenario import LASER_SIGMA_M, Scenario
from hybridd.evaluation.metrics import stat
from hybridd.evaluation.truth import one_beacon_pair, one_worker
from hybridd.geometry.fixture import FixtureGeometry

JERK_PSDS_POS = (10.0, 30.0, 100.0, 300.0, 1000.0)  # (m/s^3)^2/Hz
JERK_PSDS_QUAT = (3.0, 10.0, 30.0, 100.0, 300.0, 1000.0, 3000.0, 10000.0)  # (1/s^3)^2/Hz
WARMUP_FIXES = 45  # the filter's first second of fixes is its start, not its steady state
MATCH_S = 5e-4  # a pose stamped at an epoch carries the host's estimate of it, this close


@dataclass(frozen=True, slots=True)
class LaserFixes:
    """The laser cycles that saw the whole fixture: their epochs, arrivals and world poses."""

    epoch_s: np.ndarray  # (N,) scenario seconds
    arrival_s: np.ndarray  # (N,) the sentence's last byte on the host
    p_world_m: np.ndarray  # (N, 3) the registered fixture origin
    q_world_wxyz: np.ndarray  # (N, 4) its orientation, sign-continuous
    rot_sigma_rad: float  # one cycle's orientation noise per axis (the fixture's mean)


@dataclass(frozen=True, slots=True)
class BaselineErrors:
    """The reference filter's errors at a set of query stamps (NaN in its first second)."""

    pos_mm: np.ndarray
    rot_deg: np.ndarray
    jerk_psd_pos: float  # the sweep's best, (m/s^3)^2/Hz
    jerk_psd_quat: float  # (1/s^3)^2/Hz


def laser_fixes(truth: Sequence[dict], header: dict, scenario: Scenario) -> LaserFixes:
    """Register every fully seen cycle of a capture's truth log into a world fixture pose."""
    one_beacon_pair(header)
    one_worker(header)
    t0 = int(header["t0_ns"])
    n_pts = len(scenario.fixture_pts_m)
    geo = FixtureGeometry(np.asarray(header["fixture_pts_m"], float), tuple(header["pt_ids"]))
    T_world_beacon = np.asarray(header["T_world_beacon"], float)
    epochs, arrivals, ps, qs = [], [], [], []
    for e in truth:
        if e.get("type") != "laser" or e["status"] != "V" * n_pts:
            continue
        pts = np.asarray(e["sent_pts_beacon_m"], float).reshape(n_pts, 3)
        T = T_world_beacon @ geo.register(pts, sigma_m=LASER_SIGMA_M).T_beacon_fixture
        epochs.append((e["t_ns"] - t0) * 1e-9)
        arrivals.append((e["t_write_ns"] - t0) * 1e-9)
        ps.append(T[:3, 3])
        qs.append(Rotation.from_matrix(T[:3, :3]).as_quat(scalar_first=True))
    q = np.array(qs).reshape(-1, 4)
    for k in range(1, len(q)):  # one hemisphere along the track
        if q[k] @ q[k - 1] < 0:
            q[k] = -q[k]
    cov_rot = geo.covariance(sigma_m=LASER_SIGMA_M)[:3, :3]
    return LaserFixes(
        np.array(epochs),
        np.array(arrivals),
        np.array(ps).reshape(-1, 3),
        q,
        math.sqrt(np.trace(cov_rot) / 3.0),
    )


def baseline_errors(
    fixes: LaserFixes,
    scenario: Scenario,
    stamps_s: np.ndarray,
    published_s: Mapping[str, np.ndarray | None],
) -> dict[str, BaselineErrors]:
    """The reference filter's errors at `stamps_s`, per variant: each pose uses the fixes
    that had arrived when it was published (`published_s[key]`, as `replay` records it), or,
    given None, every fix up to its own stamp (a laser without latency). The filters and
    the truth are computed once for all the variants."""
    T_true = scenario.body(stamps_s)["fixture"]
    sig_p = LASER_SIGMA_M / math.sqrt(3.0)  # the circumcentre of three PTs, per axis
    # a small rotation theta moves each unit-quaternion component by about theta / 2
    sig_q = 0.5 * fixes.rot_sigma_rad
    x_pos = {psd: _ca_filter(fixes.epoch_s, fixes.p_world_m, psd, sig_p) for psd in JERK_PSDS_POS}
    x_quat = {
        psd: _ca_filter(fixes.epoch_s, fixes.q_world_wxyz, psd, sig_q) for psd in JERK_PSDS_QUAT
    }
    out = {}
    for key, published in published_s.items():
        if published is None:  # (a stamp at an epoch is the host's estimate of it: MATCH_S)
            last_fix = np.searchsorted(fixes.epoch_s, stamps_s + MATCH_S, side="right") - 1
        else:
            last_fix = np.searchsorted(fixes.arrival_s, published, side="right") - 1
        steady = last_fix >= WARMUP_FIXES
        last_fix = np.maximum(last_fix, 0)
        ahead_s = stamps_s - fixes.epoch_s[last_fix]
        pos = {psd: _pos_err_mm(x, T_true, last_fix, ahead_s) for psd, x in x_pos.items()}
        rot = {psd: _rot_err_deg(x, T_true, last_fix, ahead_s) for psd, x in x_quat.items()}
        best_pos = min(pos, key=lambda psd: stat(pos[psd][steady]).rms)
        best_rot = min(rot, key=lambda psd: stat(rot[psd][steady]).rms)
        pos_mm, rot_deg = pos[best_pos], rot[best_rot]
        pos_mm[~steady] = np.nan
        rot_deg[~steady] = np.nan
        out[key] = BaselineErrors(pos_mm, rot_deg, best_pos, best_rot)
    return out


def _pos_err_mm(
    x_filtered: np.ndarray, T_true: np.ndarray, last_fix: np.ndarray, ahead_s: np.ndarray
) -> np.ndarray:
    p_world_m = _extrapolate(x_filtered[last_fix], ahead_s)
    return 1e3 * np.linalg.norm(p_world_m - T_true[:, :3, 3], axis=1)


def _rot_err_deg(
    x_filtered: np.ndarray, T_true: np.ndarray, last_fix: np.ndarray, ahead_s: np.ndarray
) -> np.ndarray:
    R_world_est = Rotation.from_quat(_extrapolate(x_filtered[last_fix], ahead_s), scalar_first=True)
    R_world_true = Rotation.from_matrix(T_true[:, :3, :3])
    return np.degrees((R_world_true * R_world_est.inv()).magnitude())


def _ca_filter(t_s: np.ndarray, z: np.ndarray, jerk_psd: float, sigma: float) -> np.ndarray:
    """Filtered [value, rate, acceleration] per channel after each measurement: (N, 3, C).

    `z` (N, C) are measured at `t_s` with white noise `sigma` (the value's unit); the
    acceleration is driven by white jerk of spectral density `jerk_psd` (unit^2/s^6/Hz).
    """
    n, c = z.shape
    out = np.empty((n, 3, c))
    x = np.zeros((3, c))
    x[0] = z[0]
    P = np.diag([sigma**2, 1.0, 100.0])
    r = sigma**2
    out[0] = x
    for k in range(1, n):
        h = t_s[k] - t_s[k - 1]
        F = np.array([[1.0, h, 0.5 * h * h], [0.0, 1.0, h], [0.0, 0.0, 1.0]])
        Q = jerk_psd * np.array(
            [
                [h**5 / 20, h**4 / 8, h**3 / 6],
                [h**4 / 8, h**3 / 3, h**2 / 2],
                [h**3 / 6, h**2 / 2, h],
            ]
        )
        x = F @ x
        P = F @ P @ F.T + Q
        K = P[:, 0] / (P[0, 0] + r)
        x = x + np.outer(K, z[k] - x[0])
        P = P - np.outer(K, P[0])
        out[k] = x
    return out


def _extrapolate(x: np.ndarray, ahead_s: np.ndarray) -> np.ndarray:
    """Each row's [value, rate, acceleration] (N, 3, C) carried `ahead_s` (N,): (N, C)."""
    d = ahead_s[:, None]
    return x[:, 0] + x[:, 1] * d + 0.5 * x[:, 2] * d * d
