"""`T_fixture_camera` by AX = ZB, the robust solver of the precalibration.

The seed paper's Table II: for camera tracking `T_TT` is the transform
between the fixture and the camera, and `T_Rab` the camera's own motion
between two images. In `hybridd.calibration.handeye.calibrate`, which fits
`T_beacon_fixture_i @ X = C @ T_transmitter_refrx_i`, that means:

- `T_beacon_fixture_i` -> the tracker's fixture pose `T_world_fixture_i`
  (any fixed frame: world or beacon),
- `T_transmitter_refrx_i` -> the camera's pose in the target's frame,
  `T_target_camera_i = inv(T_camera_target_i)` (the target stays put, as
  the transmitter does in the precalibration),
- X -> `T_fixture_camera`, C -> `T_world_target`.

The camera's motion between images a and b, `inv(T_target_camera_a) @
T_target_camera_b`, is then the receiver motion A_ab of the AX = XB form.
(Checked numerically in tests/test_camera_calibration.py.)

Weights: the fixture's covariance from the tracker (e.g. the laser's
registration), the camera's from the PnP Jacobian: `sigma_px^2 (J^T J)^-1`
for the right perturbation of `T_target_camera` (camera frame), with the
image's reprojection RMS (floored) as sigma_px.
"""

from __future__ import annotations

import numpy as np

from hybridd.calibration.handeye import HandEyeResult, Method, calibrate
from hybridd.calibration.noise import SensorNoise
from hybridd.camera.pinhole import Pinhole
from hybridd.camera.scene import Chessboard
from hybridd.geometry.se3 import T_inv, se3_exp

MIN_SIGMA_PX = 0.1  # corner noise floor for the weights (model error, blur)
_STEP = 1e-6


def pnp_covariance(
    camera: Pinhole, board: Chessboard, T_target_camera: np.ndarray, sigma_px: float
) -> np.ndarray:
    """6x6 covariance of the right perturbation `[rot rad, trans m]` of `T_target_camera`."""
    corners = board.corners_target_m()

    def proj(T_target_cam: np.ndarray) -> np.ndarray:
        # the target frame plays the world of `Pinhole.project`
        return camera.project(corners, T_target_cam).ravel()

    base = proj(T_target_camera)
    J = np.empty((len(base), 6))
    for k in range(6):
        xi = np.zeros(6)
        xi[k] = _STEP
        J[:, k] = (proj(T_target_camera @ se3_exp(xi)) - base) / _STEP
    return max(sigma_px, MIN_SIGMA_PX) ** 2 * np.linalg.inv(J.T @ J)


def calibrate_fixture_camera(
    T_world_fixture: np.ndarray,
    T_camera_target: np.ndarray,
    *,
    fixture_noise: SensorNoise | np.ndarray | None = None,
    camera_cov: np.ndarray | None = None,
    method: Method = "robust",
) -> HandEyeResult:
    """X = `T_fixture_camera` and C = `T_world_target` from N >= 3 images (see the module).

    `T_world_fixture` (N, 4, 4): the tracker's fixture pose at each image's
    time stamp; `T_camera_target` (N, 4, 4): the target's pose in each image.
    Raises `hybridd.calibration.errors.CalibrationError` saying what motion to add.
    """
    T_target_camera = T_inv(np.asarray(T_camera_target, float))
    return calibrate(
        np.asarray(T_world_fixture, float),
        T_target_camera,
        laser=fixture_noise,
        magnetic=camera_cov,
        method=method,
    )
