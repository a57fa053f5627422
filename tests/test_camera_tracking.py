"""The camera's world pose at image stamps, from the fixture's pose stream on the default walk."""

from __future__ import annotations

import numpy as np
import pytest

from hybridd.camera.synthetic import default_T_fixture_camera
from hybridd.camera.tracking import camera_poses
from hybridd.emulator.scenario import Scenario
from hybridd.geometry.metrics import pose_error


def test_camera_pose_at_image_stamps_follows_the_walk():
    sc = Scenario("default", seconds=20.0, seed=1)
    X = default_T_fixture_camera()
    t_stream_s = np.arange(0.0, 20.0, 0.01)  # the tracker's poses at 100 Hz
    T_wf = sc.body(t_stream_s)["fixture"]
    t_ns = (t_stream_s * 1e9).astype(np.int64)
    rng = np.random.default_rng(3)
    t_img_s = np.sort(rng.uniform(1.0, 19.0, size=30))  # images at arbitrary instants
    T_wc = camera_poses((t_img_s * 1e9).astype(np.int64), t_ns, T_wf, X)
    rot, trans = pose_error(T_wc, sc.body(t_img_s)["fixture"] @ X)
    # interpolating 10 ms samples of a walking head: measured 0.007 deg / 0.15 mm at most
    assert rot.max() < 0.02 and trans.max() < 0.3


def test_images_outside_the_stream_or_in_a_gap_are_named():
    t = np.array([0, 10, 20, 200, 210], dtype=np.int64) * 1_000_000
    T = np.broadcast_to(np.eye(4), (5, 4, 4))
    X = default_T_fixture_camera()
    assert np.allclose(camera_poses([5_000_000], t, T, X)[0], X)
    with pytest.raises(ValueError, match=r"2 image\(s\).*: b\.png, c\.png"):
        camera_poses(
            [5_000_000, 100_000_000, 300_000_000], t, T, X, names=["a.png", "b.png", "c.png"]
        )
