"""The camera calibration file (TOML): intrinsics, `T_fixture_camera`, and what they are worth.

Written with the precalibration file's small emitter
(`hybridd.calibration.calfile`), read with `tomllib`. Layout:

    [camera]
    frame = "fixture"            # T_fixture_camera maps camera coordinates to the fixture's
    child = "camera"
    model = "opencv-pinhole"     # x right, y down, z forward; pixel centres at integers
    method = "robust"
    date_utc = "..."
    image_size_px = [640, 480]
    n_images = 20                # images with the target (those used in the fit: images.used)
    [camera.intrinsics]
    K_px = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
    distortion = [k1, k2, p1, p2, k3]
    reprojection_rms_px = ...
    [camera.transform]           # T_fixture_camera
    translation_m = [x, y, z]
    quaternion_wxyz = [w, x, y, z]
    [camera.covariance]          # right perturbation, camera frame, 6x6
    [camera.accuracy]            # 1-sigma degrees and millimetres
    [camera.images]              # per image: name, t_ns, reprojection_rms_px,
                                 # residual_rot_deg, residual_trans_mm, mahalanobis2,
                                 # outlier, used; no_target: the images set aside
    [target]                     # the chessboard and its pose in the tracker's frame
    frame = "world" | "beacon", child = "target", pattern, square_m,
    translation_m, quaternion_wxyz
"""

from __future__ import annotations

import datetime as dt
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hybridd.calibration.calfile import transform_tables
from hybridd.camera.pinhole import Pinhole
from hybridd.camera.pipeline import CameraCalibration
from hybridd.geometry.se3 import T_from_pose, pose_from_T
from hybridd.tomltext import table

COV_PERTURBATION = "right (X_true = X @ se3_exp(xi)), camera frame"


@dataclass(frozen=True)
class CameraFile:
    """What the file holds, in SI units (per-image arrays over the images with the target)."""

    camera: Pinhole
    T_fixture_camera: np.ndarray
    cov: np.ndarray
    rot_deg_1sigma: float
    trans_mm_1sigma: float
    reprojection_rms_px: float
    method: str
    date_utc: str
    names: tuple[str, ...]
    t_ns: np.ndarray
    image_rms_px: np.ndarray
    residual_rot_deg: np.ndarray
    residual_trans_mm: np.ndarray
    mahalanobis2: np.ndarray
    outlier: np.ndarray
    used: np.ndarray
    no_target: tuple[str, ...]
    target_frame: str
    T_frame_target: np.ndarray
    pattern: tuple[int, int]
    square_m: float

    @classmethod
    def from_calibration(cls, c: CameraCalibration, date_utc: str | None = None) -> CameraFile:
        if date_utc is None:
            date_utc = dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
        he = c.handeye
        return cls(
            camera=c.camera,
            T_fixture_camera=c.T_fixture_camera,
            cov=he.cov_X,
            rot_deg_1sigma=he.sigma_rot_deg,
            trans_mm_1sigma=he.sigma_trans_mm,
            reprojection_rms_px=c.intrinsics.rms_px,
            method=he.method,
            date_utc=date_utc,
            names=c.names,
            t_ns=c.t_ns,
            image_rms_px=c.intrinsics.per_image_rms_px,
            residual_rot_deg=he.residual_rot_deg,
            residual_trans_mm=he.residual_trans_mm,
            mahalanobis2=he.mahalanobis2,
            outlier=he.outlier,
            used=he.used,
            no_target=c.no_target,
            target_frame=c.frame,
            T_frame_target=c.T_frame_target,
            pattern=c.board.pattern,
            square_m=c.board.square_m,
        )


def of_known_mounting(
    camera: Pinhole, T_fixture_camera: np.ndarray, cov: np.ndarray | None = None
) -> CameraFile:
    """The file `calibrate-camera` would write for a camera and mounting known by construction
    (tests, emulated set-ups): no images behind it, a small covariance unless given."""
    e = np.zeros(0)
    return CameraFile(
        camera=camera,
        T_fixture_camera=np.asarray(T_fixture_camera, float),
        cov=np.eye(6) * 1e-8 if cov is None else cov,
        rot_deg_1sigma=0.01,
        trans_mm_1sigma=0.1,
        reprojection_rms_px=0.05,
        method="robust",
        date_utc="2026-01-01T00:00:00Z",
        names=(),
        t_ns=np.zeros(0, np.int64),
        image_rms_px=e,
        residual_rot_deg=e,
        residual_trans_mm=e,
        mahalanobis2=e,
        outlier=np.zeros(0, bool),
        used=np.zeros(0, bool),
        no_target=(),
        target_frame="world",
        T_frame_target=np.eye(4),
        pattern=(9, 6),
        square_m=0.04,
    )


