"""A picture of a point cloud: top and side views, optionally beside the true box.

For looking at a reconstruction: orthographic panels side by side, points
drawn in their grey level on a dark blue background (so the texture
shows). Without a box the panels look along the world's axes (x-y from
above, x-z and y-z from the side). With the true box they look along the
box's own axes, so that its faces are seen head-on (top; the -y and +y
faces; the -x and +x faces), its edges drawn in green, and a fourth panel
shows the top view again with every point coloured by its distance to the
nearest true surface, the box's or the floor's (green 0, yellow 2 mm, red
5 mm and more), and the RMS.
OpenCV draws.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hybridd.camera.reconstruct import Cloud
from hybridd.camera.scene import Box, box_surface_distance_m, floor_distance_m

PANEL_PX = 360
EDGE_BGR = (80, 220, 80)
BACKGROUND_BGR = (60, 25, 15)


def _box_corners(box: Box) -> np.ndarray:
    sx, sy, sz = box.size_m
    return np.array(
        [[x, y, z] for x in (-sx / 2, sx / 2) for y in (-sy / 2, sy / 2) for z in (0, sz)]
    )


def _box_edges(box: Box) -> np.ndarray:
    """The 12 edges (12, 2, 3) in the box frame."""
    c = _box_corners(box)
    edges = [(i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1]
    return np.array([[c[i], c[j]] for i, j in edges])


def _distance_bgr(d_m: np.ndarray) -> np.ndarray:
    """Colours (N, 3) BGR: green at 0, yellow at 2 mm, red from 5 mm."""
    t = np.clip(np.asarray(d_m) / 0.005, 0.0, 1.0)
    red = np.clip(t / 0.4, 0.0, 1.0) * 255
    green = np.clip((1.0 - t) / 0.6, 0.0, 1.0) * 255
    return np.column_stack([np.zeros_like(t), green, red]).astype(int)


def cloud_picture(cloud: Cloud, box: Box | None = None, margin_m: float = 0.2) -> np.ndarray:
    """The picture (360, 3 x 360, 3) uint8 BGR, or (360, 4 x 360, 3) with the true box."""
    import cv2

    pts = np.asarray(cloud.points_m, float).reshape(-1, 3)
    colours = [(int(max(g, 60)),) * 3 for g in cloud.grey]
    if box is None:
        local, edges, frame = pts, np.zeros((0, 2, 3)), "world"
    else:  # the box's frame: its faces seen head-on
        T = np.linalg.inv(box.T_world_box)
        local, edges, frame = pts @ T[:3, :3].T + T[:3, 3], _box_edges(box), "box"
    ref = (
        np.concatenate([local, edges.reshape(-1, 3)])
        if len(local) + len(edges)
        else np.zeros((1, 3))
    )
    lo, hi = ref.min(axis=0) - margin_m, ref.max(axis=0) + margin_m
    panels = [
        (0, 1, f"top x-y ({frame})"),
        (0, 2, f"side x-z ({frame})"),
        (1, 2, f"side y-z ({frame})"),
    ]
    if box is not None:
        panels.append((0, 1, "distance to box or floor"))
        d_m = np.minimum(box_surface_distance_m(box, pts)[0], floor_distance_m(pts))
    out = []
    for k, (a, b, name) in enumerate(panels):
        span = max(hi[a] - lo[a], hi[b] - lo[b])
        scale = (PANEL_PX - 20) / span

        def px(p: np.ndarray, a=a, b=b, scale=scale) -> np.ndarray:
            return np.column_stack(
                [10 + (p[:, a] - lo[a]) * scale, PANEL_PX - 10 - (p[:, b] - lo[b]) * scale]
            ).astype(int)

        img = np.zeros((PANEL_PX, PANEL_PX, 3), np.uint8)
        img[:] = BACKGROUND_BGR
        cols = colours if k < 3 else [tuple(map(int, c)) for c in _distance_bgr(d_m)]
        order = np.arange(len(local)) if k < 3 else np.argsort(d_m)  # worst drawn last
        uv = px(local)
        for i in order:
            cv2.circle(img, (int(uv[i, 0]), int(uv[i, 1])), 1, cols[i], -1)
        for e in edges:
            p0, p1 = px(e)
            cv2.line(img, (int(p0[0]), int(p0[1])), (int(p1[0]), int(p1[1])), EDGE_BGR, 1)
        cv2.putText(img, name, (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (200, 200, 200), 1)
        if k == 3:
            rms = float(np.sqrt(np.mean(d_m**2))) * 1000 if len(d_m) else float("nan")
            cv2.putText(
                img,
                f"RMS {rms:.2f} mm, {len(d_m)} points",
                (8, 38),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.45,
                (200, 200, 200),
                1,
            )
            for j, (label, d) in enumerate((("0", 0.0), ("2 mm", 0.002), (">=5 mm", 0.005))):
                c = tuple(map(int, _distance_bgr(np.array([d]))[0]))
                cv2.circle(img, (14, PANEL_PX - 50 + 16 * j), 4, c, -1)
                cv2.putText(
                    img,
                    label,
                    (24, PANEL_PX - 46 + 16 * j),
                    cv2.FONT_HERSHEY_SIMPLEX,
                    0.4,
                    (200, 200, 200),
                    1,
                )
        out.append(img)
    return np.hstack(out)


def write_picture(path: str | Path, cloud: Cloud, box: Box | None = None) -> None:
    """Save `cloud_picture` as a PNG."""
    import cv2

    if not cv2.imwrite(str(path), cloud_picture(cloud, box)):
        raise OSError(f"cannot write {path}")
