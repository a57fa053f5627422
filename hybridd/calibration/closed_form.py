"""Closed-form hand-eye solutions of `B_ab @ X = X @ A_ab`: starts for the nonlinear fit.

- Park & Martin (1994): rotation from the rotation vectors, `rotvec(B_ab) =
  R_X rotvec(A_ab)`, solved as an orthogonal Procrustes problem with
  `Rotation.align_vectors` (the same least-squares solution as Park-Martin's
  `(M^T M)^-1/2 M^T`, but also defined for exactly two motions, where `M^T M`
  is singular); then translation by linear least squares from
  `(R_B - I) t_X = R_X t_A - t_B`.
- Andreff et al. (2001): rotation from the null space of the linear system
  `(I3 kron R_B - R_A^T kron I3) vec(R_X) = 0` (column-major vec), projected
  onto SO(3); translation as above.
- Daniilidis (1999): dual quaternions; the 6x8 system per motion and its
  2-D null space. The quaternion product matrices are written by hand here
  because scipy's Rotation composes rotations but does not expose its
  product as a matrix acting on a quaternion, which the linear system needs.

Every solver takes motions (see `hybridd.calibration.motions`) and returns
X (4, 4). Callers check observability first; these do not.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from hybridd.calibration.errors import DegenerateMotionError
from hybridd.calibration.motions import Motions
from hybridd.geometry.se3 import T_from_Rp


def _translation(m: Motions, R_X: np.ndarray) -> np.ndarray:
    """t_X from `(R_B - I) t_X = R_X t_A - t_B`, stacked over the motions."""
    M = (m.B_ab[:, :3, :3] - np.eye(3)).reshape(-1, 3)
    rhs = (m.A_ab[:, :3, 3] @ R_X.T - m.B_ab[:, :3, 3]).reshape(-1)
    t, *_ = np.linalg.lstsq(M, rhs, rcond=None)
    return t


def _project_so3(M: np.ndarray) -> np.ndarray:
    """The rotation nearest to M (Frobenius), via SVD, det +1."""
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def park_martin(m: Motions) -> np.ndarray:
    """X by Park & Martin: rotation vectors aligned (Procrustes), then translation."""
    alpha = Rotation.from_matrix(m.B_ab[:, :3, :3]).as_rotvec()
    beta = Rotation.from_matrix(m.A_ab[:, :3, :3]).as_rotvec()
    R, _ = Rotation.align_vectors(alpha, beta)
    R_X = R.as_matrix()
    return T_from_Rp(R_X, _translation(m, R_X))


def andreff(m: Motions) -> np.ndarray:
    """X by Andreff's linear (Kronecker) formulation for the rotation, then translation."""
    I3 = np.eye(3)
    rows = [
        np.kron(I3, RB) - np.kron(RA.T, I3)
        for RB, RA in zip(m.B_ab[:, :3, :3], m.A_ab[:, :3, :3], strict=True)
    ]
    _, _, Vt = np.linalg.svd(np.concatenate(rows, axis=0))
    R_raw = Vt[-1].reshape(3, 3, order="F")
    if np.linalg.det(R_raw) < 0:
        R_raw = -R_raw
    R_X = _project_so3(R_raw)
    return T_from_Rp(R_X, _translation(m, R_X))


def _qmat_left(q: np.ndarray) -> np.ndarray:
    """(N, 4, 4) L(q) with `q * p = L(q) p`, quaternions (w, x, y, z)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack(
        [
            np.stack([w, -x, -y, -z], -1),
            np.stack([x, w, -z, y], -1),
            np.stack([y, z, w, -x], -1),
            np.stack([z, -y, x, w], -1),
        ],
        axis=1,
    )


def _qmat_right(q: np.ndarray) -> np.ndarray:
    """(N, 4, 4) R(q) with `p * q = R(q) p`, quaternions (w, x, y, z)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack(
        [
            np.stack([w, -x, -y, -z], -1),
            np.stack([x, w, z, -y], -1),
            np.stack([y, -z, w, x], -1),
            np.stack([z, y, -x, w], -1),
        ],
        axis=1,
    )


def _dual_quat(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(real, dual) parts (N, 4) of transforms, real part with w >= 0."""
    q = Rotation.from_matrix(T[:, :3, :3]).as_quat(canonical=True, scalar_first=True)
    t = np.concatenate([np.zeros((len(T), 1)), T[:, :3, 3]], axis=1)
    return q, 0.5 * np.einsum("nij,nj->ni", _qmat_left(t), q)


def daniilidis(m: Motions) -> np.ndarray:
    """X by Daniilidis' dual-quaternion method (simultaneous rotation and translation)."""
    qa, qa_d = _dual_quat(m.B_ab)  # the "A" of AX = XB is our B_ab
    qb, qb_d = _dual_quat(m.A_ab)
    # (a * x - x * b) = 0 and its dual part, for x = (q, q'):
    La, Lad = _qmat_left(qa), _qmat_left(qa_d)
    Rb, Rbd = _qmat_right(qb), _qmat_right(qb_d)
    top = np.concatenate([La - Rb, np.zeros_like(La)], axis=2)
    bot = np.concatenate([Lad - Rbd, La - Rb], axis=2)
    S = np.concatenate([top, bot], axis=1).reshape(-1, 8)
    _, _, Vt = np.linalg.svd(S)
    v1, v2 = Vt[-1], Vt[-2]
    u1, w1, u2, w2 = v1[:4], v1[4:], v2[:4], v2[4:]
    # x = l1 v1 + l2 v2 with |q| = 1 and q . q' = 0
    a = u1 @ w1
    b = u1 @ w2 + u2 @ w1
    c = u2 @ w2
    if abs(a) > 1e-12:
        disc = b * b - 4 * a * c
        if disc < 0:
            raise DegenerateMotionError("dual-quaternion system has no real solution")
        roots = [(-b + s * np.sqrt(disc)) / (2 * a) for s in (1.0, -1.0)]  # s = l1 / l2
        best = max(roots, key=lambda s: (s * u1 + u2) @ (s * u1 + u2))
        l2 = 1.0 / np.sqrt((best * u1 + u2) @ (best * u1 + u2))
        l1 = best * l2
    else:  # a == 0: l2 = 0 is one root
        l1, l2 = 1.0 / np.linalg.norm(u1), 0.0
    x = l1 * v1 + l2 * v2
    q, qd = x[:4], x[4:]
    R_X = Rotation.from_quat(q, scalar_first=True).as_matrix()
    # t = 2 q' q*
    q_conj = q * np.array([1.0, -1.0, -1.0, -1.0])
    t = 2.0 * (_qmat_left(qd[None])[0] @ q_conj)
    return T_from_Rp(R_X, t[1:] / (q @ q))


CLOSED_FORMS = {"park_martin": park_martin, "andreff": andreff, "daniilidis": daniilidis}