def dumps(c: CameraFile) -> str:
    """The file's text."""
    pt, qt = pose_from_T(c.T_frame_target)
    out = ["# hybridd camera calibration: intrinsics and T_fixture_camera (the paper's T_TT)", ""]
    out += table(
        "camera",
        {
            "frame": "fixture",
            "child": "camera",
            "model": "opencv-pinhole",
            "method": c.method,
            "date_utc": c.date_utc,
            "image_size_px": [c.camera.width_px, c.camera.height_px],
            "n_images": len(c.names),
        },
    )
    out += table(
        "camera.intrinsics",
        {
            "K_px": np.asarray(c.camera.K_px),
            "distortion": np.asarray(c.camera.dist),
            "distortion_order": "k1 k2 p1 p2 k3",
            "reprojection_rms_px": c.reprojection_rms_px,
        },
    )
    out += transform_tables(
        "camera", c.T_fixture_camera, c.cov, COV_PERTURBATION, c.rot_deg_1sigma, c.trans_mm_1sigma
    )
    out += table(
        "camera.images",
        {
            "name": list(c.names),
            "t_ns": [int(t) for t in c.t_ns],
            "reprojection_rms_px": np.asarray(c.image_rms_px),
            "residual_rot_deg": np.asarray(c.residual_rot_deg),
            "residual_trans_mm": np.asarray(c.residual_trans_mm),
            "mahalanobis2": np.asarray(c.mahalanobis2),
            "outlier": [bool(b) for b in c.outlier],
            "used": [bool(b) for b in c.used],
            "no_target": list(c.no_target),
        },
    )
    out += table(
        "target",
        {
            "frame": c.target_frame,
            "child": "target",
            "pattern": list(c.pattern),
            "square_m": c.square_m,
            "translation_m": pt,
            "quaternion_wxyz": qt,
        },
    )
    return "\n".join(out)


def write(path: str | Path, c: CameraFile) -> None:
    """Write the file (UTF-8, replacing any old one)."""
    Path(path).write_text(dumps(c), encoding="utf-8")


def loads(text: str) -> CameraFile:
    """Parse the file's text; raises ValueError naming a missing or wrong key."""
    doc = tomllib.loads(text)
    if "camera" not in doc:
        hint = (
            " (this is a receiver calibration, X: hybridd calibrate's)"
            if "calibration" in doc
            else ""
        )
        raise ValueError(
            f"not a camera calibration (hybridd calibrate-camera's): no [camera] table{hint}"
        )
    try:
        cam = doc["camera"]
        intr = cam["intrinsics"]
        w, h = (int(v) for v in cam["image_size_px"])
        K = np.asarray(intr["K_px"], float)
        if K.shape != (3, 3):
            raise ValueError(f"camera.intrinsics.K_px must be 3x3, got {K.shape}")
        tr = cam["transform"]
        cov = np.asarray(cam["covariance"]["matrix"], float)
        if cov.shape != (6, 6):
            raise ValueError(f"camera.covariance.matrix must be 6x6, got {cov.shape}")
        im = cam["images"]
        tg = doc["target"]
        return CameraFile(
            camera=Pinhole(K, w, h, np.asarray(intr["distortion"], float)),
            T_fixture_camera=T_from_pose(tr["translation_m"], tr["quaternion_wxyz"]),
            cov=cov,
            rot_deg_1sigma=float(cam["accuracy"]["rot_deg_1sigma"]),
            trans_mm_1sigma=float(cam["accuracy"]["trans_mm_1sigma"]),
            reprojection_rms_px=float(intr["reprojection_rms_px"]),
            method=str(cam["method"]),
            date_utc=str(cam["date_utc"]),
            names=tuple(str(n) for n in im["name"]),
            t_ns=np.asarray(im["t_ns"], np.int64),
            image_rms_px=np.asarray(im["reprojection_rms_px"], float),
            residual_rot_deg=np.asarray(im["residual_rot_deg"], float),
            residual_trans_mm=np.asarray(im["residual_trans_mm"], float),
            mahalanobis2=np.asarray(im["mahalanobis2"], float),
            outlier=np.asarray(im["outlier"], bool),
            used=np.asarray(im["used"], bool),
            no_target=tuple(str(n) for n in im["no_target"]),
            target_frame=str(tg["frame"]),
            T_frame_target=T_from_pose(tg["translation_m"], tg["quaternion_wxyz"]),
            pattern=(int(tg["pattern"][0]), int(tg["pattern"][1])),
            square_m=float(tg["square_m"]),
        )
    except KeyError as e:
        raise ValueError(f"camera calibration file: missing key {e.args[0]!r}") from None


def read(path: str | Path) -> CameraFile:
    """Read a camera calibration file."""
    return loads(Path(path).read_text(encoding="utf-8"))
