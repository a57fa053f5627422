"""Building, inverting, composing and taking apart 4x4 rigid transforms; SE(3) exp/log.

numpy for the matrices, scipy's Rotation for every conversion between
rotation forms; nothing here hand-rolls quaternion algebra.

Tangent-space convention (used everywhere in hybridd): a 6-vector
`xi = [phi (rad, 3), rho (m, 3)]`, rotation first. `se3_exp(xi)` is the true
SE(3) exponential: rotation `Rotation.from_rotvec(phi)`, translation
`V(phi) @ rho` with the left Jacobian V of SO(3). A perturbed pose is
written on the RIGHT, `T_a_b_perturbed = T_a_b @ se3_exp(xi)`, so `xi` is
expressed in the child (body) frame b; a covariance of `xi` is a 6x6 in that
frame, ordered [rot, trans]. `adjoint(T_a_b)` maps such a body-frame 6-vector
of frame b into frame a: `T_a_b @ se3_exp(xi) @ T_inv(T_a_b) == se3_exp(adjoint(T_a_b) @ xi)`.

The SE(3) exp/log (the V matrix and its inverse) are written here by hand:
scipy has only SO(3) (Rotation) and a general `scipy.linalg.expm`/`logm`,
which are neither vectorised over many poses nor accurate near identity.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

_SMALL_RAD = 1e-4  # below this angle, the V coefficients use their Taylor series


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


def T_from_Rp(R_a_b: np.ndarray | Rotation, p_a_m: np.ndarray) -> np.ndarray:
    """Transforms (..., 4, 4) from rotation matrices (..., 3, 3) (or a Rotation) and positions."""
    R = R_a_b.as_matrix() if isinstance(R_a_b, Rotation) else np.asarray(R_a_b, float)
    p = np.asarray(p_a_m, float)
    shape = np.broadcast_shapes(R.shape[:-2], p.shape[:-1])
    T = np.zeros((*shape, 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = p
    T[..., 3, 3] = 1.0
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


def compose(*T_chain: np.ndarray) -> np.ndarray:
    """`T_a_b @ T_b_c @ ...`, left to right, broadcasting over leading axes."""
    if not T_chain:
        raise ValueError("compose needs at least one transform")
    out = np.asarray(T_chain[0], float)
    for T in T_chain[1:]:
        out = out @ T
    return out


def relative(T_a_b0: np.ndarray, T_a_b1: np.ndarray) -> np.ndarray:
    """`T_b0_b1 = inv(T_a_b0) @ T_a_b1`: where b1 is seen from b0 (a motion in body frame b0)."""
    return T_inv(T_a_b0) @ T_a_b1


def pose_from_T(T_a_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(translation in metres, quaternion w x y z with w >= 0) of a transform."""
    q = Rotation.from_matrix(T_a_b[..., :3, :3]).as_quat(canonical=True, scalar_first=True)
    return T_a_b[..., :3, 3].copy(), q


def translation_m(T_a_b: np.ndarray) -> np.ndarray:
    return T_a_b[..., :3, 3]


def rotation_angle_deg(T_a_b: np.ndarray) -> float | np.ndarray:
    """Angle of the rotation part in degrees (the geodesic distance to identity)."""
    return np.degrees(Rotation.from_matrix(T_a_b[..., :3, :3]).magnitude())


