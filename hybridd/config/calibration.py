"""Reading X = T_fixture_refrx from a calibration file.

The file is the one `hybridd.calibration.calfile` writes (the precalibration
tool's output); only the keys the daemon needs are read, so a hand-written
file with just these is valid too:

    [calibration]
    frame = "fixture"                 # X maps refrx coordinates into the fixture frame
    child = "refrx"
    [calibration.transform]
    translation_m = [x, y, z]
    quaternion_wxyz = [w, x, y, z]
    [calibration.covariance]          # optional
    matrix = [[...6...], ...]         # 6x6, rad^2 / m^2, order rot_xyz trans_xyz

Everything else in the file (method, stations, residuals) is left to the
calibration tools. Errors name the key inside the calibration file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hybridd.geometry.se3 import T_from_pose
from hybridd.tomltext import load_file


class CalibrationFileError(ValueError):
    """The calibration file is missing, unreadable or lacks a key (the message names it)."""


@dataclass(frozen=True, slots=True)
class Calibration:
    X_fixture_refrx: np.ndarray  # 4x4
    cov_X: np.ndarray | None  # 6x6 or None


def _vector(doc: dict, key: str, n: int) -> list[float]:
    table = doc
    *parents, last = key.split(".")
    for p in parents:
        table = table.get(p)
        if not isinstance(table, dict):
            raise CalibrationFileError(f"missing table [{key.rsplit('.', 1)[0]}]")
    v = table.get(last)
    if v is None:
        raise CalibrationFileError(f"missing key {key}")
    if (
        not isinstance(v, list)
        or len(v) != n
        or not all(isinstance(x, int | float) and math.isfinite(x) for x in v)
    ):
        raise CalibrationFileError(f"{key} must be {n} finite numbers")
    return [float(x) for x in v]


def load_calibration(path: str | Path) -> Calibration:
    """X and its covariance (if given) from a calibration TOML."""
    p = Path(path)
    doc = load_file(p, "calibration file", CalibrationFileError)
    cal = doc.get("calibration")
    if not isinstance(cal, dict):
        raise CalibrationFileError(f"{p}: missing table [calibration]")
    for key, want in (("frame", "fixture"), ("child", "refrx")):
        if cal.get(key) != want:
            raise CalibrationFileError(
                f"{p}: calibration.{key} must be {want!r} (X = T_fixture_refrx), "
                f"got {cal.get(key)!r}"
            )
    try:
        t = _vector(doc, "calibration.transform.translation_m", 3)
        q = _vector(doc, "calibration.transform.quaternion_wxyz", 4)
    except CalibrationFileError as exc:
        raise CalibrationFileError(f"{p}: {exc}") from None
    norm = math.sqrt(sum(x * x for x in q))
    if abs(norm - 1.0) > 1e-3:
        raise CalibrationFileError(
            f"{p}: calibration.transform.quaternion_wxyz has norm {norm:.6g}, not 1"
        )
    X = T_from_pose(t, [x / norm for x in q])
    cov = None
    cov_table = cal.get("covariance")
    if isinstance(cov_table, dict) and "matrix" in cov_table:
        try:
            cov = np.asarray(cov_table["matrix"], float)
        except (TypeError, ValueError):
            cov = None
        if cov is None or cov.shape != (6, 6) or not np.isfinite(cov).all():
            raise CalibrationFileError(
                f"{p}: calibration.covariance.matrix must be 6x6 finite numbers"
            )
    return Calibration(X, cov)
