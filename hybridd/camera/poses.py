"""The poses file of `hybridd calibrate-camera`: the tracker's fixture pose per image.

JSON lines, one per image:

    {"image": "cam_000.png", "t_ns": 1000002500000000, "T_world_fixture": [[4x4]]}

`image` is matched against the image files' names (the basename); `t_ns` is
the image's time stamp (host monotonic ns, the tracker's clock), and the
pose is the tracker's fixture pose at that instant. The fixed frame may be
the world (`T_world_fixture`) or laser beacon A (`T_beacon_fixture`), the
same key on every line; the calibration's target pose is then in that
frame. Optional `cov_fixture`: the pose's 6x6 covariance (right
perturbation `[rot rad, trans m]`, fixture frame) to weigh the image with.
Metres. Blank lines and lines starting with `#` are skipped.

`hybridd replay --at IMAGES.jsonl` writes this file from a capture: it
reads the images' instants (`read_instants`: lines with `image` and `t_ns`,
other keys ignored) and writes a line per image (`pose_line`) from the
tracker's fixture pose at that instant.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hybridd.camera.errors import PosesFileError
from hybridd.fusion.observations import PoseEstimate
from hybridd.geometry.se3 import is_rigid
from hybridd.jsonlines import json_lines

POSE_KEYS = {"T_world_fixture": "world", "T_beacon_fixture": "beacon"}


@dataclass(frozen=True)
class ImagePose:
    """One line: the image's name, time stamp, the fixture's pose in `frame`, its covariance."""

    image: str
    t_ns: int
    T_frame_fixture: np.ndarray
    frame: str
    cov_fixture: np.ndarray | None = None


def _image_and_time(where: str, obj: object) -> tuple[str, int]:
    """A line's `image` (name) and `t_ns` (integer ns)."""
    if not isinstance(obj, dict):
        raise PosesFileError(f"{where}: expected a JSON object")
    name = obj.get("image")
    if not isinstance(name, str) or not name:
        raise PosesFileError(f"{where}: missing 'image' (the image file's name)")
    t = obj.get("t_ns")
    if not isinstance(t, int) or isinstance(t, bool):
        raise PosesFileError(f"{where}: image {name!r} has no time stamp 't_ns' (integer ns)")
    return name, t


def _parse_line(path: Path, lineno: int, obj: object) -> ImagePose:
    where = f"{path}:{lineno}"
    name, t = _image_and_time(where, obj)
    assert isinstance(obj, dict)
    keys = [k for k in POSE_KEYS if k in obj]
    if len(keys) != 1:
        raise PosesFileError(
            f"{where}: image {name!r} needs exactly one of {', '.join(POSE_KEYS)} (4x4, metres)"
        )
    try:
        T = np.asarray(obj[keys[0]], float)
    except (TypeError, ValueError):
        T = np.zeros(0)
    if T.shape != (4, 4) or not bool(is_rigid(T, 1e-6)):
        raise PosesFileError(f"{where}: {keys[0]} of image {name!r} is not a rigid 4x4 transform")
    cov = None
    if "cov_fixture" in obj:
        cov = np.asarray(obj["cov_fixture"], float)
        if cov.shape != (6, 6) or not np.all(np.isfinite(cov)):
            raise PosesFileError(f"{where}: cov_fixture of image {name!r} is not a finite 6x6")
    return ImagePose(name, int(t), T, POSE_KEYS[keys[0]], cov)


def read_instants(path: str | Path) -> list[tuple[str, int]]:
    """(image, t_ns) per line of an images file: `{"image": NAME, "t_ns": ns}`, other keys
    ignored; raises `PosesFileError` naming the file and line."""
    out: list[tuple[str, int]] = []
    seen: set[str] = set()
    for lineno, obj in json_lines(path, PosesFileError, comments=True):
        name, t = _image_and_time(f"{path}:{lineno}", obj)
        if name in seen:
            raise PosesFileError(f"{path}:{lineno}: image {name!r} appears twice")
        seen.add(name)
        out.append((name, t))
    if not out:
        raise PosesFileError(f"{path}: no images in the file")
    return out


def pose_line(image: str, pose: PoseEstimate) -> dict[str, object]:
    """The poses file's line for `image` from the fixture's `pose` at the image's instant.

    The tracker's covariance is a left, world-frame perturbation (`COV_LAYOUT`); the file's
    `cov_fixture` a right one in the fixture frame: `dtheta_w = R dtheta_f` and, to first
    order, `dp_w = R dt_f`, so it is `A.T @ cov @ A` with `A = diag(R, R)`."""
    R = pose.R_world
    A = np.zeros((6, 6))
    A[:3, :3] = A[3:, 3:] = R
    return {
        "image": image,
        "t_ns": int(pose.t_ns),
        "T_world_fixture": pose.T_world().tolist(),
        "cov_fixture": (A.T @ pose.cov @ A).tolist(),
        "source": pose.source,
    }


def read_poses(path: str | Path) -> dict[str, ImagePose]:
    """The file's lines by image name; raises `PosesFileError` naming the file and line."""
    p = Path(path)
    out: dict[str, ImagePose] = {}
    frames: set[str] = set()
    for lineno, obj in json_lines(p, PosesFileError, comments=True):
        entry = _parse_line(p, lineno, obj)
        if entry.image in out:
            raise PosesFileError(f"{p}:{lineno}: image {entry.image!r} appears twice")
        frames.add(entry.frame)
        if len(frames) > 1:
            raise PosesFileError(f"{p}:{lineno}: mixes T_world_fixture and T_beacon_fixture")
        out[entry.image] = entry
    if not out:
        raise PosesFileError(f"{p}: no poses in the file")
    return out


def poses_for(images: list[Path], poses: dict[str, ImagePose], poses_path: str | Path):
    """The pose of every image, in order; raises naming the images without a pose line."""
    missing = [str(i) for i in images if i.name not in poses and str(i) not in poses]
    if missing:
        raise PosesFileError(
            f"{len(missing)} image(s) have no pose and time stamp in {poses_path}: "
            + ", ".join(missing)
        )
    return [poses.get(i.name) or poses[str(i)] for i in images]