def skew(v: np.ndarray) -> np.ndarray:
    """The cross-product matrices (..., 3, 3) of vectors (..., 3): `skew(a) @ b == a x b`."""
    v = np.asarray(v, float)
    S = np.zeros((*v.shape[:-1], 3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def _v_coeffs(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(1 - cos t)/t^2 and (t - sin t)/t^3, with their series below `_SMALL_RAD`."""
    small = theta < _SMALL_RAD
    t = np.where(small, 1.0, theta)
    a = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(t)) / t**2)
    b = np.where(small, 1.0 / 6.0 - theta**2 / 120.0, (t - np.sin(t)) / t**3)
    return a, b


def so3_left_jacobian(phi_rad: np.ndarray) -> np.ndarray:
    """V(phi) (..., 3, 3): the SO(3) left Jacobian, the translation map in `se3_exp`."""
    phi = np.asarray(phi_rad, float)
    K = skew(phi)
    a, b = _v_coeffs(np.linalg.norm(phi, axis=-1))
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def so3_left_jacobian_inv(phi_rad: np.ndarray) -> np.ndarray:
    """V(phi)^-1 (..., 3, 3), the translation map in `se3_log`."""
    phi = np.asarray(phi_rad, float)
    K = skew(phi)
    theta = np.linalg.norm(phi, axis=-1)
    small = theta < _SMALL_RAD
    t = np.where(small, 1.0, theta)
    c = np.where(
        small,
        1.0 / 12.0 + theta**2 / 720.0,
        (1.0 - t * np.sin(t) / (2.0 * (1.0 - np.cos(t)))) / t**2,
    )
    return np.eye(3) - 0.5 * K + c[..., None, None] * (K @ K)


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """Transforms (..., 4, 4) from 6-vectors `[phi rad, rho m]` (..., 6)."""
    xi = np.asarray(xi, float)
    phi, rho = xi[..., :3], xi[..., 3:]
    R = Rotation.from_rotvec(phi.reshape(-1, 3)).as_matrix().reshape(*phi.shape[:-1], 3, 3)
    p = np.einsum("...ij,...j->...i", so3_left_jacobian(phi), rho)
    return T_from_Rp(R, p)


def se3_log(T_a_b: np.ndarray) -> np.ndarray:
    """6-vectors `[phi rad, rho m]` (..., 6) of transforms (..., 4, 4); inverse of `se3_exp`."""
    T = np.asarray(T_a_b, float)
    phi = Rotation.from_matrix(T[..., :3, :3].reshape(-1, 3, 3)).as_rotvec()
    phi = phi.reshape(*T.shape[:-2], 3)
    rho = np.einsum("...ij,...j->...i", so3_left_jacobian_inv(phi), T[..., :3, 3])
    return np.concatenate([phi, rho], axis=-1)


def adjoint(T_a_b: np.ndarray) -> np.ndarray:
    """Adjoints (..., 6, 6) for the [rot, trans] order: `[[R, 0], [skew(p) R, R]]`."""
    T = np.asarray(T_a_b, float)
    R, p = T[..., :3, :3], T[..., :3, 3]
    Ad = np.zeros((*T.shape[:-2], 6, 6))
    Ad[..., :3, :3] = R
    Ad[..., 3:, 3:] = R
    Ad[..., 3:, :3] = skew(p) @ R
    return Ad


def rigidity_error(T_a_b: np.ndarray) -> np.ndarray:
    """How far from a rigid transform: max of |R^T R - I|, |det R - 1| and the bottom row's error.

    NaN or inf anywhere gives inf. Vectorised over leading axes.
    """
    T = np.asarray(T_a_b, float)
    if T.shape[-2:] != (4, 4):
        raise ValueError(f"expected (..., 4, 4) transforms, got shape {T.shape}")
    finite = np.all(np.isfinite(T), axis=(-2, -1))
    Tf = np.where(finite[..., None, None], T, np.eye(4))
    R = Tf[..., :3, :3]
    ortho = np.max(np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)), axis=(-2, -1))
    det = np.abs(np.linalg.det(R) - 1.0)
    bottom = np.max(np.abs(Tf[..., 3, :] - [0.0, 0.0, 0.0, 1.0]), axis=-1)
    err = np.maximum(np.maximum(ortho, det), bottom)
    return np.where(finite, err, np.inf)


def is_rigid(T_a_b: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """True where `T_a_b` is a finite rigid transform to within `tol` (see `rigidity_error`)."""
    return rigidity_error(T_a_b) <= tol
