"""Camera calibration from images and the tracker's fixture poses: detection -> K -> X.

1. The chessboard's corners in every image (`target.find_corners`); images
   without the target are set aside and named.
2. K and distortion by `cv2.calibrateCamera` (`intrinsics`), which also
   gives the target's pose in each image.
3. `T_fixture_camera` by AX = ZB (`extrinsics`), weighted by the fixture
   poses' covariance and each image's PnP covariance; outlier images
   (Mahalanobis distance above chi2(6, 0.999)) are flagged and left out.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hybridd.calibration.handeye import HandEyeResult, Method
from hybridd.calibration.noise import SensorNoise
from hybridd.camera.errors import CameraCalibrationError, NoTargetError, TooFewImagesError
from hybridd.camera.extrinsics import calibrate_fixture_camera, pnp_covariance
from hybridd.camera.intrinsics import MIN_IMAGES, Intrinsics, calibrate_intrinsics
from hybridd.camera.pinhole import Pinhole
from hybridd.camera.scene import Chessboard
from hybridd.camera.target import find_corners
from hybridd.geometry.se3 import T_inv


@dataclass(frozen=True)
class CameraCalibration:
    """The result: camera model, `T_fixture_camera`, the target's pose, per-image figures.

    `names`, `t_ns` and the per-image arrays cover the images used (target
    found), in input order; `no_target` names the images set aside.
    """

    camera: Pinhole
    T_fixture_camera: np.ndarray
    T_frame_target: np.ndarray
    frame: str
    intrinsics: Intrinsics
    handeye: HandEyeResult
    names: tuple[str, ...]
    t_ns: np.ndarray
    no_target: tuple[str, ...]
    board: Chessboard


def calibrate_camera(
    images: Sequence[tuple[str, np.ndarray]],
    T_frame_fixture: np.ndarray,
    t_ns: Sequence[int],
    board: Chessboard,
    *,
    frame: str = "world",
    fixture_noise: SensorNoise | np.ndarray | None = None,
    min_images: int = MIN_IMAGES,
    method: Method = "robust",
) -> CameraCalibration:
    """Calibrate from (name, grayscale image) pairs and the fixture pose (N, 4, 4) of each."""
    names = [n for n, _ in images]
    if len(images) < min_images:
        raise TooFewImagesError(
            f"{len(images)} image(s) given ({', '.join(names) or 'none'}): need at least "
            f"{min_images} views of the target from different directions"
        )
    sizes = {img.shape[:2] for _, img in images}
    if len(sizes) > 1:
        first = images[0][1].shape[:2]
        odd = [n for n, img in images if img.shape[:2] != first]
        raise CameraCalibrationError(
            f"images differ in size ({images[0][0]} is {first[1]}x{first[0]}): " + ", ".join(odd)
        )
    found = [find_corners(img, board) for _, img in images]
    keep = [i for i, c in enumerate(found) if c is not None]
    no_target = tuple(names[i] for i, c in enumerate(found) if c is None)
    if len(keep) < min_images:
        raise NoTargetError(
            f"no {board.pattern[0]}x{board.pattern[1]} chessboard found in "
            f"{len(no_target)} image(s): {', '.join(no_target)}; {len(keep)} left, need at least "
            f"{min_images} (check --pattern: inner corners per row x per column)"
        )
    h, w = images[0][1].shape[:2]
    intr = calibrate_intrinsics([found[i] for i in keep], board, (w, h), min_images=min_images)
    T_tc = T_inv(intr.T_camera_target)
    cam_cov = np.stack(
        [
            pnp_covariance(intr.camera, board, T, e)
            for T, e in zip(T_tc, intr.per_image_rms_px, strict=True)
        ]
    )
    T_ff = np.asarray(T_frame_fixture, float)[keep]
    noise = fixture_noise
    if isinstance(noise, np.ndarray) and noise.ndim == 3:
        noise = noise[keep]
    he = calibrate_fixture_camera(
        T_ff, intr.T_camera_target, fixture_noise=noise, camera_cov=cam_cov, method=method
    )
    return CameraCalibration(
        camera=intr.camera,
        T_fixture_camera=he.X_fixture_refrx,
        T_frame_target=he.C_beacon_transmitter,
        frame=frame,
        intrinsics=intr,
        handeye=he,
        names=tuple(names[i] for i in keep),
        t_ns=np.asarray(t_ns, np.int64)[keep],
        no_target=no_target,
        board=board,
    )
