"""Intrinsics (K_px, distortion) from chessboard corners by `cv2.calibrateCamera`.

The same bundle adjustment gives the target's pose in every image
(`T_camera_target`, OpenCV's rvec/tvec); those poses, not a separate
`solvePnP`, go on to the hand-eye step, since they are consistent with the
fitted intrinsics. `k3` is held at zero by default (`CALIB_FIX_K3`): a
low-distortion lens does not determine it and freeing it trades accuracy of
K for nothing. `solve_pnp` is there for a single image with known intrinsics.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hybridd.camera.errors import TooFewImagesError
from hybridd.camera.pinhole import Pinhole
from hybridd.camera.scene import Chessboard
from hybridd.geometry.se3 import T_from_Rp

MIN_IMAGES = 6


@dataclass(frozen=True)
class Intrinsics:
    """`camera`, the overall and per-image reprojection RMS (px), `T_camera_target` (N, 4, 4)."""

    camera: Pinhole
    rms_px: float
    per_image_rms_px: np.ndarray
    T_camera_target: np.ndarray
    std_K: np.ndarray  # 1-sigma of (fx, fy, cx, cy) in px, from OpenCV


def _T_from_rt(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    import cv2

    R, _ = cv2.Rodrigues(np.asarray(rvec, float).reshape(3))
    return T_from_Rp(R, np.asarray(tvec, float).reshape(3))


def calibrate_intrinsics(
    corners_px: Sequence[np.ndarray],
    board: Chessboard,
    image_size_px: tuple[int, int],
    *,
    fix_k3: bool = True,
    min_images: int = MIN_IMAGES,
) -> Intrinsics:
    """Fit K and distortion to the corners (N images of (M, 2) pixels); image size (w, h)."""
    import cv2

    if len(corners_px) < max(min_images, 3):
        raise TooFewImagesError(
            f"{len(corners_px)} image(s) with the target: need at least {max(min_images, 3)}"
        )
    obj = board.corners_target_m().astype(np.float32)
    obj_pts = [obj] * len(corners_px)
    img_pts = [np.asarray(c, np.float32).reshape(-1, 1, 2) for c in corners_px]
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    rms, K, dist, rvecs, tvecs, std_in, _std_ex, per_view = cv2.calibrateCameraExtended(
        obj_pts,
        img_pts,
        tuple(int(v) for v in image_size_px),
        None,
        None,
        flags=flags,
        criteria=crit,
    )
    camera = Pinhole(K, int(image_size_px[0]), int(image_size_px[1]), dist.reshape(-1)[:5])
    T_ct = np.stack([_T_from_rt(r, t) for r, t in zip(rvecs, tvecs, strict=True)])
    return Intrinsics(
        camera=camera,
        rms_px=float(rms),
        per_image_rms_px=np.asarray(per_view, float).reshape(-1),
        T_camera_target=T_ct,
        std_K=np.asarray(std_in, float).reshape(-1)[:4],
    )


def solve_pnp(corners_px: np.ndarray, board: Chessboard, camera: Pinhole) -> np.ndarray:
    """`T_camera_target` of one image with known intrinsics (iterative PnP)."""
    import cv2

    ok, rvec, tvec = cv2.solvePnP(
        board.corners_target_m(),
        np.asarray(corners_px, float).reshape(-1, 1, 2),
        camera.K_px,
        camera.dist,
        flags=cv2.SOLVEPNP_ITERATIVE,
    )
    if not ok:
        raise ValueError("solvePnP failed")
    return _T_from_rt(rvec, tvec)
