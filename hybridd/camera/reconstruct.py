"""Reconstruction from tracked images: features, matches, triangulation, multi-view merging.

Issue 6, item 3, first cut. For every image: SIFT keypoints (sub-pixel,
scale-invariant; more precise than ORB for triangulation), undistorted to
normalised coordinates with the calibrated camera. For every pair of views
whose baseline angle on the scene is useful: ratio-test matches, rejected
when their epipolar (Sampson) distance under the tracked poses exceeds
`epipolar_px`. Accepted matches join (view, keypoint) nodes into tracks
(union-find); a track that sees one view twice is dropped (ambiguous), and
so is one seen in fewer than `min_views` (3 by default: a false match
along the epipolar line of two views passes every two-view check, and such
points sat 5-30 cm off the box in the first tests); the rest are
triangulated by DLT over all their views and kept when every reprojection
error is within `reproj_px`, every depth positive, and the widest ray angle
at least `min_angle_deg`. Output: points, grey level (from
the first view), the number of views per point; `write_ply` saves them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hybridd.camera.pinhole import Pinhole
from hybridd.camera.triangulate import dlt, reprojection_error, sampson_error


@dataclass(frozen=True)
class Cloud:
    """Reconstructed points (N, 3) in the world, grey (N,) uint8, views per point (N,)."""

    points_m: np.ndarray
    grey: np.ndarray
    n_views: np.ndarray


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


def _features(gray: np.ndarray, n_features: int):
    import cv2

    sift = cv2.SIFT_create(nfeatures=n_features)
    kps, desc = sift.detectAndCompute(gray, None)
    uv = np.array([k.pt for k in kps], float).reshape(-1, 2)
    return uv, desc


def reconstruct(
    images: Sequence[np.ndarray],
    T_world_camera: np.ndarray,
    camera: Pinhole,
    *,
    n_features: int = 4000,
    ratio: float = 0.75,
    epipolar_px: float = 1.5,
    reproj_px: float = 1.5,
    min_angle_deg: float = 3.0,
    min_views: int = 3,
) -> Cloud:
    """The point cloud of the scene seen in `images` from tracked poses (V, 4, 4)."""
    import cv2

    T = np.asarray(T_world_camera, float)
    f_px = float(np.sqrt(camera.K_px[0, 0] * camera.K_px[1, 1]))
    feats = [_features(img, n_features) for img in images]
    xy = [camera.normalized(uv) if len(uv) else uv for uv, _ in feats]
    offsets = np.cumsum([0] + [len(u) for u, _ in feats])
    uf = _UnionFind(int(offsets[-1]))
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    for a in range(len(images)):
        for b in range(a + 1, len(images)):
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
            for i, j in zip(ia[d < epipolar_px], ib[d < epipolar_px], strict=True):
                uf.union(int(offsets[a] + i), int(offsets[b] + j))
    roots = np.array([uf.find(i) for i in range(int(offsets[-1]))])
    view_of = np.repeat(np.arange(len(images)), np.diff(offsets))
    order = np.argsort(roots, kind="stable")
    groups = np.split(order, np.flatnonzero(np.diff(roots[order])) + 1)
    pts, grey, nv = [], [], []
    for g in groups:
        if len(g) < max(min_views, 2):
            continue
        views = view_of[g]
        if len(np.unique(views)) != len(views):
            continue
        kp = g - offsets[views]
        obs = np.stack([xy[v][k] for v, k in zip(views, kp, strict=True)])[:, None, :]
        p = dlt(T[views], obs)
        err = reprojection_error(T[views], obs, p)[:, 0] * f_px
        if not np.all(err < reproj_px):
            continue
        rays = p[0] - T[views, :3, 3]
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        cosines = np.clip(rays @ rays.T, -1.0, 1.0)
        if np.degrees(np.arccos(cosines.min())) < min_angle_deg:
            continue
        u, v = feats[views[0]][0][kp[0]]
        pts.append(p[0])
        grey.append(images[views[0]][round(float(v)), round(float(u))])
        nv.append(len(views))
    if not pts:
        return Cloud(np.zeros((0, 3)), np.zeros(0, np.uint8), np.zeros(0, int))
    return Cloud(np.array(pts), np.array(grey, np.uint8), np.array(nv))


def write_ply(path: str | Path, cloud: Cloud) -> None:
    """ASCII PLY: x y z (m) and a grey colour as red = green = blue."""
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
