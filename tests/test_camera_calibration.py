"""Camera calibration on rendered data: intrinsics, T_fixture_camera by AX = ZB, errors, file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hybridd.calibration.noise import SensorNoise
from hybridd.camera import calfile
from hybridd.camera.errors import NoTargetError, PosesFileError, TooFewImagesError
from hybridd.camera.extrinsics import calibrate_fixture_camera
from hybridd.camera.pipeline import calibrate_camera
from hybridd.camera.poses import poses_for, read_poses
from hybridd.camera.synthetic import calibration_sequence, default_T_fixture_camera
from hybridd.geometry.chain import A_refrx_motion, B_fixture_motion, handeye_defect
from hybridd.geometry.metrics import pose_error
from hybridd.geometry.se3 import T_inv

pytest.importorskip("cv2")


@pytest.fixture(scope="module")
def seq():
    """20 stations around the board, the laser's still-station noise on the fixture poses."""
    return calibration_sequence(20, seed=0)


@pytest.fixture(scope="module")
def result(seq):
    return calibrate_camera(
        list(zip(seq.names, seq.images, strict=True)),
        seq.T_world_fixture,
        seq.t_ns,
        seq.scene.board,
        fixture_noise=seq.cov_fixture,
    )


def _T_camera_target_true(seq) -> np.ndarray:
    return T_inv(seq.T_world_camera) @ seq.scene.board.T_world_target


def test_frame_mapping_is_exact_on_noise_free_poses(seq):
    """Camera pose in the target frame plays T_transmitter_refrx: X = T_fixture_camera exactly."""
    T_ct = _T_camera_target_true(seq)
    r = calibrate_fixture_camera(seq.T_world_fixture_true, T_ct, method="weighted")
    rot, trans = pose_error(r.X_fixture_refrx, seq.T_fixture_camera)
    assert rot < 1e-9 and trans < 1e-9
    rot, trans = pose_error(r.C_beacon_transmitter, seq.scene.board.T_world_target)
    assert rot < 1e-9 and trans < 1e-9
    # and the AX = XB form of the seed paper's eq. (5): fixture motion B, camera motion A
    T_tc = T_inv(T_ct)
    for a, b in ((0, 1), (3, 7), (5, 19)):
        B = B_fixture_motion(seq.T_world_fixture_true[a], seq.T_world_fixture_true[b])
        A = A_refrx_motion(T_tc[a], T_tc[b])
        assert np.abs(handeye_defect(B, A, seq.T_fixture_camera)).max() < 1e-12
        assert np.abs(handeye_defect(B, A, T_inv(seq.T_fixture_camera))).max() > 1e-3


def test_intrinsics_within_half_a_percent(seq, result):
    K, K0 = result.camera.K_px, seq.camera.K_px
    est = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
    true = np.array([K0[0, 0], K0[1, 1], K0[0, 2], K0[1, 2]])
    rel = np.abs(est / true - 1)
    assert rel.max() < 0.005, rel  # measured: 0.06 % at most
    assert abs(result.camera.dist[0] - seq.camera.dist[0]) < 0.005
    assert result.intrinsics.rms_px < 0.15


def test_T_fixture_camera_within_0p2_deg_and_1_mm(seq, result):
    rot, trans = pose_error(result.T_fixture_camera, seq.T_fixture_camera)
    assert rot < 0.2 and trans < 1.0, (rot, trans)  # measured: 0.013 deg, 0.35 mm
    rot, trans = pose_error(result.T_frame_target, seq.scene.board.T_world_target)
    assert rot < 0.2 and trans < 2.0
    assert result.handeye.used.all() and not result.handeye.outlier.any()
    assert result.names == seq.names and result.no_target == ()
    # the stated accuracy is honest to within a factor of a few
    assert result.handeye.sigma_trans_mm > trans / 4


def test_images_without_the_target_are_named_and_set_aside(seq):
    blank = np.full_like(seq.images[0], 115)
    images = list(zip(seq.names, seq.images, strict=True))[:8]
    images[2] = ("floor_only.png", blank)
    r = calibrate_camera(
        images,
        seq.T_world_fixture[:8],
        seq.t_ns[:8],
        seq.scene.board,
        fixture_noise=SensorNoise(0.02, 0.05),
    )
    assert r.no_target == ("floor_only.png",)
    assert "floor_only.png" not in r.names and len(r.names) == 7
    images = [(f"blank_{i}.png", blank) for i in range(3)] + images[3:7]
    with pytest.raises(NoTargetError, match=r"blank_0\.png, blank_1\.png, blank_2\.png"):
        calibrate_camera(images, seq.T_world_fixture[:7], seq.t_ns[:7], seq.scene.board)


