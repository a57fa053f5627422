"""Precalibration: X = T_fixture_refrx from still stations (the seed paper's section III.A).

`calibrate(T_beacon_fixture, T_transmitter_refrx, laser=..., magnetic=...)`
takes N >= 3 stations (the fixture set down still, the transmitter and the
beacon unmoved) and returns a `HandEyeResult`. Methods:

- `"robust"` (default): screw-consistency check (drops grossly wrong
  stations without needing X) -> Park-Martin closed form on all pairs ->
  weighted AX = ZB fit with a Cauchy loss -> stations with a Mahalanobis
  distance above chi2(6, 0.999) = 22.46 flagged -> weighted fit (linear loss)
  on the rest. Unknowns X and C = T_beacon_transmitter; see
  `hybridd.calibration.refine` for the residual and its weighting.
- `"weighted"`: the same without the robust stages (every station used).
- `"park_martin"`, `"andreff"`, `"daniilidis"`: the closed forms alone, on
  all station pairs (`pairs="all"`) or, as the paper's two-station procedure
  generalises, on consecutive motions only (`pairs="consecutive"`).

The result's covariance is always that of the weighted fit at the returned
X (Gauss-Newton `(J^T J)^-1` of the whitened residuals): for a closed form
it tells what the data could give, not the closed form's own error. If the
sensors' noise is not given, typical figures are used for the weighting and
the covariance is scaled by the residuals' chi-square per degree of freedom.

Covariance convention: right perturbations, `X_true = X @ se3_exp(dx)`,
`dx = [rot rad, trans m]` in the refrx frame (`C` likewise in the
transmitter frame); `cov` is the 12x12 of `[dx, dc]`, `cov_X` its upper-left 6x6.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.stats import chi2

from hybridd.calibration.closed_form import CLOSED_FORMS
from hybridd.calibration.errors import DegenerateMotionError, TooFewStationsError
from hybridd.calibration.motions import (
    MIN_STATIONS,
    Pairs,
    check_observable,
    check_stations,
    motions,
    pair_indices,
    screw_outliers,
)
from hybridd.calibration.noise import (
    LASER_TYPICAL,
    MAGNETIC_TYPICAL,
    SensorNoise,
    station_covariances,
)
from hybridd.calibration.refine import (
    fit,
    information_condition,
    information_matrix,
    mahalanobis2,
    residual_covariances,
    residuals,
)
from hybridd.geometry.averaging import mean_pose
from hybridd.geometry.se3 import T_inv

Method = Literal["robust", "weighted", "park_martin", "andreff", "daniilidis"]
METHODS: tuple[str, ...] = ("robust", "weighted", "park_martin", "andreff", "daniilidis")
OUTLIER_QUANTILE = 0.999
OUTLIER_LIMIT = float(chi2.ppf(OUTLIER_QUANTILE, 6))  # 22.46
MIN_INFORMATION_CONDITION = 1e-10


@dataclass(frozen=True)
class HandEyeResult:
    """The calibration and what it is worth.

    `X_fixture_refrx` and `C_beacon_transmitter` (4, 4); `cov` (12, 12) of
    the right perturbations `[dx (refrx frame), dc (transmitter frame)]`,
    each `[rot rad, trans m]`. Per station (N,): residual rotation (deg) and
    translation (mm) of `inv(T_beacon_fixture_i @ X) @ C @ T_transmitter_refrx_i`,
    its squared Mahalanobis distance, `outlier` (distance above 22.46 or
    failed the screw check) and `used` (in the final fit).
    """

    X_fixture_refrx: np.ndarray
    C_beacon_transmitter: np.ndarray
    cov: np.ndarray
    residual_rot_deg: np.ndarray
    residual_trans_mm: np.ndarray
    mahalanobis2: np.ndarray
    outlier: np.ndarray
    used: np.ndarray
    method: str
    pairs: str
    iterations: int
    chi2: float
    dof: int
    covariance_scaled: bool
    notes: tuple[str, ...] = field(default=())

    @property
    def cov_X(self) -> np.ndarray:
        """6x6 covariance of X's right perturbation `[rot rad, trans m]`, refrx frame."""
        return self.cov[:6, :6]

    @property
    def cov_C(self) -> np.ndarray:
        """6x6 covariance of C's right perturbation, transmitter frame."""
        return self.cov[6:, 6:]

    @property
    def sigma_rot_deg(self) -> float:
        """Expected RMS rotation error of X in degrees: sqrt(trace of the rotation block)."""
        return float(np.degrees(np.sqrt(np.trace(self.cov_X[:3, :3]))))

    @property
    def sigma_trans_mm(self) -> float:
        """Expected RMS translation error of X in millimetres."""
        return float(1000.0 * np.sqrt(np.trace(self.cov_X[3:, 3:])))

    @property
    def n_stations(self) -> int:
        return len(self.used)


def _station_C(T_beacon_fixture: np.ndarray, X: np.ndarray, T_transmitter_refrx: np.ndarray):
    """C from X: the chordal mean of `T_beacon_fixture_i @ X @ inv(T_transmitter_refrx_i)`."""
    return mean_pose(T_beacon_fixture @ X @ T_inv(T_transmitter_refrx))


def _noise_scale(d2: np.ndarray, estimate: bool) -> float:
    """1, or (sensor noise not given) how far the typical sigmas are off: median d2 / its median.

    Floored at 1e-4 (noise a hundred times below the typical figures) so that
    noise-free data does not turn rounding into outliers.
    """
    if not estimate:
        return 1.0
    return max(float(np.median(d2)) / float(chi2.median(6)), 1e-4)


