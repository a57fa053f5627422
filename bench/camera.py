"""Camera calibration accuracy on rendered sequences: intrinsics and T_fixture_camera.

Per seed, a rendered camera-calibration session (`hybridd.camera.synthetic`:
N stations 0.55-0.9 m around a 9x6 chessboard on the floor, 640x480, 3x3
supersampling, 1 grey level of pixel noise) with the laser's noise on the
fixture poses, averaged over one still second (45 fixes) or a single fix
(`--fixes 1`); then the full pipeline (`hybridd.camera.pipeline`). Prints per
seed and the median / maximum: the largest relative error of fx, fy, cx, cy
(%), and the rotation (deg) and translation (mm) error of T_fixture_camera.
Fixed seeds.

Usage: python bench/camera.py [--seeds 8] [--images 20] [--fixes 45]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from hybridd.camera.pipeline import calibrate_camera
from hybridd.camera.synthetic import calibration_sequence
from hybridd.geometry.metrics import pose_error


def one(seed: int, images: int, fixes: int) -> tuple[float, float, float, float]:
    seq = calibration_sequence(images, seed, fixes_per_image=fixes)
    r = calibrate_camera(
        list(zip(seq.names, seq.images, strict=True)),
        seq.T_world_fixture,
        seq.t_ns,
        seq.scene.board,
        fixture_noise=seq.cov_fixture,
    )
    K, K0 = r.camera.K_px, seq.camera.K_px
    k = [(0, 0), (1, 1), (0, 2), (1, 2)]
    k_pct = max(abs(K[i] / K0[i] - 1) for i in k) * 100
    rot, trans = pose_error(r.T_fixture_camera, seq.T_fixture_camera)
    return k_pct, float(rot), float(trans), r.intrinsics.rms_px


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--images", type=int, default=20)
    ap.add_argument("--fixes", type=int, default=45)
    a = ap.parse_args()
    t0 = time.perf_counter()
    rows = []
    print(f"{'seed':>4} {'K err %':>8} {'X rot deg':>10} {'X trans mm':>10} {'reproj px':>9}")
    for seed in range(a.seeds):
        row = one(seed, a.images, a.fixes)
        rows.append(row)
        print(f"{seed:4d} {row[0]:8.3f} {row[1]:10.4f} {row[2]:10.3f} {row[3]:9.3f}")
    arr = np.array(rows)
    for name, f in (("median", np.median), ("max", np.max)):
        v = f(arr, axis=0)
        print(f"{name:>6} {v[0]:6.3f} {v[1]:10.4f} {v[2]:10.3f} {v[3]:9.3f}")
    print(
        f"{a.seeds} seeds, {a.images} images, {a.fixes} laser fixes per image, "
        f"{time.perf_counter() - t0:.0f} s"
    )


if __name__ == "__main__":
    main()
