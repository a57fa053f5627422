"""The pinhole camera model: intrinsics K_px, OpenCV distortion, image size; rays and projection.

OpenCV's conventions: the camera frame has x right, y down, z along the
optical axis; pixel centres sit at integer coordinates; distortion
coefficients are `(k1, k2, p1, p2, k3)`. Projection and ray directions go
through `cv2.projectPoints` / `cv2.undistortPoints`, so the renderer and the
calibration share one model exactly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hybridd.geometry.se3 import T_inv


@dataclass(frozen=True)
class Pinhole:
    """A calibrated camera: `K_px` (3, 3), `dist` (5,), image `width_px` x `height_px`."""

    K_px: np.ndarray
    width_px: int = 640
    height_px: int = 480
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))

    def __post_init__(self) -> None:
        object.__setattr__(self, "K_px", np.asarray(self.K_px, float).reshape(3, 3))
        object.__setattr__(self, "dist", np.asarray(self.dist, float).reshape(-1))

    @classmethod
    def default(cls) -> Pinhole:
        """The test camera: 640 x 480, about 63 x 49 degrees, a little barrel distortion."""
        K = np.array([[520.0, 0.0, 322.5], [0.0, 518.0, 238.0], [0.0, 0.0, 1.0]])
        return cls(K, 640, 480, np.array([-0.05, 0.02, 0.0, 0.0, 0.0]))

    def project(self, p_world_m: np.ndarray, T_world_camera: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) of world points (N, 3) seen from `T_world_camera`."""
        import cv2

        T_camera_world = T_inv(T_world_camera)
        rvec, _ = cv2.Rodrigues(T_camera_world[:3, :3])
        uv, _ = cv2.projectPoints(
            np.asarray(p_world_m, float).reshape(-1, 1, 3),
            rvec,
            T_camera_world[:3, 3],
            self.K_px,
            self.dist,
        )
        return uv.reshape(-1, 2)

    def normalized(self, uv_px: np.ndarray) -> np.ndarray:
        """Undistorted normalised coordinates (N, 2) (x/z, y/z) of pixels (N, 2)."""
        uv = np.asarray(uv_px, float).reshape(-1, 2)
        if not np.any(self.dist):
            K = self.K_px
            y = (uv[:, 1] - K[1, 2]) / K[1, 1]
            x = (uv[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
            return np.column_stack([x, y])
        import cv2

        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-10)
        out = cv2.undistortPointsIter(uv.reshape(-1, 1, 2), self.K_px, self.dist, None, None, crit)
        return out.reshape(-1, 2)

    def pixel_rays(self, supersample: int = 1) -> np.ndarray:
        """Ray directions in the camera frame (H*s, W*s, 3), z = 1, for s x s samples per pixel.

        Sample k of pixel i sits at `i - 0.5 + (k + 0.5) / s` (pixel centres at integers).
        """
        s = int(supersample)
        u = np.arange(self.width_px * s) / s - 0.5 + 0.5 / s
        v = np.arange(self.height_px * s) / s - 0.5 + 0.5 / s
        uu, vv = np.meshgrid(u, v)
        xy = self.normalized(np.column_stack([uu.ravel(), vv.ravel()]))
        rays = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
        return rays.reshape(len(v), len(u), 3)
