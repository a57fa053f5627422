"""Building, inverting and taking apart 4x4 rigid transforms.

numpy for the matrices, scipy's Rotation for every conversion between
rotation forms; nothing here hand-rolls quaternion algebra.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation


def T_from_pose(pos_m: Sequence[float], quat_wxyz: Sequence[float]) -> np.ndarray:
    """The transform whose translation is `pos_m` and rotation `quat_wxyz`."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(np.asarray(quat_wxyz, float), scalar_first=True).as_matrix()
    T[:3, 3] = pos_m
    return T


def T_from_rotvec(pos_m: Sequence[float], rotvec_rad: Sequence[float]) -> np.ndarray:
    """The transform with translation `pos_m` and rotation vector `rotvec_rad`."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.asarray(rotvec_rad, float)).as_matrix()
    T[:3, 3] = pos_m
    return T


def T_inv(T_a_b: np.ndarray) -> np.ndarray:
    """`T_b_a` from `T_a_b`, using the rotation's transpose (exact, no LU)."""
    R = T_a_b[..., :3, :3]
    p = T_a_b[..., :3, 3]
    out = np.zeros_like(T_a_b)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, p)
    out[..., 3, 3] = 1.0
    return out


def pose_from_T(T_a_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(translation in metres, quaternion w x y z with w >= 0) of a transform."""
    q = Rotation.from_matrix(T_a_b[..., :3, :3]).as_quat(canonical=True, scalar_first=True)
    return T_a_b[..., :3, 3].copy(), q


def translation_m(T_a_b: np.ndarray) -> np.ndarray:
    return T_a_b[..., :3, 3]


def rotation_angle_deg(T_a_b: np.ndarray) -> float | np.ndarray:
    """Angle of the rotation part in degrees (the geodesic distance to identity)."""
    return np.degrees(Rotation.from_matrix(T_a_b[..., :3, :3]).magnitude())
