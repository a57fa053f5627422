"""`hybridd calibrate-camera`: a camera on the fixture, calibrated against the tracker.

From images of a chessboard lying still on the floor, taken from stations
around it with the camera rigidly mounted on the fixture, and the tracker's
fixture pose at each image's time stamp (POSES.jsonl, one line per image:
`{"image": NAME, "t_ns": ..., "T_world_fixture": 4x4}`, or
`T_beacon_fixture`; optional `cov_fixture` 6x6): the intrinsics (K,
distortion) by calibrateCamera, then `T_fixture_camera` by AX = ZB (the
seed paper's T_TT for a camera). Writes the camera calibration file (TOML)
and prints the report: reprojection error and residual per image.

Exit status: 0 success; 1 no calibration (too few images, target not found,
motions that leave it undetermined: the message says which images and what
to add); 2 bad input (unreadable image or poses file, images without a pose
or time stamp).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from hybridd.geometry.metrics import rotation_error_deg

PROG = "hybridd calibrate-camera"


def _pattern(text: str) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected COLSxROWS inner corners, got {text!r}"
        ) from None
    if cols < 3 or rows < 3 or (cols + rows) % 2 == 0:
        raise argparse.ArgumentTypeError(
            f"{cols}x{rows}: need at least 3 inner corners each way, one count odd and one even "
            "(so that the board's two ends differ and its frame is the same in every image)"
        )
    return cols, rows


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate-camera",
        help="calibrate a fixture-mounted camera: intrinsics and T_fixture_camera (AX = ZB)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("images", nargs="+", type=Path, metavar="IMAGES", help="chessboard images")
    p.add_argument("--poses", type=Path, required=True, help="fixture pose per image (JSONL)")
    p.add_argument("--out", type=Path, required=True, help="camera calibration file to write")
    p.add_argument("--pattern", type=_pattern, default=(9, 6), help="inner corners COLSxROWS (9x6)")
    p.add_argument("--square-mm", type=float, default=40.0, help="chessboard square (40 mm)")
    p.add_argument("--min-images", type=int, default=6)
    p.add_argument(
        "--fixture-noise",
        nargs=2,
        type=float,
        metavar=("DEG", "MM"),
        default=None,
        help="1-sigma of the tracker's fixture pose per image (default: the poses file's "
        "cov_fixture if every line has one, else 0.02 deg / 0.05 mm, a still laser station)",
    )
    p.add_argument(
        "--method",
        default="robust",
        choices=("robust", "weighted", "park_martin", "andreff", "daniilidis"),
    )
    p.set_defaults(func=run)


def _fail(msg: str, code: int) -> int:
    print(f"{PROG}: error: {msg}", file=sys.stderr)
    return code


def report(cf) -> str:
    """The human-readable summary of a `CameraFile`."""
    K = cf.camera.K_px
    lines = [
        f"camera: {cf.camera.width_px}x{cf.camera.height_px}, fx {K[0, 0]:.2f} fy {K[1, 1]:.2f} "
        f"cx {K[0, 2]:.2f} cy {K[1, 2]:.2f} px, distortion "
        + " ".join(f"{d:.4f}" for d in cf.camera.dist),
        f"reprojection RMS {cf.reprojection_rms_px:.3f} px over {len(cf.names)} images",
        "T_fixture_camera: translation "
        + " ".join(f"{v * 1000:.2f}" for v in cf.T_fixture_camera[:3, 3])
        + f" mm, rotation {float(rotation_error_deg(cf.T_fixture_camera, np.eye(4))):.2f} deg; "
        f"1-sigma {cf.rot_deg_1sigma:.3f} deg / {cf.trans_mm_1sigma:.3f} mm ({cf.method})",
        f"{'image':<24} {'reproj px':>9} {'rot deg':>8} {'trans mm':>8}  flag",
    ]
    for i, name in enumerate(cf.names):
        flag = "outlier" if cf.outlier[i] else ("" if cf.used[i] else "unused")
        lines.append(
            f"{name:<24} {cf.image_rms_px[i]:9.3f} {cf.residual_rot_deg[i]:8.3f} "
            f"{cf.residual_trans_mm[i]:8.3f}  {flag}"
        )
    if cf.no_target:
        lines.append("no target found (not used): " + ", ".join(cf.no_target))
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from hybridd.camera.images import opencv_missing, read_gray

    if (missing := opencv_missing()) is not None:  # the images and the target need it
        return _fail(missing, 2)
    from hybridd.calibration.errors import CalibrationError
    from hybridd.calibration.noise import SensorNoise
    from hybridd.camera import calfile
    from hybridd.camera.errors import CameraCalibrationError, PosesFileError
    from hybridd.camera.pipeline import calibrate_camera
    from hybridd.camera.poses import poses_for, read_poses
    from hybridd.camera.scene import Chessboard

    try:
        poses = poses_for(list(args.images), read_poses(args.poses), args.poses)
    except PosesFileError as e:
        return _fail(str(e), 2)
    grey = read_gray(list(args.images))
    if isinstance(grey, str):
        return _fail(grey, 2)
    images = [(p.name, img) for p, img in zip(args.images, grey, strict=True)]
    if args.fixture_noise is not None:
        noise = SensorNoise(*args.fixture_noise)
    elif all(p.cov_fixture is not None for p in poses):
        noise = np.stack([p.cov_fixture for p in poses])
    else:
        noise = SensorNoise(rot_deg=0.02, trans_mm=0.05)
    board = Chessboard(pattern=args.pattern, square_m=args.square_mm / 1000.0)
    try:
        cal = calibrate_camera(
            images,
            np.stack([p.T_frame_fixture for p in poses]),
            [p.t_ns for p in poses],
            board,
            frame=poses[0].frame,
            fixture_noise=noise,
            min_images=args.min_images,
            method=args.method,
        )
    except (CameraCalibrationError, CalibrationError) as e:
        return _fail(str(e), 1)
    cf = calfile.CameraFile.from_calibration(cal)
    calfile.write(args.out, cf)
    print(report(cf))
    print(f"wrote {args.out}")
    return 0
