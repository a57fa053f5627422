"""A small ray-casting renderer of the test scene (numpy; OpenCV only in the camera model).

Every pixel is sampled `supersample` x `supersample` times (box-filter
anti-aliasing, so chessboard corners land where the model projects them to
a few hundredths of a pixel); each sample's ray is intersected with the
floor (z = 0) and the box (slab test in the box frame), the nearest hit
wins. The chessboard is shaded analytically, the box faces by bilinear
lookup of their textures. Rays come from `Pinhole.pixel_rays`,
the inverse of the projection the calibration fits, so distortion is
rendered exactly. Optional Gaussian pixel noise (grey levels), then 8 bits.
"""

from __future__ import annotations

import numpy as np

from hybridd.camera.pinhole import Pinhole
from hybridd.camera.scene import Box, Scene
from hybridd.geometry.se3 import T_inv

_FAR = np.inf


def _rotate(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """`v @ R.T` for many vectors (N, 3); einsum, as matmul is slow for this shape."""
    return np.einsum("ij,kj->ki", R, v)


def _box_hits(box: Box, o_world: np.ndarray, d_world: np.ndarray):
    """(t, face, tex_u, tex_v) of each ray's entry into the box; t = inf where it misses.

    Rays that miss the box's bounding sphere are culled first; the slab test
    then runs per axis on 1-D arrays (much faster than on (N, 3) strides).
    """
    n = len(d_world)
    t_out = np.full(n, _FAR)
    face_out = np.zeros(n, np.int8)
    u_out = np.zeros(n, np.float32)
    v_out = np.zeros(n, np.float32)
    T_box_world = T_inv(box.T_world_box)
    o = T_box_world[:3, :3] @ o_world + T_box_world[:3, 3]
    sx, sy, sz = box.size_m
    lo = np.array([-sx / 2, -sy / 2, 0.0])
    hi = np.array([sx / 2, sy / 2, sz])
    centre, radius = (lo + hi) / 2, np.linalg.norm(hi - lo) / 2
    d_all = _rotate(T_box_world[:3, :3], d_world)
    w = centre - o
    along = np.einsum("ij,j->i", d_all, w)
    d2 = np.einsum("ij,ij->i", d_all, d_all)
    miss2 = w @ w - along**2 / d2
    cand = np.flatnonzero((miss2 <= radius**2) & (along > 0))
    if len(cand) == 0:
        return t_out, face_out, u_out, v_out
    d = [np.ascontiguousarray(d_all[cand, k]) for k in range(3)]
    t_near = np.full(len(cand), -np.inf)
    t_far = np.full(len(cand), np.inf)
    axis = np.zeros(len(cand), np.int8)
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in range(3):
            inv = 1.0 / d[k]
            t1 = (lo[k] - o[k]) * inv
            t2 = (hi[k] - o[k]) * inv
            near = np.fmin(t1, t2)
            better = near > t_near
            t_near = np.where(better, near, t_near)
            axis = np.where(better, k, axis).astype(np.int8)
            t_far = np.fmin(t_far, np.fmax(t1, t2))
    hit = (t_near <= t_far) & (t_near > 1e-9)
    idx = cand[hit]
    t = t_near[hit]
    ax = axis[hit]
    p = [o[k] + t * d[k][hit] for k in range(3)]
    rel = np.stack([(p[k] - lo[k]) / (hi[k] - lo[k]) for k in range(3)], axis=1)
    d_ax = np.choose(ax, [d[0][hit], d[1][hit], d[2][hit]])
    face_out[idx] = 2 * ax + (d_ax < 0)  # -x, +x, -y, +y, -z, +z
    other = np.array([[1, 2], [0, 2], [0, 1]])[ax]
    rows = np.arange(len(idx))
    u_out[idx] = rel[rows, other[:, 0]]
    v_out[idx] = rel[rows, other[:, 1]]
    t_out[idx] = t
    return t_out, face_out, u_out, v_out


def _bilinear(tex: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear lookup of `tex` (n, n) at texture coordinates u, v in [0, 1] (u along columns)."""
    n_rows, n_cols = tex.shape
    x = np.clip(u, 0.0, 1.0) * (n_cols - 1)
    y = np.clip(v, 0.0, 1.0) * (n_rows - 1)
    x0 = np.minimum(x.astype(np.int32), n_cols - 2)
    y0 = np.minimum(y.astype(np.int32), n_rows - 2)
    fx, fy = x - x0, y - y0
    top = tex[y0, x0] * (1 - fx) + tex[y0, x0 + 1] * fx
    bottom = tex[y0 + 1, x0] * (1 - fx) + tex[y0 + 1, x0 + 1] * fx
    return top * (1 - fy) + bottom * fy


def render(
    scene: Scene,
    camera: Pinhole,
    T_world_camera: np.ndarray,
    *,
    supersample: int = 3,
    noise_grey: float = 1.0,
    rng: np.random.Generator | None = None,
    rays_camera: np.ndarray | None = None,
) -> np.ndarray:
    """The grayscale image (H, W) uint8 that `camera` at `T_world_camera` sees of `scene`.

    `rays_camera`: `camera.pixel_rays(supersample)`, passed in to reuse it
    across many images (undistorting a million samples is the slow part).
    """
    s = int(supersample)
    rays = camera.pixel_rays(s) if rays_camera is None else rays_camera
    hs, ws = rays.shape[:2]
    d = _rotate(T_world_camera[:3, :3], rays.reshape(-1, 3))
    o = T_world_camera[:3, 3]
    out = np.full(len(d), scene.sky_grey, np.float32)

    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = np.where(d[:, 2] < 0, -o[2] / d[:, 2], _FAR)
    t_floor = np.where(t_floor > 0, t_floor, _FAR)
    t_box = np.full(len(d), _FAR)
    if scene.box is not None:
        t_box, face, u, v = _box_hits(scene.box, o, d)

    floor = np.isfinite(t_floor) & (t_floor <= t_box)
    if floor.any():
        p = o + t_floor[floor, None] * d[floor]
        T_target_world = T_inv(scene.board.T_world_target)
        q = _rotate(T_target_world[:3, :3], p) + T_target_world[:3, 3]
        on_sheet, grey = scene.board.shade(q[:, 0], q[:, 1])
        out[floor] = np.where(on_sheet, grey, scene.floor_grey)

    if scene.box is not None:
        boxed = np.isfinite(t_box) & (t_box < t_floor)
        for f in range(6):
            m = boxed & (face == f)
            if not m.any():
                continue
            val = _bilinear(scene.box.textures[f], u[m], v[m])
            out[m] = val * scene.box.brightness[f]

    img = out.reshape(hs // s, s, ws // s, s).mean(axis=(1, 3)) * 255.0
    if noise_grey > 0:
        rng = rng or np.random.default_rng(0)
        img = img + rng.normal(scale=noise_grey, size=img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
