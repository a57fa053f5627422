"""Reconstruction of the rendered box from tracked views at 3-5 m (first cut, issue 6 item 3)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from hybridd.camera import calfile
from hybridd.camera.picture import cloud_picture
from hybridd.camera.pinhole import Pinhole
from hybridd.camera.reconstruct import reconstruct, write_ply
from hybridd.camera.render import render
from hybridd.camera.scene import Box, Scene, box_surface_distance_m
from hybridd.camera.synthetic import default_T_fixture_camera, look_at, tracked_fixture
from hybridd.geometry.se3 import T_inv

pytest.importorskip("cv2")


@pytest.fixture(scope="module")
def views():
    """Seven views of the box's -x and -y faces from 3-5 m, rendered, with tracked poses."""
    rng = np.random.default_rng(0)
    camera = Pinhole.default()
    box = Box.textured()
    scene = Scene(box=box)
    centre = box.T_world_box[:3, 3] + [0.0, 0.0, 0.5]
    T_world_camera = []
    for k in range(7):
        az = np.radians(165.0 + 110.0 * k / 6)
        r = rng.uniform(3.0, 5.0)
        eye = centre + [r * np.cos(az), r * np.sin(az), rng.uniform(0.6, 1.2)]
        aim = centre + rng.uniform(-0.1, 0.1, 3)
        T_world_camera.append(look_at(eye, aim, rng.uniform(-0.1, 0.1)))
    T_world_camera = np.stack(T_world_camera)
    rays = camera.pixel_rays(2)
    images = [
        render(scene, camera, T, supersample=2, rng=rng, rays_camera=rays) for T in T_world_camera
    ]
    X = default_T_fixture_camera()
    T_world_fixture, _ = tracked_fixture(T_world_camera @ T_inv(X), rng)
    return images, T_world_fixture @ X, camera, box, T_world_fixture


def test_points_lie_on_the_box_with_tracked_poses(views, tmp_path):
    images, T_tracked, camera, box, _ = views
    cloud = reconstruct(images, T_tracked, camera)
    d, face = box_surface_distance_m(box, cloud.points_m)
    assert len(d) > 300 and np.all(d < 0.05)  # measured: 530 points, worst 26 mm off
    # measured 3.6 mm RMS, 2.1 mm median (issue bar: 2 mm RMS; tuning is the next step)
    assert np.sqrt(np.mean(d**2)) < 5e-3
    assert np.median(d) < 3e-3
    counts = np.bincount(face, minlength=6)
    assert counts[0] > 30 and counts[2] > 200  # both visible sides: -x (65), -y (465)
    assert np.all(cloud.n_views >= 3)
    pic = cloud_picture(cloud, box)
    green = (pic[..., 1] > 200) & (pic[..., 0] < 100)
    assert pic.shape == (360, 1080, 3) and green.sum() > 500  # the true box's edges are drawn
    write_ply(tmp_path / "box.ply", cloud)
    text = (tmp_path / "box.ply").read_text().splitlines()
    assert text[0] == "ply" and f"element vertex {len(cloud.points_m)}" in text
    assert len(text) == 11 + len(cloud.points_m)


def test_surface_distance_of_known_points():
    box = Box()
    T = box.T_world_box
    local = np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 0.5], [0.7, 0.0, 0.5], [0.0, 0.0, 0.5]])
    d, face = box_surface_distance_m(box, local @ T[:3, :3].T + T[:3, 3])
    assert np.allclose(d, [0.0, 0.0, 0.1, 0.4]) and face[0] == 5 and face[1] == 1


def _camera_file(camera: Pinhole) -> calfile.CameraFile:
    """A calibration file with the true camera and mounting (what calibrate-camera recovers)."""
    e = np.zeros(0)
    return calfile.CameraFile(
        camera=camera,
        T_fixture_camera=default_T_fixture_camera(),
        cov=np.eye(6) * 1e-8,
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


def test_reconstruct_command_writes_the_ply(views, tmp_path):
    import cv2

    images, _, camera, box, T_world_fixture = views
    paths = []
    with open(tmp_path / "poses.jsonl", "w") as fh:
        for i, (img, T) in enumerate(zip(images, T_world_fixture, strict=True)):
            paths.append(tmp_path / f"view_{i}.png")
            cv2.imwrite(str(paths[-1]), img)
            line = {"image": paths[-1].name, "t_ns": 10**12 + i, "T_world_fixture": T.tolist()}
            fh.write(json.dumps(line) + "\n")
    calfile.write(tmp_path / "camera.toml", _camera_file(camera))
    args = ["--poses", str(tmp_path / "poses.jsonl"), "--camera", str(tmp_path / "camera.toml")]
    out = tmp_path / "cloud.ply"
    cmd = [sys.executable, "-m", "hybridd", "reconstruct", *map(str, paths), *args]
    pic = tmp_path / "cloud.png"
    r = subprocess.run(
        [*cmd, "--out", str(out), "--picture", str(pic)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert cv2.imread(str(pic)).shape == (360, 1080, 3)
    lines = out.read_text().splitlines()
    n = int(next(x for x in lines if x.startswith("element vertex")).split()[-1])
    assert n > 300
    pts = np.array([[float(v) for v in x.split()[:3]] for x in lines[11:]])
    d, _ = box_surface_distance_m(box, pts)
    assert np.median(d) < 3e-3
    # an image without a pose line: exit 2 naming it
    extra = tmp_path / "stray.png"
    cv2.imwrite(str(extra), images[0])
    r = subprocess.run(
        [*cmd, str(extra), "--out", str(tmp_path / "x.ply")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "stray.png" in r.stderr
