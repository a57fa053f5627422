"""The known test scene: a textured machine-sized box and a chessboard target on the floor.

World frame z up, the floor is z = 0. The box stands on the floor: box frame
origin at the centre of its bottom face, axes along its edges, size
`size_m = (x, y, z)`; each face carries its own seeded random texture
(smoothed noise at three scales, so that corners and blobs are matchable
from 0.5 m to 5 m). The chessboard lies on the floor: target frame origin at
its first inner corner, x along a row of `pattern[0]` inner corners, y
along the `pattern[1]` rows, z down into the floor (OpenCV's handedness:
the detector orders the corners so that z points away from a camera that
sees the printed side); squares `square_m`, a white margin around
(findChessboardCorners needs it).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from hybridd.geometry.se3 import T_from_rotvec, T_from_Rp

TEXTURE_PX = 384  # per face


def noise_texture(rng: np.random.Generator, size_px: int = TEXTURE_PX) -> np.ndarray:
    """A float32 (size, size) texture in [0.1, 0.9]: noise smoothed at 1, 4 and 12 texels."""
    import cv2

    tex = np.zeros((size_px, size_px), np.float32)
    for sigma, weight in ((1.0, 0.5), (4.0, 1.0), (12.0, 1.0)):
        n = rng.normal(size=(size_px, size_px)).astype(np.float32)
        n = cv2.GaussianBlur(n, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
        tex += weight * n / (n.std() + 1e-9)
    tex = (tex - tex.mean()) / (tex.std() + 1e-9)
    return np.clip(0.5 + 0.16 * tex, 0.1, 0.9).astype(np.float32)


def floor_target_pose(yaw_deg: float, origin_m=(0.0, 0.0, 0.0)) -> np.ndarray:
    """`T_world_target` of a board lying on the floor, printed side up, turned by `yaw_deg`."""
    R = Rotation.from_euler("ZX", [yaw_deg, 180.0], degrees=True)
    return T_from_Rp(R.as_matrix(), np.asarray(origin_m, float))


@dataclass(frozen=True)
class Chessboard:
    """A printed chessboard: `pattern` inner corners (columns, rows), squares of `square_m`."""

    pattern: tuple[int, int] = (9, 6)
    square_m: float = 0.04
    margin_m: float = 0.03
    T_world_target: np.ndarray = field(default_factory=lambda: floor_target_pose(10.0))

    def corners_target_m(self) -> np.ndarray:
        """Inner corners (N, 3) in the target frame, in OpenCV's order (row by row)."""
        cols, rows = self.pattern
        j, i = np.meshgrid(np.arange(cols), np.arange(rows))
        return np.column_stack(
            [j.ravel() * self.square_m, i.ravel() * self.square_m, np.zeros(cols * rows)]
        )

    def centre_target_m(self) -> np.ndarray:
        cols, rows = self.pattern
        return np.array([(cols - 1) / 2 * self.square_m, (rows - 1) / 2 * self.square_m, 0.0])

    def shade(self, x_m: np.ndarray, y_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(inside the printed sheet, grey level) at target-frame floor points."""
        cols, rows = self.pattern
        s = self.square_m
        in_squares = (x_m >= -s) & (x_m < cols * s) & (y_m >= -s) & (y_m < rows * s)
        m = self.margin_m
        on_sheet = (x_m >= -s - m) & (x_m < cols * s + m) & (y_m >= -s - m) & (y_m < rows * s + m)
        dark = (np.floor(x_m / s) + np.floor(y_m / s)) % 2 == 0
        grey = np.where(in_squares & dark, 0.08, 0.92)
        return on_sheet, grey


@dataclass(frozen=True)
class Box:
    """A machine-sized box on the floor, with one texture (TEXTURE_PX square) per face."""

    size_m: tuple[float, float, float] = (1.2, 0.8, 1.0)
    T_world_box: np.ndarray = field(
        default_factory=lambda: T_from_rotvec([1.2, 0.9, 0.0], [0.0, 0.0, np.radians(-25.0)])
    )
    textures: tuple[np.ndarray, ...] = ()
    brightness: tuple[float, ...] = (1.0, 0.9, 0.8, 0.95, 0.85, 1.05)

    @classmethod
    def textured(cls, seed: int = 7, **kw) -> Box:
        """A box with seeded textures on its six faces (-x, +x, -y, +y, -z, +z)."""
        rng = np.random.default_rng(seed)
        return cls(textures=tuple(noise_texture(rng) for _ in range(6)), **kw)


@dataclass(frozen=True)
class Scene:
    """What the renderer draws: the floor, the chessboard, optionally the box."""

    board: Chessboard = field(default_factory=Chessboard)
    box: Box | None = None
    floor_grey: float = 0.45
    sky_grey: float = 0.75


def box_surface_distance_m(box: Box, p_world_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unsigned distance (N,) of world points to the box's surface, nearest face index (N,)).

    Faces are numbered as the textures: -x, +x, -y, +y, -z (bottom), +z (top).
    """
    T = np.linalg.inv(box.T_world_box)
    q = np.asarray(p_world_m, float) @ T[:3, :3].T + T[:3, 3]
    sx, sy, sz = box.size_m
    c = q - [0.0, 0.0, sz / 2]
    h = np.array([sx, sy, sz]) / 2
    # distance to each face plane, clipped to the face's extent
    dist = np.empty((len(q), 6))
    for axis in range(3):
        others = [k for k in range(3) if k != axis]
        for side, sign in ((0, -1.0), (1, 1.0)):
            off = np.zeros_like(c)
            off[:, axis] = c[:, axis] - sign * h[axis]
            for k in others:
                off[:, k] = np.maximum(np.abs(c[:, k]) - h[k], 0.0)
            dist[:, 2 * axis + side] = np.linalg.norm(off, axis=1)
    face = np.argmin(dist, axis=1)
    return dist[np.arange(len(q)), face], face


def floor_distance_m(p_world_m: np.ndarray) -> np.ndarray:
    """Unsigned distance (N,) of world points to the floor z = 0 (the chessboard lies on it)."""
    return np.abs(np.asarray(p_world_m, float).reshape(-1, 3)[:, 2])
