"""The calibration file: X = T_fixture_refrx and what it is worth, in TOML.

Reading uses the standard library's `tomllib`. Writing uses the small
emitter below rather than the `tomli_w` package: the file has a fixed,
flat shape (tables of numbers, strings, and arrays of numbers), which a
few lines cover exactly, and a dependency for that would not pay for itself.
Floats are written with `repr`, which round-trips exactly.

Layout (units in the key names' comments; quaternion w x y z, w >= 0):

    [calibration]
    frame = "fixture"            # X maps child (refrx) coordinates to frame (fixture)
    child = "refrx"
    method = "robust"
    date_utc = "2025-01-01T12:00:00Z"
    stations_used = [0, 1, 2, ...]
    n_stations = 10
    [calibration.transform]
    translation_m = [x, y, z]
    quaternion_wxyz = [w, x, y, z]
    [calibration.covariance]
    order = "rot_x rot_y rot_z trans_x trans_y trans_z"
    units = "rad^2, m^2"
    perturbation = "right (X_true = X @ se3_exp(xi)), refrx frame"
    matrix = [[...6...], ...]    # 6x6
    [calibration.accuracy]
    rot_deg_1sigma = ...
    trans_mm_1sigma = ...
    [calibration.stations]
    residual_rot_deg = [...]
    residual_trans_mm = [...]
    mahalanobis2 = [...]
    outlier = [false, ...]
    [beacon_transmitter]         # C = T_beacon_transmitter, for reference
    translation_m / quaternion_wxyz
"""

from __future__ import annotations

import datetime as dt
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hybridd.calibration.handeye import HandEyeResult
from hybridd.geometry.se3 import T_from_pose, pose_from_T
from hybridd.tomltext import table

COV_ORDER = "rot_x rot_y rot_z trans_x trans_y trans_z"
COV_UNITS = "rad^2, m^2"
COV_PERTURBATION = "right (X_true = X @ se3_exp(xi)), refrx frame"


@dataclass(frozen=True)
class CalibrationFile:
    """What the file holds, in SI units."""

    X_fixture_refrx: np.ndarray
    cov_X: np.ndarray
    method: str
    date_utc: str
    stations_used: tuple[int, ...]
    n_stations: int
    rot_deg_1sigma: float
    trans_mm_1sigma: float
    residual_rot_deg: np.ndarray
    residual_trans_mm: np.ndarray
    mahalanobis2: np.ndarray
    outlier: np.ndarray
    C_beacon_transmitter: np.ndarray | None = None
    frame: str = "fixture"
    child: str = "refrx"

    @classmethod
    def from_result(cls, r: HandEyeResult, date_utc: str | None = None) -> CalibrationFile:
        """The file's content for a solver result (date: now, UTC, if not given)."""
        if date_utc is None:
            date_utc = dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
        return cls(
            X_fixture_refrx=r.X_fixture_refrx,
            cov_X=r.cov_X,
            method=r.method,
            date_utc=date_utc,
            stations_used=tuple(int(i) for i in np.flatnonzero(r.used)),
            n_stations=r.n_stations,
            rot_deg_1sigma=r.sigma_rot_deg,
            trans_mm_1sigma=r.sigma_trans_mm,
            residual_rot_deg=r.residual_rot_deg,
            residual_trans_mm=r.residual_trans_mm,
            mahalanobis2=r.mahalanobis2,
            outlier=r.outlier,
            C_beacon_transmitter=r.C_beacon_transmitter,
        )


# ------------------------------------------------------------------ emitter


def transform_tables(
    prefix: str,
    T: np.ndarray,
    cov: np.ndarray,
    perturbation: str,
    rot_deg_1sigma: float,
    trans_mm_1sigma: float,
) -> list[str]:
    """`[prefix.transform]`, `[prefix.covariance]` and `[prefix.accuracy]` of a calibrated
    transform (shared by the receiver's and the camera's calibration files)."""
    pos, q = pose_from_T(T)
    out = table(f"{prefix}.transform", {"translation_m": pos, "quaternion_wxyz": q})
    out += table(
        f"{prefix}.covariance",
        {
            "order": COV_ORDER,
            "units": COV_UNITS,
            "perturbation": perturbation,
            "matrix": np.asarray(cov),
        },
    )
    out += table(
        f"{prefix}.accuracy",
        {"rot_deg_1sigma": rot_deg_1sigma, "trans_mm_1sigma": trans_mm_1sigma},
    )
    return out


