"""Triangulation with tracked camera poses: midpoint of the common normal, linear DLT, checks.

The reconstruction's geometry (issue 6, item 3), written on undistorted
normalised image coordinates (`Pinhole.normalized`) so the intrinsics are
out of the way: a view is `T_world_camera`, an observation `(x, y)` with
the ray `R_world_camera @ [x, y, 1]` from the camera's centre.

- `midpoint`: two views; the point halfway along the common normal of the
  two rays (the second seed's method), and the rays' gap (m).
- `dlt`: N >= 2 views; the linear (DLT) solution, the null vector of the
  stacked `x P3 - P1`, `y P3 - P2` rows (Hartley and Zisserman, 12.2).
- `reprojection_error`: per view, in normalised units (times f for pixels).
- `sampson_error`: the first-order epipolar distance of a pair, with the
  essential matrix of the two tracked poses, to reject false matches before
  triangulating.
"""

from __future__ import annotations

import numpy as np

from hybridd.geometry.se3 import T_inv, skew


def rays_world(T_world_camera: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Unit ray directions (N, 3) in the world of normalised coordinates (N, 2)."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    d = np.column_stack([xy, np.ones(len(xy))]) @ T_world_camera[:3, :3].T
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def midpoint(
    T_world_camera_a: np.ndarray, xy_a: np.ndarray, T_world_camera_b: np.ndarray, xy_b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(points (N, 3), gap (N,) m): the midpoints of the common normals of ray pairs.

    Rays that are parallel (no baseline angle) give NaN.
    """
    o1, o2 = T_world_camera_a[:3, 3], T_world_camera_b[:3, 3]
    d1, d2 = rays_world(T_world_camera_a, xy_a), rays_world(T_world_camera_b, xy_b)
    w = o1 - o2
    b = np.einsum("ij,ij->i", d1, d2)
    d = d1 @ w
    e = d2 @ w
    den = 1.0 - b**2
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(den > 1e-12, (b * e - d) / den, np.nan)
        t = np.where(den > 1e-12, (e - b * d) / den, np.nan)
    p1 = o1 + s[:, None] * d1
    p2 = o2 + t[:, None] * d2
    return 0.5 * (p1 + p2), np.linalg.norm(p1 - p2, axis=1)


def dlt(T_world_camera: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Points (N, 3) from V views: poses (V, 4, 4), normalised observations (V, N, 2)."""
    T_cw = T_inv(np.asarray(T_world_camera, float))
    P = T_cw[:, :3, :]  # (V, 3, 4): normalised camera matrices [R | t]
    xy = np.asarray(xy, float)
    A = np.concatenate(
        [
            xy[:, :, 0, None] * P[:, None, 2, :] - P[:, None, 0, :],
            xy[:, :, 1, None] * P[:, None, 2, :] - P[:, None, 1, :],
        ],
        axis=0,
    )  # (2V, N, 4)
    A = np.swapaxes(A, 0, 1)  # (N, 2V, 4)
    A = A / np.linalg.norm(A, axis=2, keepdims=True)
    _, _, Vt = np.linalg.svd(A)
    X = Vt[:, -1, :]
    return X[:, :3] / X[:, 3:4]


def reprojection_error(T_world_camera: np.ndarray, xy: np.ndarray, p_world: np.ndarray):
    """|observed - projected| (V, N) in normalised units; inf behind a camera."""
    T_cw = T_inv(np.asarray(T_world_camera, float))
    pc = np.einsum("vij,nj->vni", T_cw[:, :3, :3], p_world) + T_cw[:, None, :3, 3]
    z = pc[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        proj = pc[..., :2] / z[..., None]
    err = np.linalg.norm(proj - np.asarray(xy, float), axis=-1)
    return np.where(z > 0, err, np.inf)


def essential(T_world_camera_a: np.ndarray, T_world_camera_b: np.ndarray) -> np.ndarray:
    """E with `[x_b, 1] E [x_a, 1]^T = 0` for a point seen in both views."""
    T_ba = T_inv(T_world_camera_b) @ T_world_camera_a
    return skew(T_ba[:3, 3]) @ T_ba[:3, :3]


def sampson_error(
    T_world_camera_a: np.ndarray, xy_a: np.ndarray, T_world_camera_b: np.ndarray, xy_b: np.ndarray
) -> np.ndarray:
    """First-order distance (N,) of matches to their epipolar lines, normalised units."""
    E = essential(T_world_camera_a, T_world_camera_b)
    xa = np.column_stack([np.asarray(xy_a, float), np.ones(len(xy_a))])
    xb = np.column_stack([np.asarray(xy_b, float), np.ones(len(xy_b))])
    Exa = xa @ E.T
    Etxb = xb @ E
    num = np.einsum("ij,ij->i", xb, Exa)
    den = Exa[:, 0] ** 2 + Exa[:, 1] ** 2 + Etxb[:, 0] ** 2 + Etxb[:, 1] ** 2
    return np.abs(num) / np.sqrt(np.maximum(den, 1e-300))


def _camera_points(T_world_camera: np.ndarray, p_world: np.ndarray) -> np.ndarray:
    """Points in each camera's frame (V, N, 3) of world points (N, 3)."""
    T_cw = T_inv(np.asarray(T_world_camera, float))
    return np.einsum("vij,nj->vni", T_cw[:, :3, :3], p_world) + T_cw[:, None, :3, 3]


def _projection_jacobian(pc: np.ndarray) -> np.ndarray:
    """d(x/z, y/z) / d(camera-frame point): (..., 2, 3) at camera-frame points (..., 3)."""
    z = pc[..., 2]
    J = np.zeros((*pc.shape[:-1], 2, 3))
    J[..., 0, 0] = 1.0 / z
    J[..., 1, 1] = 1.0 / z
    J[..., 0, 2] = -pc[..., 0] / z**2
    J[..., 1, 2] = -pc[..., 1] / z**2
    return J


def refine(
    T_world_camera: np.ndarray,
    xy: np.ndarray,
    seen: np.ndarray,
    p0_world: np.ndarray,
    *,
    iterations: int = 5,
) -> np.ndarray:
    """Points (N, 3) minimising the squared reprojection error over the views that see them.

    Gauss-Newton from `p0_world` (N, 3), e.g. the DLT solution: the DLT
    minimises an algebraic error that weighs the views by their depth, this
    the geometric one (the maximum-likelihood point under equal isotropic
    pixel noise). Views (V, 4, 4), normalised observations (N, V, 2), `seen`
    (N, V) bool selects each point's views (at least two). Points whose
    normal equations are singular keep their start.
    """
    R_cw = np.swapaxes(np.asarray(T_world_camera, float)[:, :3, :3], 1, 2)  # (V, 3, 3)
    w = np.asarray(seen, float)
    p = np.array(p0_world, float)
    for _ in range(iterations):
        pc = np.swapaxes(_camera_points(T_world_camera, p), 0, 1)  # (N, V, 3)
        r = pc[..., :2] / pc[..., 2:3] - xy  # (N, V, 2)
        J = _projection_jacobian(pc) @ R_cw  # (N, V, 2, 3): d residual / d p_world
        H = np.einsum("nv,nvki,nvkj->nij", w, J, J)
        g = np.einsum("nv,nvki,nvk->ni", w, J, r)
        ok = np.linalg.det(H) > 1e-30
        step = np.zeros_like(p)
        step[ok] = np.linalg.solve(H[ok], g[ok][..., None])[..., 0]
        p -= step
        if np.abs(step).max(initial=0.0) < 1e-9:
            break
    return p


def point_covariance(
    T_world_camera: np.ndarray,
    p_world: np.ndarray,
    seen: np.ndarray,
    sigma_xy: float,
    cov_camera: np.ndarray | None = None,
) -> np.ndarray:
    """The predicted covariance (N, 3, 3) m^2 of triangulated points, from the Jacobian.

    First order: `inv(sum_v J_v^T C_v^-1 J_v)` with `J_v` the derivative of
    view v's normalised projection by the world point and `C_v` its
    observation covariance, `sigma_xy^2 I` (the matching noise, normalised
    units: pixels / f) plus, when `cov_camera` (V, 6, 6) is given, the
    camera pose's share: its covariance (right perturbation `[rot rad,
    trans m]` in the camera frame, as `hybridd.geometry.se3`) through the
    projection's derivative by the pose. A pose error moves every point of a
    view together, so this is each point's own uncertainty, not that of the
    points' mean.
    """
    T = np.asarray(T_world_camera, float)
    R_cw = np.swapaxes(T[:, :3, :3], 1, 2)
    pc = np.swapaxes(_camera_points(T, p_world), 0, 1)  # (N, V, 3)
    Jp = _projection_jacobian(pc)  # (N, V, 2, 3)
    J = Jp @ R_cw
    C = np.broadcast_to(np.eye(2) * sigma_xy**2, (*pc.shape[:2], 2, 2)).copy()
    if cov_camera is not None:
        # d p_camera / d [phi, rho] of a right perturbation: [skew(p_camera), -I]
        eye = np.broadcast_to(-np.eye(3), (*pc.shape[:2], 3, 3))
        dpc = np.concatenate([skew(pc), eye], axis=-1)  # (N, V, 3, 6)
        Jx = Jp @ dpc  # (N, V, 2, 6)
        C += Jx @ np.asarray(cov_camera, float)[None] @ np.swapaxes(Jx, -1, -2)
    Ci = np.linalg.inv(C) * np.asarray(seen, float)[..., None, None]
    info = np.einsum("nvki,nvkl,nvlj->nij", J, Ci, J)
    return np.linalg.inv(info)
