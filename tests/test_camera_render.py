"""The test-scene renderer: what it draws is where the camera model says it is."""

from __future__ import annotations

import numpy as np
import pytest

from hybridd.camera.pinhole import Pinhole
from hybridd.camera.render import render
from hybridd.camera.scene import Box, Scene
from hybridd.camera.synthetic import look_at
from hybridd.camera.target import find_corners

pytest.importorskip("cv2")

CAMERA = Pinhole.default()


@pytest.fixture(scope="module")
def rays():
    return CAMERA.pixel_rays(3)


def _board_world(scene: Scene) -> np.ndarray:
    T = scene.board.T_world_target
    return scene.board.corners_target_m() @ T[:3, :3].T + T[:3, 3]


def test_pixel_rays_invert_the_projection():
    rays = CAMERA.pixel_rays(1)
    pts = rays[::40, ::40].reshape(-1, 3) * 2.0  # points 2 m out along each ray
    uv = CAMERA.project(pts, np.eye(4))
    v, u = np.mgrid[0 : CAMERA.height_px : 40, 0 : CAMERA.width_px : 40]
    assert np.abs(uv - np.column_stack([u.ravel(), v.ravel()])).max() < 1e-4


@pytest.mark.parametrize(
    ("eye", "roll_deg"),
    [((0.20, 0.05, 0.70), 0.0), ((-0.15, 0.40, 0.55), 180.0), ((0.55, 0.10, 0.60), 75.0)],
)
def test_rendered_corners_are_where_the_model_projects_them(rays, eye, roll_deg):
    scene = Scene()
    centre = _board_world(scene).mean(axis=0)
    T_world_camera = look_at(np.array(eye), centre, np.radians(roll_deg))
    img = render(scene, CAMERA, T_world_camera, rng=np.random.default_rng(1), rays_camera=rays)
    assert img.shape == (480, 640) and img.dtype == np.uint8
    corners = find_corners(img, scene.board)
    assert corners is not None
    err = corners - CAMERA.project(_board_world(scene), T_world_camera)
    # right order (corner 0 first, whatever the roll) and sub-pixel accurate: measured
    # 0.03-0.10 px RMS (oblique views are the worst: cornerSubPix on foreshortened squares)
    assert np.sqrt(np.mean(err**2)) < 0.15
    assert np.abs(err).max() < 0.4


def test_box_covers_exactly_its_silhouette(rays):
    import cv2

    box = Box.textured(seed=3)
    T_world_camera = look_at(np.array([-2.2, -1.8, 1.7]), np.array([1.2, 0.9, 0.5]), 0.0)
    bare = render(Scene(), CAMERA, T_world_camera, noise_grey=0, rays_camera=rays)
    boxed = render(Scene(box=box), CAMERA, T_world_camera, noise_grey=0, rays_camera=rays)
    sx, sy, sz = box.size_m
    c = np.array([[x, y, z] for x in (-sx / 2, sx / 2) for y in (-sy / 2, sy / 2) for z in (0, sz)])
    corners_world = c @ box.T_world_box[:3, :3].T + box.T_world_box[:3, 3]
    uv = CAMERA.project(corners_world, T_world_camera)
    hull = cv2.convexHull(uv.astype(np.float32))
    inside = np.zeros(bare.shape, np.uint8)
    cv2.fillConvexPoly(inside, np.rint(hull).astype(np.int32), 1)
    edge = cv2.dilate(inside, np.ones((5, 5), np.uint8)) - cv2.erode(inside, np.ones((5, 5)))
    changed = boxed != bare
    interior = (inside == 1) & (edge == 0)
    outside = (inside == 0) & (edge == 0)
    assert changed[interior].mean() > 0.95  # the box is drawn over its whole silhouette
    assert not changed[outside].any()  # and nowhere else
    assert boxed[interior].std() > 20  # textured: matchable features
