"""How much of the box's visible surface a reconstruction covers (issue 6 item 3, "faces covered").

The figure is the completeness of the ETH3D and DTU benchmarks, on the
true surface of the rendered box:

- every face is sampled on a grid (`spacing_m`, 1 cm: finer than the
  tolerances, so the fraction does not depend on it);
- a sample is *visible* when at least `min_views` (2) cameras see it:
  in front of the camera, inside its image, and the face turned towards it
  with an incidence (angle between the face normal and the ray to the
  camera) of at most `max_incidence_deg` (75). Nothing else in the scene
  stands up and the box is convex, so a face turned towards a camera is not
  hidden from it. The incidence limit keeps out faces seen edge-on: at 75
  degrees a face is foreshortened four times, beyond that (the box's top
  from cameras a few tens of centimetres above it, at 80-89 degrees) it is
  a sliver a few pixels high that no stereo method is expected to recover;
  two views because a point needs two rays;
- a visible sample is *covered* when a reconstructed point lies within the
  tolerance of it; coverage is the covered fraction of the visible samples.

`COVERED_TOLERANCE_M` (2 cm) is the tolerance that "covered" means. At
3-5 m a pixel of the 640x480 test camera spans 6-10 mm, so 2 cm is two to
three pixels' footprint: a surface counts as covered where the cloud has a
point at most a couple of pixels away, i.e. it leaves no hole wider than
about 4 cm (five pixels). It is ten times the 2 mm accuracy goal, so a
point that covers a sample is also near the surface, not a stray one that
happens to lie nearby. 5 cm, the figure also reported, is the lenient
one (ETH3D's middle tolerance): holes of up to 10 cm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hybridd.camera.pinhole import Pinhole
from hybridd.camera.scene import Box

COVERED_TOLERANCE_M = 0.02
TOLERANCES_M = (0.02, 0.05)
FACE_NAMES = ("-x", "+x", "-y", "+y", "-z", "+z")


def face_samples(box: Box, spacing_m: float = 0.01) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points (N, 3), outward normals (N, 3), face index (N,)): a grid on every face, world frame.

    Faces numbered as `Box.textures`: -x, +x, -y, +y, -z (bottom), +z (top);
    samples at the centres of `spacing_m` cells.
    """
    size = np.asarray(box.size_m, float)
    lo = np.array([-size[0] / 2, -size[1] / 2, 0.0])
    pts, nrm, face = [], [], []
    for axis in range(3):
        a, b = (k for k in range(3) if k != axis)
        na = max(1, round(size[a] / spacing_m))
        nb = max(1, round(size[b] / spacing_m))
        ga, gb = np.meshgrid((np.arange(na) + 0.5) / na, (np.arange(nb) + 0.5) / nb)
        for side in (0, 1):
            q = np.zeros((ga.size, 3))
            q[:, a] = lo[a] + ga.ravel() * size[a]
            q[:, b] = lo[b] + gb.ravel() * size[b]
            q[:, axis] = lo[axis] + side * size[axis]
            n = np.zeros(3)
            n[axis] = 1.0 if side else -1.0
            pts.append(q)
            nrm.append(np.broadcast_to(n, q.shape))
            face.append(np.full(len(q), 2 * axis + side))
    T = box.T_world_box
    p = np.concatenate(pts) @ T[:3, :3].T + T[:3, 3]
    return p, np.concatenate(nrm) @ T[:3, :3].T, np.concatenate(face)


def visible_views(
    p_world_m: np.ndarray,
    normal_world: np.ndarray,
    T_world_camera: np.ndarray,
    camera: Pinhole,
    max_incidence_deg: float = 75.0,
) -> np.ndarray:
    """(N, V) bool: which cameras see each surface sample (module docstring's rule)."""
    out = np.zeros((len(p_world_m), len(T_world_camera)), bool)
    cos_max = np.cos(np.radians(max_incidence_deg))
    for v, T in enumerate(np.asarray(T_world_camera, float)):
        ray = T[:3, 3] - p_world_m
        dist = np.linalg.norm(ray, axis=1)
        facing = np.einsum("ij,ij->i", normal_world, ray) >= cos_max * dist
        z = (p_world_m - T[:3, 3]) @ T[:3, 2]
        uv = camera.project(p_world_m, T)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] <= camera.width_px - 1)
        inside &= (uv[:, 1] >= 0) & (uv[:, 1] <= camera.height_px - 1)
        out[:, v] = facing & (z > 0) & inside
    return out


@dataclass(frozen=True)
class Coverage:
    """Covered fractions of the visible samples, overall and per face, at each tolerance."""

    tolerances_m: tuple[float, ...]
    fraction: np.ndarray  # (T,)
    fraction_by_face: np.ndarray  # (T, 6), NaN for a face with no visible sample
    visible_by_face: np.ndarray  # (6,) visible samples per face
    spacing_m: float

    def at(self, tolerance_m: float = COVERED_TOLERANCE_M) -> float:
        """The covered fraction at one of the tolerances."""
        i = int(np.argmin(np.abs(np.asarray(self.tolerances_m) - tolerance_m)))
        return float(self.fraction[i])


def coverage(
    box: Box,
    points_m: np.ndarray,
    T_world_camera: np.ndarray,
    camera: Pinhole,
    *,
    tolerances_m: tuple[float, ...] = TOLERANCES_M,
    spacing_m: float = 0.01,
    min_views: int = 2,
    max_incidence_deg: float = 75.0,
) -> Coverage:
    """How much of the box's surface that the cameras see has a reconstructed point near it."""
    from scipy.spatial import cKDTree

    p, n, face = face_samples(box, spacing_m)
    vis = visible_views(p, n, T_world_camera, camera, max_incidence_deg).sum(axis=1) >= min_views
    p, face = p[vis], face[vis]
    visible_by_face = np.bincount(face, minlength=6)
    if len(points_m):
        dist, _ = cKDTree(np.asarray(points_m, float)).query(p)
    else:
        dist = np.full(len(p), np.inf)
    frac = np.zeros(len(tolerances_m))
    by_face = np.full((len(tolerances_m), 6), np.nan)
    for i, tol in enumerate(tolerances_m):
        hit = dist <= tol
        frac[i] = hit.mean() if len(p) else np.nan
        covered = np.bincount(face[hit], minlength=6)
        with np.errstate(invalid="ignore", divide="ignore"):
            by_face[i] = np.where(visible_by_face > 0, covered / visible_by_face, np.nan)
    return Coverage(tuple(tolerances_m), frac, by_face, visible_by_face, spacing_m)
