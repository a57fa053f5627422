"""Reconstruction of the rendered box from tracked views at 3-5 m (issue 6 item 3), coverage."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from hybridd.camera import calfile
from hybridd.camera.coverage import coverage, face_samples, visible_views
from hybridd.camera.picture import cloud_picture
from hybridd.camera.pinhole import Pinhole
from hybridd.camera.reconstruct import reconstruct, write_ply
from hybridd.camera.render import render
from hybridd.camera.scene import Box, Scene, box_surface_distance_m
from hybridd.camera.synthetic import default_T_fixture_camera, look_at, tracked_fixture
from hybridd.geometry.se3 import T_inv, adjoint

pytest.importorskip("cv2")


@pytest.fixture(scope="module")
def views():
    """Seven views of the box's -x and -y faces from 3-5 m, rendered, with tracked poses.

    The same scene as seed 0 of bench/reconstruction.py.
    """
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
    T_world_fixture, cov_fixture = tracked_fixture(T_world_camera @ T_inv(X), rng)
    Ad = adjoint(T_inv(X))
    cov_camera = np.einsum("ij,njk,lk->nil", Ad, cov_fixture, Ad)
    return images, T_world_fixture @ X, camera, box, T_world_fixture, T_world_camera, cov_camera


def test_points_lie_on_the_box_with_tracked_poses(views, tmp_path):
    images, T_tracked, camera, box, _, T_true, cov_camera = views
    cloud = reconstruct(images, T_tracked, camera, cov_camera=cov_camera)
    d, face = box_surface_distance_m(box, cloud.points_m)
    # measured: 11398 points, 0.82 mm RMS, 0.28 median, 1.40 p95, 21 mm worst (the issue: 2 mm)
    assert len(d) > 8000 and d.max() < 0.03
    assert np.sqrt(np.mean(d**2)) < 1.3e-3
    assert np.median(d) < 0.6e-3 and np.percentile(d, 95) < 2.5e-3
    counts = np.bincount(face, minlength=6)
    assert counts[0] > 2500 and counts[2] > 5000  # both visible sides: -x (4139), -y (7221)
    assert np.all(cloud.n_views >= 3) and np.all(cloud.sigma_m <= 4e-3)
    assert np.median(cloud.sigma_m) < 1.5e-3 and np.median(cloud.reproj_px) < 0.2
    # measured 97.2 % of the visible faces within 2 cm, 99.7 % within 5 cm (the issue: 80 %)
    cov = coverage(box, cloud.points_m, T_true, camera)
    assert cov.at(0.02) > 0.92 and cov.at(0.05) > 0.97
    assert np.all(cov.fraction_by_face[0, [0, 2]] > 0.9)
    pic = cloud_picture(cloud, box)
    green = (pic[..., 1] > 200) & (pic[..., 0] < 100) & (pic[..., 2] < 100)
    assert pic.shape == (360, 1440, 3) and green.sum() > 500  # the true box's edges are drawn
    write_ply(tmp_path / "box.ply", cloud)
    text = (tmp_path / "box.ply").read_text().splitlines()
    assert text[0] == "ply" and f"element vertex {len(cloud.points_m)}" in text
    assert len(text) == 11 + len(cloud.points_m)


def test_horizontal_sweep_recovers_a_top_seen_at_70_degrees(monkeypatch):
    """A low textured slab from four raised views: its top, at 70 degrees of incidence.

    Fronto-parallel windows do not match across views that foreshortened;
    the horizontal planes z = const (world z up) do, within a millimetre.
    """
    from hybridd.camera import reconstruct as rec

    rng = np.random.default_rng(3)
    camera = Pinhole.default()
    box = Box.textured(size_m=(1.2, 0.8, 0.4))
    centre = box.T_world_box[:3, 3] + [0.0, 0.0, 0.4]  # the middle of the top
    T_world_camera = []
    for k in range(4):  # 45 degrees apart, 1.3 m above the top at 3.5 m
        az = np.radians(200.0 + 45.0 * k)
        eye = centre + [3.5 * np.cos(az), 3.5 * np.sin(az), 1.3]
        T_world_camera.append(look_at(eye, centre, 0.0))
    T_world_camera = np.stack(T_world_camera)
    rays = camera.pixel_rays(2)
    scene = Scene(box=box)
    images = [
        render(scene, camera, T, supersample=2, rng=rng, rays_camera=rays) for T in T_world_camera
    ]
    cloud = reconstruct(images, T_world_camera, camera)
    d, face = box_surface_distance_m(box, cloud.points_m)
    top = face == 5
    # measured: 1561 of 3186 points on the top, 0.52 mm RMS, 57 % of it within 2 cm
    assert top.sum() > 1000 and np.sqrt(np.mean(d[top] ** 2)) < 1.0e-3
    assert coverage(box, cloud.points_m, T_world_camera, camera).fraction_by_face[0, 5] > 0.45
    # fronto-parallel planes alone: not a point on the top
    monkeypatch.setattr(rec, "HORIZONTAL_MAX_INCIDENCE_DEG", 0.0)
    _, face = box_surface_distance_m(box, reconstruct(images, T_world_camera, camera).points_m)
    assert (face == 5).sum() < 20


def test_coverage_of_known_clouds():
    """Two cameras 4 m in front of the -y face: only it is visible; covered by its own samples."""
    camera = Pinhole.default()
    box = Box()
    T = box.T_world_box
    front = T[:3, :3] @ [0.0, -1.0, 0.0]
    centre = T[:3, :3] @ [0.0, 0.0, 0.5] + T[:3, 3]
    side = T[:3, :3] @ [1.0, 0.0, 0.0]
    cams = np.stack([look_at(centre + 4.0 * front + s * side, centre, 0.0) for s in (-0.3, 0.3)])
    p, n, face = face_samples(box, 0.01)
    assert np.bincount(face).tolist() == [8000, 8000, 12000, 12000, 9600, 9600]
    vis = visible_views(p, n, cams, camera)
    assert set(face[vis.all(axis=1)]) == {2} and vis[face == 2].all()
    full = coverage(box, p[face == 2], cams, camera)
    assert full.visible_by_face.tolist() == [0, 0, 12000, 0, 0, 0] and full.at(0.02) == 1.0
    half = p[(face == 2) & (p @ side < centre @ side)]  # the -x half of the face
    c = coverage(box, half, cams, camera)
    # within 2 cm of the half: its 60 columns of 120 and one or two more (5 cm: four or five)
    assert abs(c.at(0.02) - 61.5 / 120) < 0.005 and abs(c.at(0.05) - 64.5 / 120) < 0.005
    off = half + front * 0.03  # 3 cm in front of the face: covered at 5 cm only
    c = coverage(box, off, cams, camera)
    assert c.at(0.02) == 0.0 and c.at(0.05) > 0.5
    assert coverage(box, np.zeros((0, 3)), cams, camera).at(0.02) == 0.0
    # one camera is not enough; a grazing pair (beyond 75 degrees) neither
    assert coverage(box, p, cams[:1], camera).visible_by_face.sum() == 0
    grazing = np.stack(
        [look_at(centre + 4.0 * (0.2 * front + side), centre + s * front, 0.0) for s in (0.0, 0.1)]
    )
    vis = visible_views(p, n, grazing, camera)
    assert not vis[face == 2].any() and vis[face == 1].all()


def test_surface_distance_of_known_points():
    box = Box()
    T = box.T_world_box
    local = np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 0.5], [0.7, 0.0, 0.5], [0.0, 0.0, 0.5]])
    d, face = box_surface_distance_m(box, local @ T[:3, :3].T + T[:3, 3])
    assert np.allclose(d, [0.0, 0.0, 0.1, 0.4]) and face[0] == 5 and face[1] == 1


def _camera_file(camera: Pinhole) -> calfile.CameraFile:
    """A calibration file with the true camera and mounting (what calibrate-camera recovers)."""
    return calfile.of_known_mounting(camera, default_T_fixture_camera())


def test_reconstruct_command_writes_the_ply(views, tmp_path):
    import cv2

    images, _, camera, box, T_world_fixture, _, cov_camera = views
    Ad = adjoint(default_T_fixture_camera())  # back to the fixture frame, as the tracker gives it
    cov_fixture = np.einsum("ij,njk,lk->nil", Ad, cov_camera, Ad)
    paths = []
    with open(tmp_path / "poses.jsonl", "w") as fh:
        for i, (img, T) in enumerate(zip(images, T_world_fixture, strict=True)):
            paths.append(tmp_path / f"view_{i}.png")
            cv2.imwrite(str(paths[-1]), img)
            line = {"image": paths[-1].name, "t_ns": 10**12 + i, "T_world_fixture": T.tolist()}
            line["cov_fixture"] = cov_fixture[i].tolist()
            fh.write(json.dumps(line) + "\n")
    calfile.write(tmp_path / "camera.toml", _camera_file(camera))
    args = ["--poses", str(tmp_path / "poses.jsonl"), "--camera", str(tmp_path / "camera.toml")]
    out = tmp_path / "cloud.ply"
    cmd = [sys.executable, "-m", "hybridd", "reconstruct", *map(str, paths), *args]
    pic = tmp_path / "cloud.png"
    r = subprocess.run(
        [*cmd, "--out", str(out), "--picture", str(pic), "--sparse"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert cv2.imread(str(pic)).shape == (360, 1080, 3)
    lines = out.read_text().splitlines()
    n = int(next(x for x in lines if x.startswith("element vertex")).split()[-1])
    assert n > 300 and "points from 7 images" in r.stdout and "1-sigma" in r.stdout  # 518
    pts = np.array([[float(v) for v in x.split()[:3]] for x in lines[11:]])
    d, _ = box_surface_distance_m(box, pts)
    assert np.median(d) < 3e-3  # measured 2.0 mm (3.3 mm RMS): SIFT positions, no refinement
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
