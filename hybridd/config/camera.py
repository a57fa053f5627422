"""Reading T_fixture_camera from a camera calibration file.

The file is the one `hybridd calibrate-camera` writes
(`hybridd.camera.calfile`); as for the receiver's calibration
(`hybridd.config.calibration`), the daemon reads only the keys it needs, so a
hand-written file with just these is valid for it too:

    [camera]
    frame = "fixture"                 # T_fixture_camera maps camera coordinates to the fixture's
    child = "camera"
    [camera.transform]
    translation_m = [x, y, z]
    quaternion_wxyz = [w, x, y, z]
    [camera.covariance]               # optional
    matrix = [[...6...], ...]         # 6x6, rad^2 / m^2, order rot_xyz trans_xyz,
                                      # right perturbation in the camera frame

Intrinsics, images and target are left to the camera tools (reading them
here would pull the calibration pipeline into the daemon). Errors name the
file and the key inside it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hybridd.geometry.se3 import T_from_pose
from hybridd.tomltext import load_file


class CameraFileError(ValueError):
    """Not a usable camera calibration file (the message names the file and the key)."""


@dataclass(frozen=True)
class CameraMount:
    """What the daemon reads: the mounting and its covariance (right, camera frame)."""

    T_fixture_camera: np.ndarray
    cov: np.ndarray  # 6x6 [rot rad, trans m]; zeros if the file gives none


def _numbers(table: dict, key: str, n: int, where: str) -> list[float]:
    v = table.get(key)
    if (
        not isinstance(v, list)
        or len(v) != n
        or not all(isinstance(x, int | float) and math.isfinite(x) for x in v)
    ):
        raise CameraFileError(f"{where}.{key} must be {n} finite numbers")
    return [float(x) for x in v]


def mount_from_doc(doc: dict) -> CameraMount:
    """The mounting from a parsed file; raises CameraFileError naming the key."""
    cam = doc.get("camera")
    if not isinstance(cam, dict):
        hint = " (this is a receiver calibration, X)" if "calibration" in doc else ""
        raise CameraFileError(f"not a camera calibration: no [camera] table{hint}")
    for key, want in (("frame", "fixture"), ("child", "camera")):
        if cam.get(key) != want:
            raise CameraFileError(
                f"camera.{key} must be {want!r} (T_fixture_camera), got {cam.get(key)!r}"
            )
    tr = cam.get("transform")
    if not isinstance(tr, dict):
        raise CameraFileError("missing table [camera.transform]")
    t = _numbers(tr, "translation_m", 3, "camera.transform")
    q = _numbers(tr, "quaternion_wxyz", 4, "camera.transform")
    norm = math.sqrt(sum(x * x for x in q))
    if abs(norm - 1.0) > 1e-3:
        raise CameraFileError(f"camera.transform.quaternion_wxyz has norm {norm:.6g}, not 1")
    cov = np.zeros((6, 6))
    cov_table = cam.get("covariance")
    if isinstance(cov_table, dict) and "matrix" in cov_table:
        try:
            cov = np.asarray(cov_table["matrix"], float)
        except (TypeError, ValueError):
            cov = np.zeros(0)
        if cov.shape != (6, 6) or not np.isfinite(cov).all():
            raise CameraFileError("camera.covariance.matrix must be 6x6 finite numbers")
    return CameraMount(T_from_pose(t, [x / norm for x in q]), cov)


def load_camera_mount(path: str | Path) -> CameraMount:
    """`T_fixture_camera` and its covariance from a camera calibration file.

    Raises CameraFileError (naming the file) if the file is missing,
    unreadable, not TOML or not a camera calibration.
    """
    p = Path(path)
    doc = load_file(p, "camera calibration file", CameraFileError)
    try:
        return mount_from_doc(doc)
    except CameraFileError as exc:
        raise CameraFileError(f"{p}: {exc}") from None