def dumps(c: CalibrationFile) -> str:
    """The file's text."""
    out = ["# hybridd precalibration: X = T_fixture_refrx (the seed paper's T_TT)", ""]
    out += table(
        "calibration",
        {
            "frame": c.frame,
            "child": c.child,
            "method": c.method,
            "date_utc": c.date_utc,
            "stations_used": list(c.stations_used),
            "n_stations": c.n_stations,
        },
    )
    out += transform_tables(
        "calibration",
        c.X_fixture_refrx,
        c.cov_X,
        COV_PERTURBATION,
        c.rot_deg_1sigma,
        c.trans_mm_1sigma,
    )
    out += table(
        "calibration.stations",
        {
            "residual_rot_deg": np.asarray(c.residual_rot_deg),
            "residual_trans_mm": np.asarray(c.residual_trans_mm),
            "mahalanobis2": np.asarray(c.mahalanobis2),
            "outlier": [bool(b) for b in c.outlier],
        },
    )
    if c.C_beacon_transmitter is not None:
        pc, qc = pose_from_T(c.C_beacon_transmitter)
        out += table(
            "beacon_transmitter",
            {"frame": "beacon", "child": "transmitter", "translation_m": pc, "quaternion_wxyz": qc},
        )
    return "\n".join(out)


def write(path: str | Path, c: CalibrationFile) -> None:
    """Write the file (UTF-8, replacing any old one)."""
    Path(path).write_text(dumps(c), encoding="utf-8")


# ------------------------------------------------------------------ reader


def loads(text: str) -> CalibrationFile:
    """Parse the file's text; raises ValueError naming the key that is missing or wrong."""
    doc = tomllib.loads(text)
    try:
        cal = doc["calibration"]
        tr = cal["transform"]
        X = T_from_pose(tr["translation_m"], tr["quaternion_wxyz"])
        cov = np.asarray(cal["covariance"]["matrix"], float)
        if cov.shape != (6, 6):
            raise ValueError(f"calibration.covariance.matrix must be 6x6, got {cov.shape}")
        if cal["covariance"].get("order", COV_ORDER) != COV_ORDER:
            raise ValueError("calibration.covariance.order is not " + COV_ORDER)
        st = cal["stations"]
        acc = cal["accuracy"]
        C = None
        if "beacon_transmitter" in doc:
            bt = doc["beacon_transmitter"]
            C = T_from_pose(bt["translation_m"], bt["quaternion_wxyz"])
        return CalibrationFile(
            X_fixture_refrx=X,
            cov_X=cov,
            method=str(cal["method"]),
            date_utc=str(cal["date_utc"]),
            stations_used=tuple(int(i) for i in cal["stations_used"]),
            n_stations=int(cal["n_stations"]),
            rot_deg_1sigma=float(acc["rot_deg_1sigma"]),
            trans_mm_1sigma=float(acc["trans_mm_1sigma"]),
            residual_rot_deg=np.asarray(st["residual_rot_deg"], float),
            residual_trans_mm=np.asarray(st["residual_trans_mm"], float),
            mahalanobis2=np.asarray(st["mahalanobis2"], float),
            outlier=np.asarray(st["outlier"], bool),
            C_beacon_transmitter=C,
            frame=str(cal["frame"]),
            child=str(cal["child"]),
        )
    except KeyError as e:
        raise ValueError(f"calibration file: missing key {e.args[0]!r}") from None


def read(path: str | Path) -> CalibrationFile:
    """Read a calibration file."""
    return loads(Path(path).read_text(encoding="utf-8"))
