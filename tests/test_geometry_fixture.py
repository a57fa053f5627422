"""Fixture frame and PT registration, checked against the emulator's noisy transponders."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from hybridd.emulator.measurements import sample_laser
from hybridd.emulator.scenario import LASER_SIGMA_M, Scenario
from hybridd.geometry import (
    FixtureGeometry,
    T_from_Rp,
    T_inv,
    TooFewTranspondersError,
    se3_log,
)
from hybridd.geometry.fixture import circumcentre


@pytest.fixture(scope="module")
def walk() -> Scenario:
    return Scenario("default", seconds=100.0, seed=1)


def test_from_measured_builds_the_circumcentre_frame():
    rng = np.random.default_rng(0)
    pts_fixture = np.array(
        [[0.09, 0.0, 0.0], [-0.05, 0.07, 0.0], [-0.03, -0.08, 0.0], [0.0, 0.0, 0.04]]
    )
    T_any = T_from_Rp(Rotation.random(rng=rng).as_matrix(), [1.0, -2.0, 0.5])
    measured = pts_fixture @ T_any[:3, :3].T + T_any[:3, 3]
    geo, T_any_fixture = FixtureGeometry.from_measured(measured, ids=[11, 12, 13, 14])
    p1, p2, p3 = geo.pts_fixture_m[:3]
    # origin equidistant from the first three, x toward PT 1, z the plane's normal
    r = np.linalg.norm(geo.pts_fixture_m[:3], axis=1)
    np.testing.assert_allclose(r, r[0], atol=1e-12)
    np.testing.assert_allclose(p1[1:], 0.0, atol=1e-12)
    assert p1[0] > 0
    np.testing.assert_allclose(geo.pts_fixture_m[:3, 2], 0.0, atol=1e-12)
    n = np.cross(p2 - p1, p3 - p1)
    assert n[2] > 0 and np.allclose(n[:2], 0.0, atol=1e-12)
    assert np.isclose(np.linalg.det(T_any_fixture[:3, :3]), 1.0)
    np.testing.assert_allclose(
        geo.pts_fixture_m @ T_any_fixture[:3, :3].T + T_any_fixture[:3, 3], measured, atol=1e-12
    )
    np.testing.assert_allclose(circumcentre(*measured[:3]), T_any_fixture[:3, 3], atol=1e-12)
    assert geo.ids == (11, 12, 13, 14)


def test_emulator_fixture_is_its_own_circumcentre_frame(walk):
    geo, T = FixtureGeometry.from_measured(walk.fixture_pts_m)
    np.testing.assert_allclose(T, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(geo.pts_fixture_m, walk.fixture_pts_m, atol=1e-12)


def test_noise_free_registration_is_exact(walk):
    t = np.linspace(0.0, 90.0, 50)
    geo = FixtureGeometry(walk.fixture_pts_m, (1, 2, 3))
    T_true = T_inv(walk.site.T_world_beacon) @ walk.body(t)["fixture"]
    for k, pts in enumerate(walk.pts_beacon_m(t)):
        fix = geo.register(pts)
        np.testing.assert_allclose(fix.T_beacon_fixture, T_true[k], atol=1e-9)
        assert fix.rms_m < 1e-9 and fix.consistent and fix.n_visible == 3


def test_registration_error_matches_its_covariance_nees(walk):
    """Emulator PTs with 0.2 mm noise: the 6-D NEES averages 6, the chi-square stat averages 3."""
    rng = np.random.default_rng(42)
    t = np.linspace(0.0, 95.0, 2000)
    block = sample_laser(walk, t, rng)
    geo = FixtureGeometry(walk.fixture_pts_m, (1, 2, 3))
    T_true = T_inv(walk.site.T_world_beacon) @ walk.body(t)["fixture"]
    nees, stats, flagged = [], [], 0
    for k in range(len(t)):
        fix = geo.register(block.pts_m[k], sigma_m=LASER_SIGMA_M)
        xi = se3_log(T_inv(T_true[k]) @ fix.T_beacon_fixture)  # right perturbation, fixture frame
        nees.append(xi @ np.linalg.solve(fix.cov_fixture, xi))
        stats.append(fix.chi2)
        flagged += not fix.consistent
    nees = np.array(nees)
    assert 5.7 < nees.mean() < 6.3
    assert np.mean(nees > chi2.ppf(0.99, 6)) < 0.02
    assert 2.8 < np.mean(stats) < 3.2
    assert flagged <= 10  # 0.1 % expected


def test_covariance_from_geometry_equilateral_decouples():
    geo = FixtureGeometry(Scenario("default", seconds=1.0).fixture_pts_m, (1, 2, 3))
    cov = geo.covariance(sigma_m=0.0002)
    r = 0.2 / np.sqrt(3)
    # translation sigma^2/3 per axis; rotation about z sigma^2/(3 r^2), about x, y twice that
    np.testing.assert_allclose(np.diag(cov)[3:], 0.0002**2 / 3, rtol=1e-12)
    np.testing.assert_allclose(cov[2, 2], 0.0002**2 / (3 * r**2), rtol=1e-12)
    np.testing.assert_allclose(cov[0, 0], 2 * 0.0002**2 / (3 * r**2), rtol=1e-12)
    np.testing.assert_allclose(cov[:3, 3:], 0.0, atol=1e-20)


def test_moved_pt_is_flagged_and_two_pts_give_no_pose():
    pts = np.array([[0.1, 0.0, 0.0], [-0.04, 0.09, 0.0], [-0.05, -0.07, 0.0], [0.0, 0.02, 0.05]])
    geo = FixtureGeometry(pts, (1, 2, 3, 4))
    T = T_from_Rp(Rotation.from_rotvec([0.3, 0.1, -0.2]).as_matrix(), [20.0, 5.0, 1.0])
    q = pts @ T[:3, :3].T + T[:3, 3]
    moved = q.copy()
    moved[3] += [0.002, 0.0, 0.0]  # a PT knocked 2 mm
    fix = geo.register(moved)
    assert not fix.consistent and fix.chi2 > fix.chi2_limit and fix.dof == 6
    # a mirrored set (two PTs swapped on a scalene fixture) does not fit either
    swapped = q[[1, 0, 2, 3]]
    assert not geo.register(swapped).consistent
    # three of four: still a pose, no redundancy beyond the 3 distances
    fix3 = geo.register(q, np.array([True, True, False, True]))
    np.testing.assert_allclose(fix3.T_beacon_fixture, T, atol=1e-9)
    assert fix3.ids_used == (1, 2, 4) and fix3.dof == 3
    with pytest.raises(TooFewTranspondersError, match="2 PT"):
        geo.register(q, np.array([True, False, False, True]))
    nan_q = q.copy()
    nan_q[:2] = np.nan
    with pytest.raises(TooFewTranspondersError):
        geo.register(nan_q)
