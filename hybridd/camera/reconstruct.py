"""Reconstruction from tracked images: features, dense matches, patch refinement, triangulation.

Issue 6, item 3. The camera poses come from the tracker and are not
estimated here; everything below works on images undistorted once to the
calibrated pinhole (as COLMAP does before its dense stage), so that a
plane between two views is a homography.

1. Sparse: SIFT keypoints per image; for every pair of views ratio-test
   matches, kept when their epipolar (Sampson) distance under the tracked
   poses is within `epipolar_px` and the midpoint of the common normal of
   the two rays lies in front of both cameras (Sampson alone passes points
   behind a camera). Accepted matches join (view, keypoint) nodes into
   tracks (union-find); a track that sees one view twice is ambiguous and
   dropped, one of fewer than `min_views` too (a false match along the
   epipolar line of two views passes every two-view check). The rest:
   DLT over all views, Gauss-Newton on the reprojection error, kept when
   every error is within `sparse_reproj_px` and the rays' widest angle at
   least `min_angle_deg`. With `dense=False` these are the output.
2. Dense: per reference view, plane sweeps (zero-mean NCC of 7x7 windows
   with some texture, averaged over two neighbouring views) in two
   families, a Manhattan-world prior (Gallup et al. 2007, "multiple
   sweeping directions"; Furukawa et al. 2009): fronto-parallel planes,
   against the two nearest views (5-45 degrees apart) in 0.5 px steps over
   the depth range of the sparse points the view sees, within their convex
   hull; and, in a view that sees the world's horizontal planes within 75
   degrees of head-on, horizontal planes z = const (the tracker's world is
   z up; a box's top, the floor) against the two views 5-70 degrees away
   that see them most nearly head-on, in 1 px steps over the sparse
   points' heights, 40 px beyond their hull (a top seen at 60-75 degrees
   has too few SIFT points of its own). A fronto-parallel window on a
   surface that slanted is foreshortened differently in each view and
   does not match; the right plane's homography undoes it. Per pixel the
   best plane of either family wins, refined by a parabola through its
   neighbours; a pixel on a `dense_step_px` grid becomes a
   candidate when its NCC is at least `ncc_min` and another view's depth
   map agrees within `consistency` of the depth. Candidates, with the
   sparse points, are thinned to one per `voxel_m` cube.
3. Refinement, of sparse and dense candidates alike: a local plane (normal
   by PCA of the neighbouring candidates) carries the reference view's
   11x11 patch into every other view that faces the point within
   `max_incidence_deg`; there a Lucas-Kanade step with gain and offset
   (translation on top of the plane's warp) finds it to a few hundredths of
   a pixel, kept when the aligned patches' NCC is at least `zncc_min`.
   Independent detections (SIFT) are a few tenths of a pixel off each
   other; this is what brings the points to the millimetre. The point is
   triangulated again (Gauss-Newton on the reprojection error), views
   whose error exceeds `reproj_px` dropped, and the alignment repeated from
   it. A candidate whose own pixel is not on texture, or lies within
   `flat_margin_px` of a textureless region, is not refined: its patch
   would be aligned by the texture beside it (the points then fatten the
   silhouette by up to the patch's half width). Kept: points with
   `min_views` views, a ray angle of `min_angle_deg`, a predicted 1-sigma
   (the largest axis of the covariance from the Jacobian: the matching
   noise, estimated from all residuals, and the poses' covariance if given)
   of at most `max_sigma_m`, and a locally planar neighbourhood (surface
   variation within `planarity_radius_m` at most `max_variation`): the
   patch model is a plane, and across an edge of the box it rounds the
   corner off by 5-20 mm.

Output (`Cloud`): points, grey level (reference view), views per point,
predicted 1-sigma and RMS reprojection error; `write_ply` saves them.
Deterministic: no random sampling anywhere.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hybridd.camera.pinhole import Pinhole
from hybridd.camera.triangulate import (
    dlt,
    midpoint,
    point_covariance,
    refine,
    reprojection_error,
    sampson_error,
)
from hybridd.geometry.se3 import T_inv

NCC_WINDOW_PX = 7  # plane-sweep window
PATCH_HALF_PX = 5  # refinement patch: 11 x 11
LK_ITERATIONS = 8
SWEEP_STEP_PX = 0.5  # largest image step between two swept planes
HORIZONTAL_MAX_INCIDENCE_DEG = 75.0  # horizontal planes swept in views that see them within this
HORIZONTAL_STEP_PX = 1.0  # their largest image step between two planes (median point)
HORIZONTAL_MAX_PLANES = 300
HORIZONTAL_MARGIN_PX = 40  # swept this far beyond the sparse points' hull


@dataclass(frozen=True)
class Cloud:
    """Reconstructed points (N, 3) in the world frame, with per-point figures.

    `grey` (N,) uint8 from the reference view, `n_views` (N,) the views
    that agree on the point, `sigma_m` (N,) the predicted 1-sigma of the
    worst axis, `reproj_px` (N,) the RMS reprojection error over its views.
    """

    points_m: np.ndarray
    grey: np.ndarray
    n_views: np.ndarray
    sigma_m: np.ndarray
    reproj_px: np.ndarray

    @classmethod
    def empty(cls) -> Cloud:
        z = np.zeros(0)
        return cls(np.zeros((0, 3)), np.zeros(0, np.uint8), np.zeros(0, int), z, z)


@dataclass(frozen=True)
class _Views:
    """The images undistorted to `K_px`, their validity, gradients and poses."""

    images: list[np.ndarray]  # float32 (H, W), NaN outside the source image
    grad_x: list[np.ndarray]
    grad_y: list[np.ndarray]
    K_px: np.ndarray
    T_world_camera: np.ndarray  # (V, 4, 4)

    @property
    def shape(self) -> tuple[int, int]:
        return self.images[0].shape

    def xy(self, uv_px: np.ndarray) -> np.ndarray:
        """Normalised coordinates (..., 2) of undistorted pixels (..., 2)."""
        K = self.K_px
        y = (uv_px[..., 1] - K[1, 2]) / K[1, 1]
        x = (uv_px[..., 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        return np.stack([x, y], axis=-1)

    def uv(self, xy: np.ndarray) -> np.ndarray:
        """Undistorted pixels (..., 2) of normalised coordinates (..., 2)."""
        K = self.K_px
        u = K[0, 0] * xy[..., 0] + K[0, 1] * xy[..., 1] + K[0, 2]
        return np.stack([u, K[1, 1] * xy[..., 1] + K[1, 2]], axis=-1)

    def project(self, v: int, p_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(undistorted pixels (..., 2), depth (...)) of world points (..., 3) in view v."""
        T_cw = T_inv(self.T_world_camera[v])
        pc = p_world @ T_cw[:3, :3].T + T_cw[:3, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            return self.uv(pc[..., :2] / pc[..., 2:3]), pc[..., 2]

    def inside(self, uv_px: np.ndarray, margin_px: float) -> np.ndarray:
        h, w = self.shape
        u, v = uv_px[..., 0], uv_px[..., 1]
        return (
            (u >= margin_px)
            & (u <= w - 1 - margin_px)
            & (v >= margin_px)
            & (v <= h - 1 - margin_px)
        )


def _undistorted_views(images: Sequence[np.ndarray], T: np.ndarray, camera: Pinhole) -> _Views:
    import cv2

    h, w = camera.height_px, camera.width_px
    K = camera.K_px.copy()
    mx, my = cv2.initUndistortRectifyMap(K, camera.dist, None, K, (w, h), cv2.CV_32FC1)
    outside = (mx < 0) | (mx > w - 1) | (my < 0) | (my > h - 1)
    out, gx, gy = [], [], []
    for img in images:
        u = cv2.remap(np.asarray(img, np.float32), mx, my, cv2.INTER_CUBIC)
        u[outside] = np.nan
        out.append(u)
        gx.append(cv2.Scharr(np.nan_to_num(u), cv2.CV_32F, 1, 0, scale=1.0 / 32))
        gy.append(cv2.Scharr(np.nan_to_num(u), cv2.CV_32F, 0, 1, scale=1.0 / 32))
    return _Views(out, gx, gy, K, T)


def _sample(img: np.ndarray, uv_px: np.ndarray) -> np.ndarray:
    """Bilinear samples (...) float32 of `img` at pixels (..., 2); NaN outside."""
    import cv2

    u = np.ascontiguousarray(uv_px[..., 0], np.float32)
    v = np.ascontiguousarray(uv_px[..., 1], np.float32)
    shape = u.shape
    cols = shape[-1] if len(shape) == 2 and shape[-1] < 4096 else 1024
    u, v = u.reshape(-1), v.reshape(-1)
    n = len(u)
    rows = -(-n // cols)
    if rows * cols != n:
        u = np.concatenate([u, np.full(rows * cols - n, -10.0, np.float32)])
        v = np.concatenate([v, np.full(rows * cols - n, -10.0, np.float32)])
    u, v = u.reshape(rows, cols), v.reshape(rows, cols)
    out = []
    for r0 in range(0, rows, 30000):  # remap's maps stay below 32767 rows
        out.append(
            cv2.remap(
                img,
                u[r0 : r0 + 30000],
                v[r0 : r0 + 30000],
                cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=float("nan"),
            )
        )
    return np.concatenate(out).reshape(-1)[:n].reshape(shape)


class _UnionFind:
    def __init__(self, n: int) -> None:
        self.parent = np.arange(n)

    def find(self, i: int) -> int:
        p = self.parent
        while p[i] != i:
            p[i] = p[p[i]]
            i = p[i]
        return i

    def union(self, a: int, b: int) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self.parent[max(ra, rb)] = min(ra, rb)


def _ray_angle_deg(T_world_camera: np.ndarray, p_world: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """The widest angle (N,) between the rays from each point to the cameras that see it."""
    c = T_world_camera[:, :3, 3]
    rays = c[None] - p_world[:, None]  # (N, V, 3)
    rays /= np.linalg.norm(rays, axis=2, keepdims=True)
    cos = np.einsum("nvk,nwk->nvw", rays, rays)
    both = seen[:, :, None] & seen[:, None, :]
    cos = np.where(both, cos, 1.0)
    return np.degrees(np.arccos(np.clip(cos.min(axis=(1, 2)), -1.0, 1.0)))


@dataclass(frozen=True)
class _Sparse:
    p_world: np.ndarray  # (N, 3)
    seen: np.ndarray  # (N, V) bool
    uv_px: np.ndarray  # (N, V, 2) undistorted pixels, NaN where unseen


def _sparse(
    views: _Views,
    n_features: int,
    ratio: float,
    epipolar_px: float,
    reproj_px: float,
    min_angle_deg: float,
    min_views: int,
) -> _Sparse:
    """SIFT tracks over the views, triangulated and checked (step 1)."""
    import cv2

    T = views.T_world_camera
    n_views = len(T)
    f_px = float(np.sqrt(views.K_px[0, 0] * views.K_px[1, 1]))
    sift = cv2.SIFT_create(nfeatures=n_features)
    feats = []
    for img in views.images:
        gray = np.clip(np.rint(np.nan_to_num(img, nan=0.0)), 0, 255).astype(np.uint8)
        kps, desc = sift.detectAndCompute(gray, None)
        feats.append((np.array([k.pt for k in kps], float).reshape(-1, 2), desc))
    xy = [views.xy(uv) for uv, _ in feats]
    offsets = np.cumsum([0] + [len(u) for u, _ in feats])
    uf = _UnionFind(int(offsets[-1]))
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    for a in range(n_views):
        for b in range(a + 1, n_views):
            da, db = feats[a][1], feats[b][1]
            if da is None or db is None or len(da) < 2 or len(db) < 2:
                continue
            knn = matcher.knnMatch(da, db, k=2)
            pairs = [
                (m.queryIdx, m.trainIdx)
                for m, n in (p for p in knn if len(p) == 2)
                if m.distance < ratio * n.distance
            ]
            if not pairs:
                continue
            ia, ib = np.array(pairs).T
            d = sampson_error(T[a], xy[a][ia], T[b], xy[b][ib]) * f_px
            p_mid, _ = midpoint(T[a], xy[a][ia], T[b], xy[b][ib])
            z_a = views.project(a, p_mid)[1]
            z_b = views.project(b, p_mid)[1]
            ok = (d < epipolar_px) & (z_a > 0) & (z_b > 0)
            for i, j in zip(ia[ok], ib[ok], strict=True):
                uf.union(int(offsets[a] + i), int(offsets[b] + j))
    roots = np.array([uf.find(i) for i in range(int(offsets[-1]))], int)
    view_of = np.repeat(np.arange(n_views), np.diff(offsets))
    order = np.argsort(roots, kind="stable")
    groups = np.split(order, np.flatnonzero(np.diff(roots[order])) + 1) if len(order) else []
    tracks = []
    for g in groups:
        v = view_of[g]
        if len(g) >= max(min_views, 2) and len(np.unique(v)) == len(v):
            tracks.append(g)
    if not tracks:
        return _Sparse(np.zeros((0, 3)), np.zeros((0, n_views), bool), np.zeros((0, n_views, 2)))
    seen = np.zeros((len(tracks), n_views), bool)
    uv = np.full((len(tracks), n_views, 2), np.nan)
    for i, g in enumerate(tracks):
        v = view_of[g]
        seen[i, v] = True
        uv[i, v] = np.stack([feats[vi][0][k] for vi, k in zip(v, g - offsets[v], strict=True)])
    obs = views.xy(uv)
    p = np.zeros((len(tracks), 3))
    for k in np.unique(seen.sum(axis=1)):  # DLT per number of views
        for pattern in np.unique(seen[seen.sum(axis=1) == k], axis=0):
            m = np.all(seen == pattern, axis=1)
            p[m] = dlt(T[pattern], np.swapaxes(obs[m][:, pattern], 0, 1))
    p = refine(T, np.nan_to_num(obs), seen, p)
    err = reprojection_error(T, np.swapaxes(np.nan_to_num(obs), 0, 1), p).T * f_px
    good = np.all(np.where(seen, err <= reproj_px, True), axis=1)
    good &= _ray_angle_deg(T, p, seen) >= min_angle_deg
    return _Sparse(p[good], seen[good], uv[good])


def _box_mean(img: np.ndarray, k: int) -> np.ndarray:
    import cv2

    return cv2.boxFilter(img, cv2.CV_32F, (k, k), normalize=True, borderType=cv2.BORDER_REPLICATE)


def _unit_rays(T_world_camera: np.ndarray, centre_m: np.ndarray) -> np.ndarray:
    """Unit vectors (V, 3) from `centre_m` to each camera."""
    c = T_world_camera[:, :3, 3] - centre_m
    return c / np.linalg.norm(c, axis=1, keepdims=True)


def _neighbours(T: np.ndarray, centre_m: np.ndarray, r: int, n: int, lo_deg: float, hi_deg: float):
    """The up to n views nearest to view r by the angle at `centre_m`, within lo..hi degrees."""
    c = _unit_rays(T, centre_m)
    ang = np.degrees(np.arccos(np.clip(c @ c[r], -1.0, 1.0)))
    ok = [j for j in np.argsort(ang, kind="stable") if j != r and lo_deg <= ang[j] <= hi_deg]
    return ok[:n]


def _plane_neighbours(
    T: np.ndarray, centre_m: np.ndarray, r: int, facing_world: np.ndarray
) -> list[int]:
    """The two views that see the planes of normal `facing_world` at `centre_m` most nearly head-on.

    For a strongly slanted family (the horizontal planes of a box's top, seen
    at 60-75 degrees) the nearest views by angle are often the ones that see
    it edge-on; what matters is the plane's foreshortening. Candidates are
    5-70 degrees from view r and see the plane within HORIZONTAL_MAX_INCIDENCE_DEG.
    """
    c = _unit_rays(T, centre_m)
    ang = np.degrees(np.arccos(np.clip(c @ c[r], -1.0, 1.0)))
    cos_inc = c @ facing_world
    ok = (ang >= 5.0) & (ang <= 70.0)
    ok &= cos_inc >= np.cos(np.radians(HORIZONTAL_MAX_INCIDENCE_DEG))
    ok[r] = False
    return [j for j in np.argsort(-cos_inc, kind="stable") if ok[j]][:2]


@dataclass(frozen=True)
class _PlaneFamily:
    """Planes `normal_r . X = 1 / q` in the reference camera frame, swept over `q_per_m`.

    Fronto-parallel planes have the normal (0, 0, 1) and q the inverse
    depth; horizontal planes z = const in the world the normal
    `R_world_camera^T (0, 0, -1)` and q the inverse of the camera's height
    above them. `neighbours`: the views matched against the reference;
    `margin_px`: how far beyond the sparse points' hull the family is swept.
    """

    name: str
    normal_r: np.ndarray  # (3,) unit, reference camera frame
    q_per_m: np.ndarray  # (n_planes,) evenly spaced
    neighbours: list[int]
    margin_px: int


def _sweep_q(
    views: _Views,
    r: int,
    normal_r: np.ndarray,
    nb: list[int],
    X_r_m: np.ndarray,
    step_px: float,
    max_planes: int,
) -> np.ndarray | None:
    """Evenly spaced q (1/m) of planes `normal_r . X = 1/q` through the sparse points X_r_m (N, 3).

    The planes' distances span the points' 1st-99th percentiles with 10 %
    to spare; consecutive planes move the median sparse point by at most
    `step_px` in any neighbour, in at most `max_planes` planes. None when
    fewer than eight points lie in front of the planes.
    """
    d_m = X_r_m @ normal_r
    front = d_m > 0.05
    if front.sum() < 8:
        return None
    q_lo = 1.0 / (0.9 * np.percentile(d_m[front], 1))
    q_hi = 1.0 / (1.1 * np.percentile(d_m[front], 99))
    rays = X_r_m[front] / X_r_m[front, 2:3]
    n_dot = rays @ normal_r
    K, T = views.K_px, views.T_world_camera
    span = 0.0
    for j in nb:
        Tjr = T_inv(T[j]) @ T[r]
        ends = []
        for q in (q_lo, q_hi):
            pj = (rays / (q * n_dot)[:, None] @ Tjr[:3, :3].T + Tjr[:3, 3]) @ K.T
            ends.append(pj[:, :2] / pj[:, 2:3])
        span = max(span, float(np.median(np.linalg.norm(ends[0] - ends[1], axis=1))))
    n_planes = int(np.clip(np.ceil(span / step_px), 8, max_planes - 1)) + 1
    return np.linspace(q_lo, q_hi, n_planes)


def _plane_families(views: _Views, r: int, sparse: _Sparse) -> list[_PlaneFamily]:
    """The plane families swept in view r: fronto-parallel, and horizontal when seen well enough.

    A Manhattan-world prior (Gallup et al. 2007, Furukawa et al. 2009):
    besides the planes facing the camera, the world's horizontal planes
    (z up is the tracker's world frame, no truth), which is what the top of
    a machine or the floor is, when view r sees them from above within
    HORIZONTAL_MAX_INCIDENCE_DEG. A fronto-parallel window on such a surface
    is foreshortened differently in each view and does not match. A top
    seen at 60-75 degrees gives SIFT too little, so the horizontal family is
    swept HORIZONTAL_MARGIN_PX beyond the sparse points' hull.
    """
    T = views.T_world_camera
    seen = sparse.seen[:, r]
    T_cw = T_inv(T[r])
    X_r = sparse.p_world[seen] @ T_cw[:3, :3].T + T_cw[:3, 3]
    centre = np.median(sparse.p_world[seen], axis=0)
    out = []
    front = np.array([0.0, 0.0, 1.0])
    nb = _neighbours(T, centre, r, 2, 5.0, 45.0)
    q = _sweep_q(views, r, front, nb, X_r, SWEEP_STEP_PX, 601) if nb else None
    if q is not None:
        out.append(_PlaneFamily("fronto-parallel", front, q, nb, PATCH_HALF_PX))
    up_world = np.array([0.0, 0.0, 1.0])
    cos_max = np.cos(np.radians(HORIZONTAL_MAX_INCIDENCE_DEG))
    if _unit_rays(T[r : r + 1], centre)[0] @ up_world >= cos_max:
        nb = _plane_neighbours(T, centre, r, up_world)
        down_r = -T[r, :3, :3].T @ up_world
        q = _sweep_q(views, r, down_r, nb, X_r, HORIZONTAL_STEP_PX, HORIZONTAL_MAX_PLANES)
        if nb and q is not None:
            out.append(_PlaneFamily("horizontal", down_r, q, nb, HORIZONTAL_MARGIN_PX))
    return out


def _sweep_roi(views: _Views, r: int, sparse: _Sparse, margin_px: int) -> np.ndarray:
    """(H, W) uint8: where view r is swept, the sparse points' hull widened by `margin_px`."""
    import cv2

    uv_r, _ = views.project(r, sparse.p_world[sparse.seen[:, r]])
    roi = np.zeros(views.shape, np.uint8)
    cv2.fillConvexPoly(roi, cv2.convexHull(np.round(uv_r).astype(np.int32)), 1)
    size = 2 * margin_px + 1
    return cv2.dilate(roi, np.ones((size, size), np.uint8))


def _sweep_family(
    views: _Views, r: int, family: _PlaneFamily, crop: tuple[int, int, int, int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(best mean NCC, its q refined by a parabola, the reference's local std) in a crop (h, w).

    Each plane carries the neighbours into the reference by its homography
    `K (R + q t n^T) K^-1`; the zero-mean NCC of NCC_WINDOW_PX windows is
    averaged over the neighbours.
    """
    import cv2

    x0, y0, cw, ch = crop
    k = NCC_WINDOW_PX
    window = np.ones((k, k), np.uint8)
    ref = np.nan_to_num(views.images[r][y0 : y0 + ch, x0 : x0 + cw])
    m_r = _box_mean(ref, k)
    v_r = np.maximum(_box_mean(ref * ref, k) - m_r * m_r, 0.0)
    T = views.T_world_camera
    K, Ki = views.K_px, np.linalg.inv(views.K_px)
    shift = np.array([[1.0, 0.0, x0], [0.0, 1.0, y0], [0.0, 0.0, 1.0]])
    rel = [T_inv(T[j]) @ T[r] for j in family.neighbours]
    src = [views.images[j] for j in family.neighbours]
    q_planes = family.q_per_m
    best = np.full((ch, cw), -np.inf, np.float32)
    best_i = np.zeros((ch, cw), np.int32)
    before = np.full((ch, cw), np.nan, np.float32)
    after = np.full((ch, cw), np.nan, np.float32)
    prev = np.full((ch, cw), np.nan, np.float32)
    for i, q in enumerate(q_planes):
        score = np.zeros((ch, cw), np.float32)
        for Tjr, img in zip(rel, src, strict=True):
            H = K @ (Tjr[:3, :3] + q * np.outer(Tjr[:3, 3], family.normal_r)) @ Ki @ shift
            wrp = cv2.warpPerspective(
                img,
                H,
                (cw, ch),
                flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=float("nan"),
            )
            outside = np.isnan(wrp)
            wrp[outside] = 0.0  # the box filter's running sums would carry a NaN along the row
            m_n = _box_mean(wrp, k)
            v_n = _box_mean(wrp * wrp, k) - m_n * m_n
            cov = _box_mean(ref * wrp, k) - m_r * m_n
            with np.errstate(invalid="ignore", divide="ignore"):
                ncc = cov / np.sqrt(v_r * v_n + 1e-6)
            ncc[cv2.dilate(outside.view(np.uint8), window) > 0] = -1.0
            score += ncc
        score /= len(rel)
        just_after = best_i == i - 1
        after[just_after] = score[just_after]
        better = score > best
        before[better] = prev[better]
        after[better] = np.nan
        best[better] = score[better]
        best_i[better] = i
        prev = score
    den = before - 2 * best + after
    with np.errstate(invalid="ignore", divide="ignore"):
        off = np.clip(np.where(den < 0, 0.5 * (before - after) / den, np.nan), -0.5, 0.5)
    return best, q_planes[best_i] + off * (q_planes[1] - q_planes[0]), np.sqrt(v_r)


def _depth_map(
    views: _Views, r: int, sparse: _Sparse, ncc_min: float, min_texture: float
) -> tuple[np.ndarray, np.ndarray] | None:
    """(depth (H, W), NCC (H, W)) of view r by plane sweeps; NaN where nothing was found.

    Every family of `_plane_families` is swept over its region; per pixel
    the plane with the best mean NCC over its family's neighbours wins.
    """
    import cv2

    if sparse.seen[:, r].sum() < 8:
        return None
    h, w = views.shape
    best = np.full((h, w), -np.inf, np.float32)
    depth = np.full((h, w), np.nan, np.float32)
    for fam in _plane_families(views, r, sparse):
        roi = _sweep_roi(views, r, sparse, fam.margin_px)
        x0, y0, cw, ch = cv2.boundingRect(roi)
        score, q, std_r = _sweep_family(views, r, fam, (x0, y0, cw, ch))
        vv, uu = np.mgrid[y0 : y0 + ch, x0 : x0 + cw]
        xy = views.xy(np.stack([uu, vv], axis=-1).astype(float))
        n_dot = xy @ fam.normal_r[:2] + fam.normal_r[2]  # normal . ray with the ray's z 1
        with np.errstate(invalid="ignore", divide="ignore"):
            z = 1.0 / (q * n_dot)
        ok = (score >= ncc_min) & np.isfinite(z) & (z > 0) & (std_r >= min_texture)
        ok &= roi[y0 : y0 + ch, x0 : x0 + cw] > 0
        win = np.zeros((h, w), bool)
        win[y0 : y0 + ch, x0 : x0 + cw] = ok & (score > best[y0 : y0 + ch, x0 : x0 + cw])
        best[win] = score[win[y0 : y0 + ch, x0 : x0 + cw]]
        depth[win] = z[win[y0 : y0 + ch, x0 : x0 + cw]]
    if not np.isfinite(depth).any():
        return None
    return depth, np.where(np.isfinite(depth), best, np.nan).astype(np.float32)


@dataclass(frozen=True)
class _Candidates:
    p_world: np.ndarray  # (N, 3)
    ref: np.ndarray  # (N,) reference view
    uv_ref_px: np.ndarray  # (N, 2) undistorted pixel in the reference view
    score: np.ndarray  # (N,) higher first when thinning


def _dense_candidates(
    views: _Views,
    sparse: _Sparse,
    step_px: int,
    ncc_min: float,
    min_texture: float,
    consistency: float,
) -> _Candidates:
    """Plane-sweep depth maps of every view, checked against each other (step 2)."""
    n_views = len(views.T_world_camera)
    maps = [_depth_map(views, r, sparse, ncc_min, min_texture) for r in range(n_views)]
    h, w = views.shape
    vv, uu = np.mgrid[0:h:step_px, 0:w:step_px]
    grid = np.column_stack([uu.ravel(), vv.ravel()]).astype(float)
    out_p, out_r, out_uv, out_s = [], [], [], []
    for r, m in enumerate(maps):
        if m is None:
            continue
        depth, score = m
        z = depth[vv.ravel(), uu.ravel()]
        ok = np.isfinite(z)
        uv = grid[ok]
        xy = views.xy(uv)
        T = views.T_world_camera[r]
        p = (np.column_stack([xy, np.ones(len(xy))]) * z[ok, None]) @ T[:3, :3].T + T[:3, 3]
        agree = np.zeros(len(p), int)
        for j, mj in enumerate(maps):
            if j == r or mj is None:
                continue
            q, zq = views.project(j, p)
            inside = views.inside(q, 0) & (zq > 0)
            qi = np.round(np.where(inside[:, None], q, 0)).astype(int)
            zj = mj[0][qi[:, 1], qi[:, 0]]
            agree += inside & (np.abs(zj - zq) <= consistency * zq)
        keep = agree >= 1
        out_p.append(p[keep])
        out_r.append(np.full(int(keep.sum()), r))
        out_uv.append(uv[keep])
        out_s.append(score[vv.ravel(), uu.ravel()][ok][keep])
    if not out_p:
        return _Candidates(np.zeros((0, 3)), np.zeros(0, int), np.zeros((0, 2)), np.zeros(0))
    return _Candidates(
        np.concatenate(out_p), np.concatenate(out_r), np.concatenate(out_uv), np.concatenate(out_s)
    )


def _sparse_candidates(views: _Views, sparse: _Sparse) -> _Candidates:
    """Each sparse track as a candidate, referred to its view nearest to head-on."""
    T = views.T_world_camera
    d = T[None, :, :3, 3] - sparse.p_world[:, None]
    dist = np.where(sparse.seen, np.linalg.norm(d, axis=2), np.inf)
    ref = np.argmin(dist, axis=1)
    uv = sparse.uv_px[np.arange(len(ref)), ref]
    return _Candidates(sparse.p_world, ref, uv, np.full(len(ref), 2.0))


def _thin(c: _Candidates, voxel_m: float) -> _Candidates:
    """One candidate per `voxel_m` cube: the best scored."""
    if len(c.ref) == 0:
        return c
    order = np.lexsort((np.arange(len(c.ref)), -c.score))
    key = np.floor(c.p_world[order] / voxel_m).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    keep = np.sort(order[first])
    return _Candidates(c.p_world[keep], c.ref[keep], c.uv_ref_px[keep], c.score[keep])


def _local_planes(
    p_world: np.ndarray, towards_m: np.ndarray, radius_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """(unit normals (N, 3), surface variation (N,)) by PCA of the neighbours within `radius_m`.

    Normals face `towards_m` (N, 3); the variation is `lambda_min /
    sum(lambda)` of the neighbours' scatter, 0 on a plane, about 0.1 across
    an edge. Points with fewer than six neighbours get the direction to
    `towards_m` and a NaN variation.
    """
    from scipy.spatial import cKDTree

    n = towards_m - p_world
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    var = np.full(len(p_world), np.nan)
    if len(p_world) < 6:
        return n, var
    tree = cKDTree(p_world)
    dist, idx = tree.query(p_world, k=min(32, len(p_world)), distance_upper_bound=radius_m)
    valid = np.isfinite(dist)
    enough = valid.sum(axis=1) >= 6
    nb = p_world[np.where(valid, idx, 0)]  # (N, k, 3)
    wts = valid[..., None].astype(float)
    mean = (nb * wts).sum(axis=1) / np.maximum(wts.sum(axis=1), 1.0)
    dev = (nb - mean[:, None]) * wts
    ev, vec = np.linalg.eigh(np.einsum("nki,nkj->nij", dev, dev))
    pca = vec[:, :, 0]
    pca *= np.sign(np.einsum("ni,ni->n", pca, n))[:, None]
    var[enough] = ev[enough, 0] / np.maximum(ev[enough].sum(axis=1), 1e-300)
    return np.where(enough[:, None], pca, n), var


def _align(
    views: _Views,
    template: np.ndarray,
    weights: np.ndarray,
    v: int,
    q_px: np.ndarray,
    max_shift_px: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(shift (n, 2) px, NCC (n,)) aligning each template (n, P) to view v at pixels (n, P, 2).

    Gauss-Newton on `sum w (I(q + shift) - a T - b)^2` over shift, gain a
    and offset b (translation Lucas-Kanade with an affine grey model).
    """
    img, gx, gy = views.images[v], views.grad_x[v], views.grad_y[v]
    n, n_px = q_px.shape[:2]
    q_px = q_px.astype(np.float32)
    shift = np.zeros((n, 2), np.float32)
    Tm = template.astype(np.float32)
    weights = np.asarray(weights, np.float32)
    A = np.empty((n, n_px, 4), np.float32)
    A[..., 3] = -1.0
    active = np.arange(n)
    for _ in range(LK_ITERATIONS):
        q = q_px[active] + shift[active, None, :]
        inten = _sample(img, q)
        a = A[: len(active)]
        a[..., 0] = _sample(gx, q)
        a[..., 1] = _sample(gy, q)
        a[..., 2] = -Tm[active]
        bad = ~np.isfinite(inten)
        w = np.where(bad, np.float32(0.0), weights)
        inten[bad] = 0.0
        aw = a * w[..., None]
        H = np.einsum("npi,npj->nij", aw, a, optimize=True).astype(float)
        g = -np.einsum("npi,np->ni", aw, inten, optimize=True).astype(float)
        H += np.eye(4) * 1e-6
        d = np.linalg.solve(H, g[..., None])[:, :2, 0]
        d = np.clip(np.nan_to_num(d), -1.0, 1.0)
        shift[active] = np.clip(shift[active] + d, -max_shift_px - 1, max_shift_px + 1)
        active = active[np.abs(d).max(axis=1) >= 2e-3]
        if len(active) == 0:
            break
    inten = _sample(img, q_px + shift[:, None, :])
    w = np.where(np.isfinite(inten), weights, 0.0)
    inten = np.nan_to_num(inten)
    sw = np.maximum(w.sum(axis=1, keepdims=True), 1e-9)
    a = inten - (w * inten).sum(axis=1, keepdims=True) / sw
    b = Tm - (w * Tm).sum(axis=1, keepdims=True) / sw
    ncc = (w * a * b).sum(axis=1) / np.sqrt(
        (w * a * a).sum(axis=1) * (w * b * b).sum(axis=1) + 1e-9
    )
    ncc = np.where(w.min(axis=1) > 0, ncc, -1.0)
    return shift, ncc


def _textured(
    views: _Views,
    c: _Candidates,
    template: np.ndarray,
    offs: np.ndarray,
    centre_texture_grey: float,
    flat_grey: float,
    flat_margin_px: int,
) -> np.ndarray:
    """(N,) bool: the candidate's own pixel is on texture, not beside a textureless region.

    A patch whose centre lies on a flat background next to a textured
    surface is aligned by the surface's texture alone, and its point lands
    on the surface's depth beside it (foreground fattening, up to the
    patch's half width: 4 cm at 4 m). So the centre's 3x3 must vary by
    `centre_texture_grey` (standard deviation), and the pixel must be more
    than `flat_margin_px` from any pixel whose 5x5 neighbourhood varies by
    less than `flat_grey` (pixel noise only).
    """
    import cv2

    centre3 = np.flatnonzero(np.max(np.abs(offs), axis=1) <= 1)
    ok = np.std(template[:, centre3], axis=1) >= centre_texture_grey
    size = 2 * flat_margin_px + 1
    for r in np.unique(c.ref):
        img = np.nan_to_num(views.images[r], nan=0.0)
        m = _box_mean(img, 5)
        flat = (np.sqrt(np.maximum(_box_mean(img * img, 5) - m * m, 0.0)) < flat_grey).astype(
            np.uint8
        )
        near = cv2.dilate(flat, np.ones((size, size), np.uint8)) > 0
        sel = np.flatnonzero(c.ref == r)
        ij = np.clip(
            np.round(c.uv_ref_px[sel]).astype(int), 0, [img.shape[1] - 1, img.shape[0] - 1]
        )
        ok[sel] &= ~near[ij[:, 1], ij[:, 0]]
    return ok


def _refine_candidates(
    views: _Views,
    c: _Candidates,
    *,
    normal_radius_m: float,
    max_incidence_deg: float,
    zncc_min: float,
    reproj_px: float,
    centre_texture_grey: float,
    flat_grey: float,
    flat_margin_px: int,
    outer: int = 2,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points (N, 3), seen (N, V), residuals (N, V) px): patches aligned, triangulated (step 3)."""
    T = views.T_world_camera
    n_views = len(T)
    n = len(c.ref)
    f_px = float(np.sqrt(views.K_px[0, 0] * views.K_px[1, 1]))
    hp = PATCH_HALF_PX
    oy, ox = np.mgrid[-hp : hp + 1, -hp : hp + 1]
    offs = np.column_stack([ox.ravel(), oy.ravel()]).astype(float)  # (P, 2)
    sigma_w = 0.6 * hp
    weights = np.exp(-np.sum(offs**2, axis=1) / (2 * sigma_w**2))[None, :]
    uv_patch = c.uv_ref_px[:, None, :] + offs[None]  # (N, P, 2)
    template = np.zeros(uv_patch.shape[:2])
    for r in np.unique(c.ref):
        m = c.ref == r
        template[m] = _sample(views.images[r], uv_patch[m])
    ok_template = np.all(np.isfinite(template), axis=1)
    ok_template &= _textured(
        views, c, template, offs, centre_texture_grey, flat_grey, flat_margin_px
    )
    template = np.nan_to_num(template)
    c_ref = T[c.ref, :3, 3]  # (N, 3)
    rays = np.concatenate([views.xy(uv_patch), np.ones((*uv_patch.shape[:2], 1))], axis=2)
    rays = np.einsum("nij,npj->npi", T[c.ref, :3, :3], rays)  # (N, P, 3) world
    p = c.p_world.copy()
    cos_max = np.cos(np.radians(max_incidence_deg))
    obs = np.zeros((n, n_views, 2))
    seen = np.zeros((n, n_views), bool)
    for _ in range(outer):
        normal, _ = _local_planes(p, c_ref, normal_radius_m)
        denom = np.einsum("ni,npi->np", normal, rays)
        lam = np.einsum("ni,ni->n", normal, p - c_ref)[:, None] / np.where(
            np.abs(denom) > 1e-6, denom, np.nan
        )
        X = c_ref[:, None, :] + lam[..., None] * rays  # (N, P, 3) on the local plane
        centre = X[:, len(offs) // 2]
        seen = np.zeros((n, n_views), bool)
        obs = np.zeros((n, n_views, 2))
        obs[np.arange(n), c.ref] = views.xy(c.uv_ref_px)
        seen[np.arange(n), c.ref] = ok_template
        for v in range(n_views):
            to_cam = T[v, :3, 3] - centre
            facing = np.einsum("ni,ni->n", normal, to_cam) > cos_max * np.linalg.norm(
                to_cam, axis=1
            )
            q0, z0 = views.project(v, centre)
            cand = (c.ref != v) & ok_template & facing & (z0 > 0) & views.inside(q0, hp + 2)
            cand &= np.all(np.isfinite(X), axis=(1, 2))
            idx = np.flatnonzero(cand)
            if len(idx) == 0:
                continue
            q, _ = views.project(v, X[idx])
            shift, ncc = _align(views, template[idx], weights, v, q, 3.0)
            good = (ncc >= zncc_min) & (np.linalg.norm(shift, axis=1) <= 3.0)
            uv = q0[idx] + shift
            good &= views.inside(uv, hp)
            obs[idx[good], v] = views.xy(uv[good])
            seen[idx[good], v] = True
        many = seen.sum(axis=1) >= 2
        p[many] = refine(T, obs[many], seen[many], p[many])
        # drop views that disagree, then solve again
        err = reprojection_error(T, np.swapaxes(obs, 0, 1), p).T * f_px
        seen &= np.where(np.isfinite(err), err <= reproj_px, False)
        many = seen.sum(axis=1) >= 2
        p[many] = refine(T, obs[many], seen[many], p[many])
    err = reprojection_error(T, np.swapaxes(obs, 0, 1), p).T * f_px
    return p, seen, np.where(seen, err, np.nan)


def _select(
    views: _Views,
    p: np.ndarray,
    seen: np.ndarray,
    err_px: np.ndarray,
    ref: np.ndarray,
    uv_ref_px: np.ndarray,
    *,
    cov_camera: np.ndarray | None,
    sigma_px: float | None,
    min_views: int,
    min_angle_deg: float,
    max_sigma_m: float,
    planarity_radius_m: float,
    max_variation: float,
) -> Cloud:
    """The points that pass the final checks (step 3's last sentence), as a `Cloud`."""
    T = views.T_world_camera
    n_seen = seen.sum(axis=1)
    keep = (n_seen >= max(min_views, 2)) & (_ray_angle_deg(T, p, seen) >= min_angle_deg)
    if not keep.any():
        return Cloud.empty()
    f_px = float(np.sqrt(views.K_px[0, 0] * views.K_px[1, 1]))
    if sigma_px is None:  # the residuals' RMS with the degrees of freedom of the fits
        dof = 2 * n_seen[keep].sum() - 3 * keep.sum()
        sigma_px = float(np.sqrt(np.sum(err_px[keep][seen[keep]] ** 2) / max(dof, 1)))
    idx = np.flatnonzero(keep)
    cov = point_covariance(T, p[idx], seen[idx], sigma_px / f_px, cov_camera)
    sigma = np.sqrt(np.linalg.eigvalsh(cov)[:, -1])
    good = sigma <= max_sigma_m
    idx, sigma = idx[good], sigma[good]
    _, variation = _local_planes(p[idx], T[ref[idx], :3, 3], planarity_radius_m)
    good = ~(variation > max_variation)  # NaN (too few neighbours) has nothing to test
    idx, sigma = idx[good], sigma[good]
    if len(idx) == 0:
        return Cloud.empty()
    grey = np.array(
        [
            views.images[r][round(uv[1]), round(uv[0])]
            for r, uv in zip(ref[idx], uv_ref_px[idx], strict=True)
        ]
    )
    with np.errstate(invalid="ignore"):
        rms = np.sqrt(np.nanmean(np.where(seen[idx], err_px[idx], np.nan) ** 2, axis=1))
    return Cloud(
        p[idx],
        np.clip(np.rint(np.nan_to_num(grey)), 0, 255).astype(np.uint8),
        n_seen[idx],
        sigma,
        rms,
    )


def reconstruct(
    images: Sequence[np.ndarray],
    T_world_camera: np.ndarray,
    camera: Pinhole,
    *,
    cov_camera: np.ndarray | None = None,
    dense: bool = True,
    n_features: int = 4000,
    ratio: float = 0.75,
    epipolar_px: float = 1.5,
    sparse_reproj_px: float = 1.5,
    reproj_px: float = 1.0,
    min_angle_deg: float = 5.0,
    min_views: int = 3,
    dense_step_px: int = 2,
    ncc_min: float = 0.6,
    min_texture_grey: float = 3.0,
    consistency: float = 0.01,
    voxel_m: float = 0.015,
    max_incidence_deg: float = 80.0,
    zncc_min: float = 0.8,
    centre_texture_grey: float = 3.0,
    flat_grey: float = 2.0,
    flat_margin_px: int = 2,
    planarity_radius_m: float = 0.03,
    max_variation: float = 0.005,
    sigma_px: float | None = None,
    max_sigma_m: float = 0.004,
) -> Cloud:
    """The point cloud of the scene seen in `images` from tracked poses (V, 4, 4).

    `cov_camera` (V, 6, 6): each pose's covariance (right perturbation
    `[rot rad, trans m]` in the camera frame), added to the predicted
    uncertainty. `dense=False` stops after step 1 (the SIFT tracks,
    `sparse_reproj_px`): a few hundred points, in a second. `sigma_px`:
    the matching noise; None estimates it from the residuals. The module
    docstring says what the other options do.
    """
    T = np.asarray(T_world_camera, float)
    views = _undistorted_views(images, T, camera)
    sparse = _sparse(
        views, n_features, ratio, epipolar_px, sparse_reproj_px, min_angle_deg, min_views
    )
    if len(sparse.p_world) == 0:
        return Cloud.empty()
    cands = _sparse_candidates(views, sparse)
    if dense:
        d = _dense_candidates(views, sparse, dense_step_px, ncc_min, min_texture_grey, consistency)
        cands = _thin(
            _Candidates(
                np.concatenate([cands.p_world, d.p_world]),
                np.concatenate([cands.ref, d.ref]),
                np.concatenate([cands.uv_ref_px, d.uv_ref_px]),
                np.concatenate([cands.score, d.score]),
            ),
            voxel_m,
        )
        p, seen, err = _refine_candidates(
            views,
            cands,
            normal_radius_m=4 * voxel_m,
            max_incidence_deg=max_incidence_deg,
            zncc_min=zncc_min,
            reproj_px=reproj_px,
            centre_texture_grey=centre_texture_grey,
            flat_grey=flat_grey,
            flat_margin_px=flat_margin_px,
        )
    else:
        p, seen = sparse.p_world, sparse.seen
        xy = np.swapaxes(np.nan_to_num(views.xy(sparse.uv_px)), 0, 1)
        err = reprojection_error(T, xy, p).T * np.sqrt(views.K_px[0, 0] * views.K_px[1, 1])
    return _select(
        views,
        p,
        seen,
        err,
        cands.ref,
        cands.uv_ref_px,
        cov_camera=cov_camera,
        sigma_px=sigma_px,
        min_views=min_views,
        min_angle_deg=min_angle_deg,
        max_sigma_m=max_sigma_m,
        planarity_radius_m=planarity_radius_m,
        max_variation=max_variation,
    )


def write_ply(path: str | Path, cloud: Cloud) -> None:
    """ASCII PLY: x y z (m, world frame) and a grey colour as red = green = blue."""
    lines = [
        "ply",
        "format ascii 1.0",
        "comment hybridd reconstruction, world frame, metres",
        f"element vertex {len(cloud.points_m)}",
        "property float x",
        "property float y",
        "property float z",
        "property uchar red",
        "property uchar green",
        "property uchar blue",
        "end_header",
    ]
    lines += [
        f"{p[0]:.5f} {p[1]:.5f} {p[2]:.5f} {g} {g} {g}"
        for p, g in zip(cloud.points_m, cloud.grey, strict=True)
    ]
    Path(path).write_text("\n".join(lines) + "\n", encoding="ascii")
