"""The rotation exponential and logarithm for one 3-vector at a time, fast.

scipy's `Rotation` is the right tool for arrays of rotations and is used
everywhere else; in the filter's inner loop it is called on single
rotations hundreds of times per measurement burst, where its per-call cost
(about 10 µs for `from_rotvec(...).as_matrix()`) dominates. Rodrigues'
formula on a 3x3 numpy array costs about 2 µs, so the estimator uses these.
Both are checked against scipy in the tests.
"""

from __future__ import annotations

import math

import numpy as np

_I3 = np.eye(3)


def skew(v: np.ndarray) -> np.ndarray:
    """The matrix [v]x with [v]x @ u == cross(v, u)."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def exp_so3(phi: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector `phi` (radians), Rodrigues' formula entry by entry."""
    x, y, z = float(phi[0]), float(phi[1]), float(phi[2])
    th2 = x * x + y * y + z * z
    if th2 < 1e-16:
        return np.array([[1.0, -z, y], [z, 1.0, -x], [-y, x, 1.0]])
    th = math.sqrt(th2)
    a = math.sin(th) / th
    b = (1.0 - math.cos(th)) / th2
    bxy, bxz, byz = b * x * y, b * x * z, b * y * z
    return np.array(
        [
            [1.0 - b * (y * y + z * z), bxy - a * z, bxz + a * y],
            [bxy + a * z, 1.0 - b * (x * x + z * z), byz - a * x],
            [bxz - a * y, byz + a * x, 1.0 - b * (x * x + y * y)],
        ]
    )


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector (radians) of the rotation matrix `R`."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    c = max(-1.0, min(1.0, 0.5 * (tr - 1.0)))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if c > 0.999999:  # small angle: sin(th) ~ th
        return 0.5 * w
    th = math.atan2(0.5 * math.sqrt(float(w @ w)), c)  # better conditioned than acos
    if c > -0.99:
        return w * (0.5 * th / math.sin(th))
    # near 180 degrees: the symmetric part gives the axis
    B = 0.5 * (R + R.T) - c * _I3
    i = int(np.argmax(np.diag(B)))
    axis = B[:, i] / np.linalg.norm(B[:, i])
    if np.dot(axis, w) < 0:
        axis = -axis
    return axis * th


def orthonormalize(R: np.ndarray) -> np.ndarray:
    """The nearest rotation matrix (after many small updates rounding accumulates)."""
    u, _, vt = np.linalg.svd(R)
    Q = u @ vt
    if np.linalg.det(Q) < 0:
        u[:, -1] = -u[:, -1]
        Q = u @ vt
    return Q


def quat_to_matrix(w: float, x: float, y: float, z: float) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z), normalised first."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
