"""How far apart two poses of the same frame are, in degrees and millimetres.

For an estimate `T_a_b_est` and a reference `T_a_b_ref` of frame b in frame a:
the rotation error is the angle of `R_ref^T R_est` (the geodesic distance on
SO(3), frame-independent), the translation error the distance between the two
origins of b, measured in frame a. These are the figures the benchmarks and
acceptance bars quote; `se3_log(relative(T_ref, T_est))` gives the full
body-frame 6-vector when the components matter.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def rotation_error_deg(T_a_b_est: np.ndarray, T_a_b_ref: np.ndarray) -> np.ndarray:
    """Angle in degrees between the rotations of two poses (...,4,4) or rotations (...,3,3)."""
    Ra = np.asarray(T_a_b_est, float)[..., :3, :3]
    Rb = np.asarray(T_a_b_ref, float)[..., :3, :3]
    Ra, Rb = np.broadcast_arrays(Ra, Rb)
    shape = Ra.shape[:-2]
    d = Rotation.from_matrix(Rb.reshape(-1, 3, 3)).inv() * Rotation.from_matrix(
        Ra.reshape(-1, 3, 3)
    )
    return np.degrees(d.magnitude()).reshape(shape)


def translation_error_mm(T_a_b_est: np.ndarray, T_a_b_ref: np.ndarray) -> np.ndarray:
    """Distance in mm between the origins of b in the two poses, measured in frame a."""
    pa = np.asarray(T_a_b_est, float)[..., :3, 3]
    pb = np.asarray(T_a_b_ref, float)[..., :3, 3]
    return 1000.0 * np.linalg.norm(pa - pb, axis=-1)


def pose_error(T_a_b_est: np.ndarray, T_a_b_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rotation error deg, translation error mm) between two poses, vectorised."""
    return rotation_error_deg(T_a_b_est, T_a_b_ref), translation_error_mm(T_a_b_est, T_a_b_ref)