def test_too_few_images_is_an_error_naming_them(seq):
    images = list(zip(seq.names, seq.images, strict=True))[:4]
    with pytest.raises(TooFewImagesError, match=r"4 image\(s\) given \(cam_000\.png.*cam_003"):
        calibrate_camera(images, seq.T_world_fixture[:4], seq.t_ns[:4], seq.scene.board)


def test_poses_file_errors_name_the_file_line_and_image(tmp_path):
    T = np.eye(4).tolist()
    path = tmp_path / "poses.jsonl"
    path.write_text(
        json.dumps({"image": "a.png", "t_ns": 1, "T_world_fixture": T})
        + "\n"
        + json.dumps({"image": "b.png", "T_world_fixture": T})
        + "\n"
    )
    with pytest.raises(PosesFileError, match=r"poses\.jsonl:2: image 'b\.png' has no time stamp"):
        read_poses(path)
    path.write_text(json.dumps({"image": "a.png", "t_ns": 1, "T_world_fixture": T}) + "\n")
    poses = read_poses(path)
    with pytest.raises(
        PosesFileError,
        match=r"2 image\(s\) have no pose and time stamp in \S*poses\.jsonl: \S*c\.png, \S*d\.png",
    ):
        poses_for([tmp_path / "a.png", tmp_path / "c.png", tmp_path / "d.png"], poses, path)
    path.write_text(json.dumps({"image": "a.png", "t_ns": 1, "T_world_fixture": [[1, 2]]}) + "\n")
    with pytest.raises(PosesFileError, match=r"poses\.jsonl:1: T_world_fixture .* not a rigid"):
        read_poses(path)


def test_calibration_file_round_trips(result, tmp_path):
    cf = calfile.CameraFile.from_calibration(result, date_utc="2026-01-01T00:00:00Z")
    calfile.write(tmp_path / "cam.toml", cf)
    back = calfile.read(tmp_path / "cam.toml")
    assert np.array_equal(back.camera.K_px, result.camera.K_px)
    assert np.array_equal(back.camera.dist, result.camera.dist)
    rot, trans = pose_error(back.T_fixture_camera, result.T_fixture_camera)
    assert rot < 1e-6 and trans < 1e-9
    assert back.names == result.names and np.array_equal(back.t_ns, result.t_ns)
    assert np.array_equal(back.residual_trans_mm, result.handeye.residual_trans_mm)
    assert back.pattern == (9, 6) and back.target_frame == "world"
    assert np.allclose(back.cov, result.handeye.cov_X)


def test_default_mounting_is_a_plausible_camera():
    X = default_T_fixture_camera()
    assert 0.05 < np.linalg.norm(X[:3, 3]) < 0.2


def test_pnp_covariance_matches_the_scatter_of_solve_pnp():
    """The weight of a camera pose is right: its frame (camera, right perturbation) and size."""
    from hybridd.camera.extrinsics import pnp_covariance
    from hybridd.camera.intrinsics import solve_pnp
    from hybridd.camera.pinhole import Pinhole
    from hybridd.camera.scene import Chessboard
    from hybridd.camera.synthetic import look_at
    from hybridd.geometry.se3 import se3_log

    camera, board = Pinhole.default(), Chessboard()
    T_target_camera = T_inv(board.T_world_target) @ look_at(
        np.array([0.4, 0.3, 0.6]), np.array([0.16, 0.1, 0.0]), 0.4
    )
    uv = camera.project(board.corners_target_m(), T_target_camera)
    rng = np.random.default_rng(5)
    sigma_px = 0.3
    xi = np.array(
        [
            se3_log(
                T_inv(T_target_camera)
                @ T_inv(solve_pnp(uv + rng.normal(scale=sigma_px, size=uv.shape), board, camera))
            )
            for _ in range(300)
        ]
    )
    cov = pnp_covariance(camera, board, T_target_camera, sigma_px)
    ratio = np.diag(np.cov(xi.T)) / np.diag(cov)
    assert np.all((ratio > 0.75) & (ratio < 1.3)), ratio


def test_a_receiver_calibration_given_for_a_camera_says_so():
    receiver = Path(__file__).parents[1] / "config" / "calibration" / "worker1.toml"
    with pytest.raises(ValueError, match=r"not a camera calibration .*receiver calibration"):
        calfile.loads(receiver.read_text())
