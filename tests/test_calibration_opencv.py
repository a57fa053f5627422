"""Our poses fed to OpenCV's hand-eye solvers: the argument mapping, settled numerically."""

import numpy as np
import pytest

from hybridd.calibration import SensorNoise, calibrate
from hybridd.calibration.opencv import ALL_METHODS, HAND_EYE_METHODS, ROBOT_WORLD_METHODS, opencv_X
from hybridd.calibration.synthetic import perturb, random_stations
from hybridd.geometry import T_from_Rp, T_inv, pose_error

cv2 = pytest.importorskip("cv2")


def _close(T_a, T_b, tol=1e-9) -> bool:
    rot_deg, trans_mm = pose_error(T_a, T_b)
    return bool(np.radians(rot_deg) < tol and trans_mm / 1000 < tol)


@pytest.fixture(scope="module")
def stations():
    return random_stations(10, np.random.default_rng(77))


@pytest.mark.parametrize("name", HAND_EYE_METHODS)
def test_calibrate_hand_eye_returns_the_inverse_of_x(stations, name):
    """gripper2base = T_transmitter_refrx, target2cam = inv(T_beacon_fixture) -> inv(X)."""
    T_g2b = stations.T_transmitter_refrx
    T_t2c = T_inv(stations.T_beacon_fixture)
    R, t = cv2.calibrateHandEye(
        list(T_g2b[:, :3, :3]),
        list(T_g2b[:, :3, 3]),
        list(T_t2c[:, :3, :3]),
        list(T_t2c[:, :3, 3]),
        method=getattr(cv2, f"CALIB_HAND_EYE_{name}"),
    )
    T_cam2gripper = T_from_Rp(R, t.ravel())
    assert _close(T_cam2gripper, T_inv(stations.X_fixture_refrx))
    assert not _close(T_cam2gripper, stations.X_fixture_refrx, 1e-3)


@pytest.mark.parametrize("name", ROBOT_WORLD_METHODS)
def test_calibrate_robot_world_hand_eye_returns_x_and_c(stations, name):
    """world2cam = inv(T_beacon_fixture), base2gripper = inv(T_transmitter_refrx) -> X, C."""
    T_w2c = T_inv(stations.T_beacon_fixture)
    T_b2g = T_inv(stations.T_transmitter_refrx)
    R_bw, t_bw, R_gc, t_gc = cv2.calibrateRobotWorldHandEye(
        list(T_w2c[:, :3, :3]),
        list(T_w2c[:, :3, 3]),
        list(T_b2g[:, :3, :3]),
        list(T_b2g[:, :3, 3]),
        method=getattr(cv2, f"CALIB_ROBOT_WORLD_HAND_EYE_{name}"),
    )
    assert _close(T_from_Rp(R_gc, t_gc.ravel()), stations.X_fixture_refrx)
    assert _close(T_from_Rp(R_bw, t_bw.ravel()), stations.C_beacon_transmitter)


@pytest.mark.parametrize("name", ALL_METHODS)
def test_every_opencv_method_agrees_with_ours_on_noise_free_data(stations, name):
    ours = calibrate(
        stations.T_beacon_fixture,
        stations.T_transmitter_refrx,
        laser=SensorNoise(0.05, 0.1),
        magnetic=SensorNoise(0.2, 0.8),
    )
    theirs = opencv_X(stations.T_beacon_fixture, stations.T_transmitter_refrx, name)
    assert _close(ours.X_fixture_refrx, theirs)


def test_ours_beats_opencv_on_noisy_stations():
    """A small version of bench/calibration.py row (b): weighting pays where sensors differ.

    The rotation gain is clear in 30 trials; in translation every method is
    near the same bound (the magnetic noise), so ours must only not be worse.
    """
    rng = np.random.default_rng(123)
    laser, magnetic = SensorNoise(0.01, 0.05), SensorNoise(0.15, 0.8)
    errs = {m: [] for m in ("hybridd", *ALL_METHODS)}
    for _ in range(30):
        st = random_stations(10, rng)
        T_bf = perturb(st.T_beacon_fixture, laser.rot_deg, laser.trans_mm, rng)
        T_tr = perturb(st.T_transmitter_refrx, magnetic.rot_deg, magnetic.trans_mm, rng)
        X = calibrate(T_bf, T_tr, laser=laser, magnetic=magnetic).X_fixture_refrx
        errs["hybridd"].append(pose_error(X, st.X_fixture_refrx))
        for m in ALL_METHODS:
            errs[m].append(pose_error(opencv_X(T_bf, T_tr, m), st.X_fixture_refrx))
    med = {m: np.median(v, axis=0) for m, v in errs.items()}
    for m in ALL_METHODS:
        assert med["hybridd"][0] < med[m][0], (m, med)
        assert med["hybridd"][1] < 1.05 * med[m][1], (m, med)
