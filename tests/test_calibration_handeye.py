"""Precalibration solver: exactness, clear errors on degenerate input, outliers, consistency."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hybridd.calibration import (
    METHODS,
    CalibrationError,
    DegenerateMotionError,
    InvalidPoseError,
    SensorNoise,
    TooFewStationsError,
    calibrate,
)
from hybridd.calibration.synthetic import gross_error, perturb, random_stations
from hybridd.geometry import T_from_Rp, T_inv, pose_error, se3_log

LASER = SensorNoise(rot_deg=0.05, trans_mm=0.1)
MAGNETIC = SensorNoise(rot_deg=0.2, trans_mm=0.8)


@pytest.mark.parametrize("pairs", ["all", "consecutive"])
@pytest.mark.parametrize("method", METHODS)
def test_noise_free_x_recovered_by_every_method(method, pairs):
    st = random_stations(8, np.random.default_rng(11))
    r = calibrate(
        st.T_beacon_fixture,
        st.T_transmitter_refrx,
        laser=LASER,
        magnetic=MAGNETIC,
        method=method,
        pairs=pairs,
    )
    rot_deg, trans_mm = pose_error(r.X_fixture_refrx, st.X_fixture_refrx)
    assert np.radians(rot_deg) < 1e-9 and trans_mm / 1000 < 1e-9
    rot_deg, trans_mm = pose_error(r.C_beacon_transmitter, st.C_beacon_transmitter)
    assert np.radians(rot_deg) < 1e-9 and trans_mm / 1000 < 1e-9
    assert not r.outlier.any() and r.used.all()
    assert r.method == method and r.pairs == pairs
    assert np.all(r.residual_trans_mm < 1e-6)


def test_three_stations_are_enough():
    st = random_stations(3, np.random.default_rng(5))
    r = calibrate(st.T_beacon_fixture, st.T_transmitter_refrx, laser=LASER, magnetic=MAGNETIC)
    assert pose_error(r.X_fixture_refrx, st.X_fixture_refrx)[1] < 1e-6


def _planar(n, rng):
    """Rotations about the vertical only, translations in the floor plane."""
    ang = np.radians(rng.uniform(-90, 90, n))
    R = Rotation.from_euler("z", ang[:, None]).as_matrix()
    p = np.column_stack([rng.uniform(-0.3, 0.3, (n, 2)), np.full(n, 0.2)])
    st = random_stations(n, rng)
    T_tr = T_from_Rp(R, p)
    return st.C_beacon_transmitter @ T_tr @ T_inv(st.X_fixture_refrx), T_tr


def test_degenerate_input_gives_a_clear_error():
    rng = np.random.default_rng(3)
    st = random_stations(6, rng)
    Tb, Ta = st.T_beacon_fixture, st.T_transmitter_refrx
    with pytest.raises(TooFewStationsError, match="at least 3"):
        calibrate(Tb[:2], Ta[:2])
    bad = Tb.copy()
    bad[2, 0, 1] = np.nan
    with pytest.raises(InvalidPoseError, match=r"station 2.*NaN"):
        calibrate(bad, Ta)
    bad = Ta.copy()
    bad[4, :3, :3] *= 1.01
    with pytest.raises(InvalidPoseError, match=r"station 4.*not rigid"):
        calibrate(Tb, bad)
    with pytest.raises(InvalidPoseError, match="one of each"):
        calibrate(Tb, Ta[:5])
    # all rotations about parallel axes (a turntable), with heights varied
    R = Rotation.from_rotvec(np.outer(np.radians([0, 30, 60, 100, 140, 200]), [0.3, 0.4, 0.87]))
    T_tr = T_from_Rp(R.as_matrix(), rng.uniform(-0.3, 0.3, (6, 3)))
    T_bf = st.C_beacon_transmitter @ T_tr @ T_inv(st.X_fixture_refrx)
    with pytest.raises(DegenerateMotionError, match="add a rotation about another axis"):
        calibrate(T_bf, T_tr)
    # planar motion: translation along the axis unobservable
    with pytest.raises(DegenerateMotionError, match="planar"):
        calibrate(*_planar(6, rng))
    # small rotations only
    small = random_stations(6, rng, angle_deg=(1.0, 4.0))
    with pytest.raises(DegenerateMotionError, match="at least 20 degrees"):
        calibrate(small.T_beacon_fixture, small.T_transmitter_refrx)
    # every CalibrationError is a ValueError, and nothing silently returns identity or NaN
    assert issubclass(CalibrationError, ValueError)


@pytest.mark.parametrize("method", ["park_martin", "andreff", "daniilidis", "weighted"])
def test_degenerate_errors_hold_for_every_method(method):
    rng = np.random.default_rng(8)
    with pytest.raises(DegenerateMotionError):
        calibrate(*_planar(6, rng), method=method)


def test_outlier_stations_are_flagged_and_do_not_spoil_x():
    rng = np.random.default_rng(21)
    a_noise = SensorNoise(0.1, 0.1)
    flagged_right, errs = 0, []
    for _ in range(20):
        st = random_stations(10, rng)
        T_bf = perturb(st.T_beacon_fixture, 0.1, 0.1, rng)
        T_tr = perturb(st.T_transmitter_refrx, 0.1, 0.1, rng)
        bad = rng.choice(10, size=2, replace=False)
        for i in bad:
            T_tr[i] = gross_error(T_tr[i], rng)
        r = calibrate(T_bf, T_tr, laser=a_noise, magnetic=a_noise)
        expect = np.zeros(10, bool)
        expect[bad] = True
        flagged_right += np.array_equal(r.outlier, expect) and np.array_equal(r.used, ~expect)
        errs.append(pose_error(r.X_fixture_refrx, st.X_fixture_refrx))
    assert flagged_right >= 19
    med = np.median(errs, axis=0)
    assert med[0] < 0.12 and med[1] < 0.4  # clean figures are about 0.07 deg / 0.17 mm
    # without the robust stage, the same outliers ruin the fit
    r_w = calibrate(T_bf, T_tr, laser=a_noise, magnetic=a_noise, method="weighted")
    assert pose_error(r_w.X_fixture_refrx, st.X_fixture_refrx)[0] > 3 * errs[-1][0]


def test_covariance_is_consistent_nees():
    """Errors of X against its 6x6 covariance over many noisy trials: mean NEES near 6."""
    rng = np.random.default_rng(5)
    st = random_stations(10, rng)
    nees, sig = [], []
    for _ in range(300):
        T_bf = perturb(st.T_beacon_fixture, LASER.rot_deg, LASER.trans_mm, rng)
        T_tr = perturb(st.T_transmitter_refrx, MAGNETIC.rot_deg, MAGNETIC.trans_mm, rng)
        r = calibrate(T_bf, T_tr, laser=LASER, magnetic=MAGNETIC)
        xi = se3_log(T_inv(r.X_fixture_refrx) @ st.X_fixture_refrx)  # X_true = X @ exp(xi)
        nees.append(xi @ np.linalg.solve(r.cov_X, xi))
        sig.append((r.sigma_rot_deg, r.sigma_trans_mm))
    nees = np.array(nees)
    assert 5.4 < nees.mean() < 6.6, nees.mean()
    assert np.mean(nees > 22.46) < 0.01
    assert r.sigma_rot_deg > 0 and r.sigma_trans_mm > 0
    assert r.chi2 > 0 and r.dof == 6 * 10 - 12


def test_noise_not_given_scales_the_covariance():
    rng = np.random.default_rng(9)
    st = random_stations(10, rng)
    T_bf = perturb(st.T_beacon_fixture, 0.5, 2.0, rng)  # ten times the typical figures
    T_tr = perturb(st.T_transmitter_refrx, 2.0, 8.0, rng)
    r = calibrate(T_bf, T_tr)
    told = calibrate(T_bf, T_tr, laser=SensorNoise(0.5, 2.0), magnetic=SensorNoise(2.0, 8.0))
    assert r.covariance_scaled and not told.covariance_scaled
    assert not r.outlier.any()
    assert 0.4 < r.sigma_rot_deg / told.sigma_rot_deg < 2.5


def test_per_station_covariances_are_accepted():
    rng = np.random.default_rng(10)
    st = random_stations(6, rng)
    cov_f = np.broadcast_to(LASER.cov(), (6, 6, 6)).copy()
    r = calibrate(st.T_beacon_fixture, st.T_transmitter_refrx, laser=cov_f, magnetic=MAGNETIC.cov())
    assert pose_error(r.X_fixture_refrx, st.X_fixture_refrx)[1] < 1e-6
    with pytest.raises(ValueError):
        calibrate(st.T_beacon_fixture, st.T_transmitter_refrx, laser=np.zeros((6, 6)))


@pytest.mark.parametrize("start", ["park_martin", "andreff", "daniilidis"])
def test_every_closed_form_can_start_the_fit(start):
    rng = np.random.default_rng(31)
    st = random_stations(10, rng)
    T_bf = perturb(st.T_beacon_fixture, LASER.rot_deg, LASER.trans_mm, rng)
    T_tr = perturb(st.T_transmitter_refrx, MAGNETIC.rot_deg, MAGNETIC.trans_mm, rng)
    ref = calibrate(T_bf, T_tr, laser=LASER, magnetic=MAGNETIC)
    r = calibrate(T_bf, T_tr, laser=LASER, magnetic=MAGNETIC, start=start, pairs="consecutive")
    np.testing.assert_allclose(r.X_fixture_refrx, ref.X_fixture_refrx, atol=1e-9)