def calibrate(
    T_beacon_fixture: np.ndarray,
    T_transmitter_refrx: np.ndarray,
    *,
    laser: SensorNoise | np.ndarray | None = None,
    magnetic: SensorNoise | np.ndarray | None = None,
    method: Method = "robust",
    pairs: Pairs = "all",
    start: str = "park_martin",
) -> HandEyeResult:
    """X = T_fixture_refrx (and C = T_beacon_transmitter) from N >= 3 still stations.

    `T_beacon_fixture`, `T_transmitter_refrx`: (N, 4, 4), one of each per
    station. `laser`, `magnetic`: the sensors' noise, as one `SensorNoise`,
    one 6x6 or (N, 6, 6) body-frame covariances `[rot rad, trans m]`
    (e.g. `FixtureFix.cov_fixture` for the laser); None uses typical figures
    and scales the covariance by the residuals. Raises a `CalibrationError`
    (`TooFewStationsError`, `InvalidPoseError`, `DegenerateMotionError`) saying what to add.
    `start`: the closed form that starts "robust" / "weighted" (one of
    `closed_form.CLOSED_FORMS`); `pairs` selects its station pairs.
    """
    if start not in CLOSED_FORMS:
        raise ValueError(f"start must be one of {tuple(CLOSED_FORMS)}, got {start!r}")
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    T_bf = np.asarray(T_beacon_fixture, float)
    T_tr = np.asarray(T_transmitter_refrx, float)
    check_stations(T_bf, T_tr)
    n = len(T_bf)
    cov_f = station_covariances(laser, n, LASER_TYPICAL)
    cov_r = station_covariances(magnetic, n, MAGNETIC_TYPICAL)
    scale_cov = laser is None or magnetic is None
    notes: list[str] = []

    keep = np.ones(n, bool)
    screw_bad = np.zeros(n, bool)
    if method == "robust":
        screw_bad = screw_outliers(T_bf, T_tr, cov_f, cov_r, scale_from_data=scale_cov)
        keep = ~screw_bad
        if screw_bad.any():
            notes.append(f"screw check set aside stations {np.flatnonzero(screw_bad).tolist()}")

    closed = start if method in ("robust", "weighted") else method
    idx = np.flatnonzero(keep)
    m = check_observable(motions(T_bf[idx], T_tr[idx], pair_indices(len(idx), pairs)))
    X = CLOSED_FORMS[closed](m)
    C = _station_C(T_bf[idx], X, T_tr[idx])
    iterations = 0

    used = keep.copy()
    if method == "robust":
        f = fit(X, C, T_bf[idx], T_tr[idx], cov_f[idx], cov_r[idx], loss="cauchy")
        X, C, iterations = f.X, f.C, f.nfev
        d2 = mahalanobis2(residuals(X, C, T_bf, T_tr), residual_covariances(X, cov_f, cov_r))
        used = d2 / _noise_scale(d2, scale_cov) <= OUTLIER_LIMIT
        if used.sum() < MIN_STATIONS:
            raise TooFewStationsError(
                f"only {int(used.sum())} of {n} stations agree with each other; re-measure the "
                "stations (check for metal near the receiver) and rotate the fixture by at least "
                "20 degrees between stations"
            )
    if method in ("robust", "weighted"):
        u = np.flatnonzero(used)
        check_observable(motions(T_bf[u], T_tr[u], pair_indices(len(u), "all")))
        f = fit(X, C, T_bf[u], T_tr[u], cov_f[u], cov_r[u], loss="linear")
        X, C, iterations = f.X, f.C, iterations + f.nfev

    u = np.flatnonzero(used)
    H = information_matrix(X, T_tr[u], cov_f[u], cov_r[u])
    cond = information_condition(H)
    if not cond > MIN_INFORMATION_CONDITION:
        raise DegenerateMotionError(
            f"the stations leave X poorly determined (information condition {cond:.1e}); "
            "add a rotation about another axis and rotate the fixture by at least 20 degrees "
            "between stations"
        )
    r_all = residuals(X, C, T_bf, T_tr)
    d2_all = mahalanobis2(r_all, residual_covariances(X, cov_f, cov_r))
    chi2_used = float(d2_all[used].sum())
    dof = 6 * len(u) - 12
    cov = np.linalg.inv(H)
    if scale_cov and dof > 0:
        cov = cov * (chi2_used / dof)
        notes.append("sensor noise not given: covariance scaled by chi2/dof")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(cov))):
        raise DegenerateMotionError(
            "the solution is not finite; add stations with larger rotations"
        )
    outlier = (d2_all / _noise_scale(d2_all[used], scale_cov) > OUTLIER_LIMIT) | screw_bad
    return HandEyeResult(
        X_fixture_refrx=X,
        C_beacon_transmitter=C,
        cov=cov,
        residual_rot_deg=np.degrees(np.linalg.norm(r_all[:, :3], axis=1)),
        residual_trans_mm=1000.0 * np.linalg.norm((T_inv(T_bf @ X) @ C @ T_tr)[:, :3, 3], axis=1),
        mahalanobis2=d2_all,
        outlier=outlier,
        used=used,
        method=method,
        pairs=pairs,
        iterations=iterations,
        chi2=chi2_used,
        dof=dof,
        covariance_scaled=bool(scale_cov),
        notes=tuple(notes),
    )
