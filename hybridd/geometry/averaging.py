"""Averages of rotations and poses: the weighted chordal L2 mean.

The rotation mean is scipy's `Rotation.mean` (the rotation closest to the
weighted mean of the rotation matrices in the Frobenius norm, found through
the quaternions' scatter matrix): exact in one step, no iteration, and for
the small spreads we average (a still window, a set of station estimates)
it differs from the geodesic (Karcher) mean by far less than the noise.
Positions are the weighted arithmetic mean.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from hybridd.geometry.se3 import T_from_Rp


def mean_rotation(R_a_b: np.ndarray | Rotation, weights: np.ndarray | None = None) -> Rotation:
    """Weighted chordal L2 mean of rotations given as a Rotation or matrices (N, 3, 3)."""
    R = R_a_b if isinstance(R_a_b, Rotation) else Rotation.from_matrix(np.asarray(R_a_b, float))
    if weights is not None:
        w = np.asarray(weights, float)
        if np.any(w < 0) or not np.any(w > 0):
            raise ValueError("weights must be non-negative and not all zero")
        return R.mean(weights=w)
    return R.mean()


def mean_pose(T_a_b: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Weighted mean (4, 4) of poses (N, 4, 4) of frame b in frame a.

    Rotation: the chordal L2 mean; translation: the weighted mean position.
    """
    T = np.asarray(T_a_b, float)
    if T.ndim != 3 or len(T) == 0:
        raise ValueError("mean_pose needs a non-empty stack (N, 4, 4)")
    R = mean_rotation(T[:, :3, :3], weights)
    w = np.ones(len(T)) if weights is None else np.asarray(weights, float)
    p = np.sum(w[:, None] * T[:, :3, 3], axis=0) / np.sum(w)
    return T_from_Rp(R.as_matrix(), p)
