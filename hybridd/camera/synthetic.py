"""Rendered camera-calibration sequences with known truth, for tests and benchmarks.

A camera-calibration session as a person would do it: the fixture with the
camera on it is held still at stations around a chessboard on the floor
(0.55 to 0.9 m from the board, tilted up to 40 degrees from looking straight
down, any roll), one image per station. The true `T_world_camera` is chosen
first, so that the whole board is in view; the fixture's pose follows from
the true `T_fixture_camera`: `T_world_fixture = T_world_camera @ inv(T_fixture_camera)`.

The tracker's noise on the fixture poses is the laser's: each of the three
PTs (the emulator's 200 mm triangle) gets `LASER_SIGMA_M` per axis, averaged
over the fixes of one still second (`fixes_per_image`, 45 at 22 ms), and the
fixture is registered from them (`FixtureGeometry.register`), which also
gives each pose's covariance. Fixed seeds; nothing is written unless asked.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from hybridd.camera.pinhole import Pinhole
from hybridd.camera.render import render
from hybridd.camera.scene import Scene
from hybridd.emulator.scenario import LASER_SIGMA_M, fixture_points_m
from hybridd.geometry.fixture import FixtureGeometry
from hybridd.geometry.se3 import T_from_Rp, T_inv

T0_NS = 1_000_000_000_000  # first image's host monotonic stamp
STATION_PERIOD_NS = 5_000_000_000  # 3 s still + 2 s moving, as Scenario("calibration")
FIXES_PER_SECOND = 45  # laser cycles of 22 ms in one still second
IMAGE_MARGIN_PX = 25


def default_T_fixture_camera() -> np.ndarray:
    """The true mounting of the test camera on the fixture: 12 cm out, looking forward-down."""
    R = Rotation.from_euler("xyz", [-100.0, 4.0, -85.0], degrees=True).as_matrix()
    return T_from_Rp(R, [0.085, -0.030, -0.045])


@dataclass(frozen=True)
class CalibrationSequence:
    """Images and the poses around them; index i is one station."""

    names: tuple[str, ...]
    images: tuple[np.ndarray, ...]
    t_ns: np.ndarray  # (N,) int64
    T_world_camera: np.ndarray  # (N, 4, 4) true
    T_world_fixture_true: np.ndarray  # (N, 4, 4)
    T_world_fixture: np.ndarray  # (N, 4, 4) as the tracker measures it
    cov_fixture: np.ndarray  # (N, 6, 6) right perturbation, fixture frame
    T_fixture_camera: np.ndarray  # the truth to recover
    camera: Pinhole
    scene: Scene


def look_at(eye_m: np.ndarray, target_m: np.ndarray, roll_rad: float) -> np.ndarray:
    """`T_world_camera` of a camera at `eye_m` whose optical axis (z) passes through `target_m`."""
    z = np.asarray(target_m, float) - eye_m
    z /= np.linalg.norm(z)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    R = Rotation.from_rotvec(z * roll_rad).as_matrix() @ np.column_stack([x, np.cross(z, x), z])
    return T_from_Rp(R, eye_m)


def board_views(
    n: int,
    rng: np.random.Generator,
    scene: Scene,
    camera: Pinhole,
    *,
    distance_m: tuple[float, float] = (0.55, 0.9),
    tilt_deg: tuple[float, float] = (0.0, 40.0),
) -> np.ndarray:
    """n camera poses (n, 4, 4) in the world that see every chessboard corner, margin 25 px."""
    board = scene.board
    T_wt = board.T_world_target
    centre = T_wt[:3, :3] @ board.centre_target_m() + T_wt[:3, 3]
    corners = board.corners_target_m() @ T_wt[:3, :3].T + T_wt[:3, 3]
    out: list[np.ndarray] = []
    while len(out) < n:
        tilt = np.radians(rng.uniform(*tilt_deg))
        az = rng.uniform(0, 2 * np.pi)
        d = rng.uniform(*distance_m)
        eye = centre + d * np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), 1.0])
        eye[2] = centre[2] + d * np.cos(tilt)
        aim = centre + np.append(rng.uniform(-0.05, 0.05, 2), 0.0)
        T = look_at(eye, aim, rng.uniform(-np.pi, np.pi))
        uv = camera.project(corners, T)
        m = IMAGE_MARGIN_PX
        if np.all((uv[:, 0] > m) & (uv[:, 0] < camera.width_px - m)) and np.all(
            (uv[:, 1] > m) & (uv[:, 1] < camera.height_px - m)
        ):
            out.append(T)
    return np.stack(out)


def tracked_fixture(
    T_world_fixture: np.ndarray,
    rng: np.random.Generator,
    *,
    sigma_m: float = LASER_SIGMA_M,
    fixes: int = FIXES_PER_SECOND,
) -> tuple[np.ndarray, np.ndarray]:
    """The tracker's fixture poses (N, 4, 4) and covariances (N, 6, 6) for true poses (N, 4, 4).

    Each PT is measured `fixes` times with `sigma_m` per axis and averaged,
    then the fixture is registered from the averaged PTs.
    """
    geometry = FixtureGeometry(fixture_points_m(), (1, 2, 3))
    sigma = sigma_m / np.sqrt(fixes)
    poses, covs = [], []
    for T in T_world_fixture:
        pts = geometry.pts_fixture_m @ T[:3, :3].T + T[:3, 3]
        fix = geometry.register(pts + rng.normal(scale=sigma, size=pts.shape), sigma_m=sigma)
        poses.append(fix.T_beacon_fixture)
        covs.append(fix.cov_fixture)
    return np.stack(poses), np.stack(covs)


def calibration_sequence(
    n: int = 20,
    seed: int = 0,
    *,
    camera: Pinhole | None = None,
    scene: Scene | None = None,
    T_fixture_camera: np.ndarray | None = None,
    fixes_per_image: int = FIXES_PER_SECOND,
    supersample: int = 3,
    noise_grey: float = 1.0,
) -> CalibrationSequence:
    """n rendered stations of a camera-calibration session (seeded; about 0.4 s an image)."""
    rng = np.random.default_rng(seed)
    camera = camera or Pinhole.default()
    scene = scene or Scene()
    X = default_T_fixture_camera() if T_fixture_camera is None else T_fixture_camera
    T_wc = board_views(n, rng, scene, camera)
    T_wf_true = T_wc @ T_inv(X)
    T_wf, cov = tracked_fixture(T_wf_true, rng, fixes=fixes_per_image)
    rays = camera.pixel_rays(supersample)
    images = tuple(
        render(
            scene,
            camera,
            T,
            supersample=supersample,
            noise_grey=noise_grey,
            rng=rng,
            rays_camera=rays,
        )
        for T in T_wc
    )
    names = tuple(f"cam_{i:03d}.png" for i in range(n))
    t_ns = T0_NS + STATION_PERIOD_NS * np.arange(n, dtype=np.int64) + STATION_PERIOD_NS // 2
    return CalibrationSequence(names, images, t_ns, T_wc, T_wf_true, T_wf, cov, X, camera, scene)


def write_sequence(
    seq: CalibrationSequence, directory: str | Path, *, with_cov: bool = True
) -> tuple[list[Path], Path]:
    """Write the images (PNG) and poses.jsonl (the tracker's fixture poses) into `directory`."""
    import cv2

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, img in zip(seq.names, seq.images, strict=True):
        cv2.imwrite(str(d / name), img)
        paths.append(d / name)
    poses = d / "poses.jsonl"
    with open(poses, "w", encoding="utf-8") as fh:
        for name, t, T, cov in zip(
            seq.names, seq.t_ns, seq.T_world_fixture, seq.cov_fixture, strict=True
        ):
            line = {"image": name, "t_ns": int(t), "T_world_fixture": T.tolist()}
            if with_cov:
                line["cov_fixture"] = cov.tolist()
            fh.write(json.dumps(line) + "\n")
    return paths, poses
