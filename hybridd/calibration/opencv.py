"""OpenCV's hand-eye solvers on hybridd's stations, for comparison (tests and bench only).

The mapping of our poses to OpenCV's arguments, settled numerically in
`tests/test_calibration_opencv.py` (agreement to 1e-9 on noise-free data):

- `cv2.calibrateHandEye(R_gripper2base, t_gripper2base, R_target2cam, t_target2cam)`:
  gripper2base = `T_transmitter_refrx`, target2cam = `inv(T_beacon_fixture)`;
  the returned cam2gripper is `inv(X)` = `T_refrx_fixture`.
- `cv2.calibrateRobotWorldHandEye(R_world2cam, t_world2cam, R_base2gripper, t_base2gripper)`:
  world2cam = `inv(T_beacon_fixture)`, base2gripper = `inv(T_transmitter_refrx)`;
  the returned gripper2cam is X itself and base2world is `C = T_beacon_transmitter`.

OpenCV does not raise on bad input (Tsai logs and returns identity, Park can
return NaN): these wrappers raise `CalibrationError` instead. cv2 is imported
when first called, so hybridd runs without OpenCV.
"""

from __future__ import annotations

import numpy as np

from hybridd.calibration.errors import CalibrationError
from hybridd.geometry.se3 import T_from_Rp, T_inv, is_rigid

HAND_EYE_METHODS = ("TSAI", "PARK", "HORAUD", "ANDREFF", "DANIILIDIS")
ROBOT_WORLD_METHODS = ("SHAH", "LI")
ALL_METHODS = HAND_EYE_METHODS + ROBOT_WORLD_METHODS


def _checked(T: np.ndarray, method: str) -> np.ndarray:
    if not bool(is_rigid(T, 1e-6)):
        raise CalibrationError(f"OpenCV {method} returned a non-rigid or non-finite result")
    if np.allclose(T, np.eye(4), atol=1e-12):
        raise CalibrationError(f"OpenCV {method} returned identity (it failed)")
    return T


def opencv_X(T_beacon_fixture: np.ndarray, T_transmitter_refrx: np.ndarray, method: str):
    """X = T_fixture_refrx by OpenCV `method` (one of `ALL_METHODS`)."""
    import cv2

    T_target2cam = T_inv(np.asarray(T_beacon_fixture, float))
    T_g = np.asarray(T_transmitter_refrx, float)
    if method in HAND_EYE_METHODS:
        R, t = cv2.calibrateHandEye(
            list(T_g[:, :3, :3]),
            list(T_g[:, :3, 3]),
            list(T_target2cam[:, :3, :3]),
            list(T_target2cam[:, :3, 3]),
            method=getattr(cv2, f"CALIB_HAND_EYE_{method}"),
        )
        return _checked(T_inv(T_from_Rp(R, np.ravel(t))), method)
    if method in ROBOT_WORLD_METHODS:
        T_b2g = T_inv(T_g)
        _, _, R, t = cv2.calibrateRobotWorldHandEye(
            list(T_target2cam[:, :3, :3]),
            list(T_target2cam[:, :3, 3]),
            list(T_b2g[:, :3, :3]),
            list(T_b2g[:, :3, 3]),
            method=getattr(cv2, f"CALIB_ROBOT_WORLD_HAND_EYE_{method}"),
        )
        return _checked(T_from_Rp(R, np.ravel(t)), method)
    raise ValueError(f"unknown OpenCV method {method!r}; choose from {ALL_METHODS}")
