"""A picture of a point cloud: top (x-y) and side (x-z, y-z) views, optionally with the true box.

For looking at a reconstruction: three orthographic panels side by side,
points drawn in their grey level on a dark blue background (so the
texture shows), the true box's edges (if given) in green. OpenCV draws.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hybridd.camera.reconstruct import Cloud
from hybridd.camera.scene import Box

PANEL_PX = 360


def _box_edges_world(box: Box) -> np.ndarray:
    sx, sy, sz = box.size_m
    c = np.array([[x, y, z] for x in (-sx / 2, sx / 2) for y in (-sy / 2, sy / 2) for z in (0, sz)])
    w = c @ box.T_world_box[:3, :3].T + box.T_world_box[:3, 3]
    edges = [(i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1]
    return np.array([[w[i], w[j]] for i, j in edges])


def cloud_picture(cloud: Cloud, box: Box | None = None, margin_m: float = 0.2) -> np.ndarray:
    """The picture (H, 3W, 3) uint8 BGR: panels x-y (top), x-z and y-z."""
    import cv2

    pts = cloud.points_m
    ref = pts if box is None else np.concatenate([pts, _box_edges_world(box).reshape(-1, 3)])
    if len(ref) == 0:
        ref = np.zeros((1, 3))
    lo, hi = ref.min(axis=0) - margin_m, ref.max(axis=0) + margin_m
    panels = []
    for a, b, name in ((0, 1, "top x-y"), (0, 2, "side x-z"), (1, 2, "side y-z")):
        span = max(hi[a] - lo[a], hi[b] - lo[b])
        scale = (PANEL_PX - 20) / span

        def px(p: np.ndarray, a=a, b=b, scale=scale) -> np.ndarray:
            return np.column_stack(
                [10 + (p[:, a] - lo[a]) * scale, PANEL_PX - 10 - (p[:, b] - lo[b]) * scale]
            )

        img = np.zeros((PANEL_PX, PANEL_PX, 3), np.uint8)
        img[:] = (60, 25, 15)
        for (u, v), g in zip(px(pts).astype(int), cloud.grey, strict=True):
            g = int(max(g, 60))
            cv2.circle(img, (int(u), int(v)), 1, (g, g, g), -1)
        if box is not None:
            for e in _box_edges_world(box):
                p0, p1 = px(e).astype(int)
                cv2.line(img, tuple(map(int, p0)), tuple(map(int, p1)), (80, 220, 80), 1)
        cv2.putText(img, name, (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (200, 200, 200), 1)
        panels.append(img)
    return np.hstack(panels)


def write_picture(path: str | Path, cloud: Cloud, box: Box | None = None) -> None:
    """Save `cloud_picture` as a PNG."""
    import cv2

    if not cv2.imwrite(str(path), cloud_picture(cloud, box)):
        raise OSError(f"cannot write {path}")
