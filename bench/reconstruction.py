"""Reconstruction accuracy and coverage on rendered views of the box, with the tracker's noise.

Per seed, the scene of tests/test_camera_reconstruct.py: the textured 1.2 x
0.8 x 1.0 m box (`Box.textured()`), `--views` cameras (7) on an arc of 110
degrees around its -x and -y faces, 3-5 m away and 0.6-1.2 m above its
middle, aimed within 10 cm of its centre; 640x480 (`Pinhole.default()`),
rendered with 2x2 supersampling and 1 grey level of noise; the camera poses
as the tracker gives them (`tracked_fixture`: the laser's noise on the
fixture's three PTs, averaged over a still second, through the true
`T_fixture_camera`), with their covariance. Then `reconstruct` and, against
the true scene: each point's distance to the nearest true surface, the
box's faces or the floor z = 0 that the chessboard lies on (RMS, median,
95th percentile, mm; every point counts, nothing is cropped; "box mm" the
RMS of the points nearer the box than the floor), the coverage of the
box's visible faces at 2 and 5 cm (`hybridd.camera.coverage`; 2 cm is the
figure "covered" means), the top's alone at 2 cm ("-" where no two
cameras see it within 75 degrees, as from the default views) and the
time. Prints a row per seed, the medians,
and a last line with the verdict against the issue's goals (2 mm RMS, 80 %
coverage). `--true-poses` also reconstructs from the noise-free poses, to
show the tracker's share. Writes the picture of the first seed's cloud
beside the true box to `--png`. Fixed seeds.

Usage: python bench/reconstruction.py [--seeds 3] [--views 7] [--png PATH] [--true-poses]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from hybridd.camera.coverage import COVERED_TOLERANCE_M, coverage
from hybridd.camera.picture import write_picture
from hybridd.camera.pinhole import Pinhole
from hybridd.camera.reconstruct import Cloud, reconstruct
from hybridd.camera.render import render
from hybridd.camera.scene import Box, Scene, box_surface_distance_m, floor_distance_m
from hybridd.camera.synthetic import default_T_fixture_camera, look_at, tracked_fixture
from hybridd.geometry.se3 import T_inv, adjoint

GOAL_RMS_MM = 2.0
GOAL_COVERAGE = 0.80


def box_views(seed: int, n_views: int, camera: Pinhole, box: Box, around: bool = False):
    """(images, true T_world_camera, tracked T_world_camera, camera-frame covariances).

    By default the views span 110 degrees around two sides of the box, from
    a worker's eye height (0.6-1.2 m above the box's middle); `around`: all
    the way round, half of them raised (a camera held up, 1.5-2.0 m above
    the middle) so that the top is seen too.
    """
    rng = np.random.default_rng(seed)
    scene = Scene(box=box)
    centre = box.T_world_box[:3, 3] + [0.0, 0.0, 0.5]
    T_true = []
    for k in range(n_views):
        if around:
            az = 2 * np.pi * k / n_views
            up = rng.uniform(1.5, 2.0) if k % 2 else rng.uniform(0.6, 1.2)
        else:
            az = np.radians(165.0 + 110.0 * k / (n_views - 1))
            up = rng.uniform(0.6, 1.2)
        r = rng.uniform(3.0, 5.0)
        eye = centre + [r * np.cos(az), r * np.sin(az), up]
        aim = centre + rng.uniform(-0.1, 0.1, 3)
        T_true.append(look_at(eye, aim, rng.uniform(-0.1, 0.1)))
    T_true = np.stack(T_true)
    rays = camera.pixel_rays(2)
    images = [render(scene, camera, T, supersample=2, rng=rng, rays_camera=rays) for T in T_true]
    X = default_T_fixture_camera()
    T_world_fixture, cov_fixture = tracked_fixture(T_true @ T_inv(X), rng)
    Ad = adjoint(T_inv(X))
    cov_camera = np.einsum("ij,njk,lk->nil", Ad, cov_fixture, Ad)
    return images, T_true, T_world_fixture @ X, cov_camera


def _pct(x: float) -> str:
    """A fraction as a 7-wide percentage, '-' for NaN."""
    return f"{x * 100:6.1f}%" if np.isfinite(x) else f"{'-':>7}"


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2))) if len(x) else np.nan


def figures(cloud: Cloud, box: Box, T_true: np.ndarray, camera: Pinhole) -> dict[str, float]:
    """Distances to the true scene's surfaces (mm) and the coverage fractions of the box.

    A point of the floor or the chessboard is measured against the floor, not
    against the box it does not belong to.
    """
    box_mm = box_surface_distance_m(box, cloud.points_m)[0] * 1000
    floor_mm = floor_distance_m(cloud.points_m) * 1000
    d_mm = np.minimum(box_mm, floor_mm)
    cov = coverage(box, cloud.points_m, T_true, camera)
    return {
        "points": len(d_mm),
        "rms": _rms(d_mm),
        "rms_box": _rms(box_mm[box_mm <= floor_mm]),
        "median": float(np.median(d_mm)) if len(d_mm) else np.nan,
        "p95": float(np.percentile(d_mm, 95)) if len(d_mm) else np.nan,
        "cov2": cov.at(0.02),
        "cov5": cov.at(0.05),
        # the top alone (NaN when no two cameras see it within 75 degrees)
        "cov2_top": float(cov.fraction_by_face[cov.tolerances_m.index(COVERED_TOLERANCE_M), 5]),
        # informative: every face turned towards two cameras counts, edge-on ones too
        "cov2_any": coverage(box, cloud.points_m, T_true, camera, max_incidence_deg=89.9).at(0.02),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--views", type=int, default=7)
    ap.add_argument("--png", default="/tmp/hybridd-reconstruction.png")
    ap.add_argument("--true-poses", action="store_true", help="also from noise-free poses")
    ap.add_argument(
        "--around", action="store_true", help="views all round the box, half of them raised"
    )
    a = ap.parse_args()
    camera = Pinhole.default()
    box = Box.textured()
    header = f"{'seed':>4} {'points':>6} {'RMS mm':>7} {'box mm':>7} {'med mm':>7} {'p95 mm':>7}"
    header += f" {'cov 2cm':>7} {'cov 5cm':>7} {'top 2cm':>7} {'time s':>6}"
    if a.true_poses:
        header += f" {'RMS true poses':>14}"
    print(header)
    rows = []
    for seed in range(a.seeds):
        images, T_true, T_tracked, cov_camera = box_views(seed, a.views, camera, box, a.around)
        t0 = time.perf_counter()
        cloud = reconstruct(images, T_tracked, camera, cov_camera=cov_camera)
        dt = time.perf_counter() - t0
        f = figures(cloud, box, T_true, camera)
        line = (
            f"{seed:4d} {f['points']:6d} {f['rms']:7.2f} {f['rms_box']:7.2f}"
            f" {f['median']:7.2f} {f['p95']:7.2f}"
            f" {_pct(f['cov2'])} {_pct(f['cov5'])} {_pct(f['cov2_top'])} {dt:6.1f}"
        )
        row = [f["rms"], f["median"], f["p95"], f["cov2"], f["cov5"], dt, f["cov2_any"]]
        row += [f["rms_box"], f["cov2_top"]]
        if a.true_poses:
            ideal = figures(reconstruct(images, T_true, camera), box, T_true, camera)
            line += f" {ideal['rms']:14.2f}"
            row.append(ideal["rms"])
        else:
            row.append(np.nan)
        print(line, flush=True)
        rows.append(row)
        if seed == 0:
            write_picture(a.png, cloud, box)
    m = np.median(np.array(rows), axis=0)
    line = f"{'med':>4} {'':>6} {m[0]:7.2f} {m[7]:7.2f} {m[1]:7.2f} {m[2]:7.2f}"
    line += f" {_pct(m[3])} {_pct(m[4])} {_pct(m[8])} {m[5]:6.1f}"
    print(line + (f" {m[9]:14.2f}" if a.true_poses else ""))
    print(
        f"(informative: counting every face turned towards two cameras, also those seen "
        f"edge-on at 75-90 degrees of incidence, coverage at 2 cm is {m[6] * 100:.0f} %)"
    )
    print(f"picture of seed 0: {a.png}")
    ok = m[0] <= GOAL_RMS_MM and m[3] >= GOAL_COVERAGE
    worst = max(r[0] for r in rows)
    print(
        f"reconstruction: RMS {m[0]:.2f} mm to the true surfaces (box or floor), median over "
        f"{a.seeds} seeds (worst {worst:.2f}; "
        f"goal {GOAL_RMS_MM:g}), coverage {m[3] * 100:.0f} % at "
        f"{COVERED_TOLERANCE_M * 100:.0f} cm (goal {GOAL_COVERAGE * 100:.0f}): "
        + ("PASS" if ok else "FAIL")
    )


if __name__ == "__main__":
    main()
