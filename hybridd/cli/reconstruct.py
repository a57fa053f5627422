"""`hybridd reconstruct`: a point cloud of the scene from tracked camera images.

Images taken with the calibrated camera on the fixture, the tracker's
fixture pose per image (POSES.jsonl as for `calibrate-camera`, with its
optional `cov_fixture`), and the camera calibration file: camera pose
`T_world_camera = T_world_fixture @ T_fixture_camera`. SIFT features
matched between every pair of views, rejected by epipolar distance, merged
into tracks and triangulated (DLT, then Gauss-Newton); dense plane-sweep
matches between neighbouring views; every point's patch aligned in every
view that sees it, triangulated again and rejected by reprojection error,
predicted uncertainty and planarity (`hybridd.camera.reconstruct`).
`--sparse` stops after the SIFT tracks. Writes a PLY (x y z in metres in
the tracker's frame, grey as colour) and, with `--picture`, a PNG of its
top and side views.

Exit status: 0 success; 1 nothing reconstructed; 2 bad input (unreadable
image, poses or calibration file, images without a pose).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

PROG = "hybridd reconstruct"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "reconstruct",
        help="a point cloud (PLY) from tracked camera images",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("images", nargs="+", type=Path, metavar="IMAGES")
    p.add_argument("--poses", type=Path, required=True, help="fixture pose per image (JSONL)")
    p.add_argument("--camera", type=Path, required=True, help="camera calibration file (TOML)")
    p.add_argument("--out", type=Path, required=True, help="point cloud to write (PLY)")
    p.add_argument("--reproj-px", type=float, default=1.0, help="reprojection limit (1.0 px)")
    p.add_argument("--epipolar-px", type=float, default=1.5, help="epipolar limit (1.5 px)")
    p.add_argument("--min-views", type=int, default=3, help="views per point (3)")
    p.add_argument("--max-sigma-mm", type=float, default=4.0, help="predicted 1-sigma limit (4 mm)")
    p.add_argument("--voxel-mm", type=float, default=15.0, help="dense point spacing (15 mm)")
    p.add_argument("--sparse", action="store_true", help="SIFT tracks only (fast, sparse)")
    p.add_argument("--picture", type=Path, default=None, help="also a PNG: top and side views")
    p.set_defaults(func=run)


def _fail(msg: str, code: int) -> int:
    print(f"{PROG}: error: {msg}", file=sys.stderr)
    return code


def run(args: argparse.Namespace) -> int:
    from hybridd.camera.images import opencv_missing, read_gray

    if (missing := opencv_missing()) is not None:
        return _fail(missing, 2)
    from hybridd.camera import calfile
    from hybridd.camera.errors import PosesFileError
    from hybridd.camera.poses import poses_for, read_poses
    from hybridd.camera.reconstruct import reconstruct, write_ply
    from hybridd.geometry.se3 import T_inv, adjoint

    try:
        poses = poses_for(list(args.images), read_poses(args.poses), args.poses)
    except PosesFileError as e:
        return _fail(str(e), 2)
    try:
        cal = calfile.read(args.camera)
    except (OSError, ValueError) as e:
        return _fail(f"{args.camera}: {e}", 2)
    images = read_gray(list(args.images))
    if isinstance(images, str):
        return _fail(images, 2)
    size = (cal.camera.height_px, cal.camera.width_px)
    odd = [str(p) for p, img in zip(args.images, images, strict=True) if img.shape != size]
    if odd:
        return _fail(
            f"image size differs from the calibration's {size[1]}x{size[0]}: " + ", ".join(odd), 2
        )
    X = cal.T_fixture_camera
    T_world_camera = np.stack([p.T_frame_fixture @ X for p in poses])
    cov_camera = None
    if all(p.cov_fixture is not None for p in poses):  # into the camera frame
        Ad = adjoint(T_inv(X))
        cov_camera = np.stack([Ad @ p.cov_fixture @ Ad.T for p in poses])
    cloud = reconstruct(
        images,
        T_world_camera,
        cal.camera,
        cov_camera=cov_camera,
        dense=not args.sparse,
        reproj_px=args.reproj_px,
        epipolar_px=args.epipolar_px,
        min_views=args.min_views,
        max_sigma_m=args.max_sigma_mm / 1000,
        voxel_m=args.voxel_mm / 1000,
    )
    if len(cloud.points_m) == 0:
        return _fail(
            f"no point seen in enough views (--min-views {args.min_views}): add overlapping "
            "images from other directions, or ask for fewer views",
            1,
        )
    write_ply(args.out, cloud)
    if args.picture is not None:
        from hybridd.camera.picture import write_picture

        write_picture(args.picture, cloud)
    print(
        f"{len(cloud.points_m)} points from {len(images)} images "
        f"(median {np.median(cloud.n_views):.0f} views a point, predicted 1-sigma "
        f"{np.median(cloud.sigma_m) * 1000:.2f} mm median), frame {poses[0].frame}"
    )
    print(f"wrote {args.out}")
    return 0
