"""Errors against truth, phases, summaries and NEES on synthetic cases with known answers."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hybridd.emulator.offline import T0_NS
from hybridd.emulator.scenario import Outage, Scenario
from hybridd.evaluation.metrics import (
    NEES_BAND_6,
    error_series,
    errors_against_truth,
    in_band,
    nees,
    outage_end_stats,
    outage_ends,
    phase_stats,
    phases,
    stat,
)
from hybridd.evaluation.truth import truth_bodies
from hybridd.fusion.estimator import EstimatorConfig
from hybridd.fusion.observations import PoseEstimate
from hybridd.geometry.fixture import FixtureGeometry

HEADER = {"t0_ns": T0_NS}


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return Scenario("default", seconds=30.0, seed=1)


def config(scenario) -> EstimatorConfig:
    return EstimatorConfig(
        X_fixture_refrx=scenario.site.X_fixture_refrx,
        fixture=FixtureGeometry(scenario.fixture_pts_m, (1, 2, 3)),
    )


def test_nees_band_is_the_two_sided_95_percent_chi2_band_for_6_dof():
    assert pytest.approx((1.237, 14.449), abs=1e-3) == NEES_BAND_6


def test_phases_follow_the_truth_pt_status(scenario):
    o = scenario.outages[0]
    p = scenario.partials[0]
    t = np.array([1.0, (p.start_s + p.end_s) / 2, p.end_s + 0.05, o.start_s + 0.1, o.end_s + 0.02])
    t = np.append(t, o.end_s + 0.15)
    assert list(phases(scenario, t)) == [
        "visible",
        "partial",
        "reacquire",
        "outage",
        "reacquire",
        "visible",
    ]


def test_known_errors_are_measured_exactly_at_each_pose_time(scenario):
    cfg = config(scenario)
    t_s = np.arange(0.5, 25.0, 0.0137)
    truth = scenario.body(t_s)
    d_rot = np.array([0.0, 0.0, 0.01])  # rad, world frame
    d_pos = np.array([0.001, -0.002, 0.002])  # m: 3 mm
    cov = np.diag([0.01**2] * 3 + [0.001**2] * 3)
    poses = []
    for name, key in truth_bodies(cfg).items():
        for t, T in zip(t_s, truth[key], strict=True):
            R_est = Rotation.from_rotvec(-d_rot).as_matrix() @ T[:3, :3]  # R_true = Exp(d) R_est
            poses.append(
                PoseEstimate(
                    "worker",
                    name,
                    T0_NS + round(t * 1e9),
                    R_est,
                    T[:3, 3] - d_pos,
                    np.zeros(3),
                    np.zeros(3),
                    cov,
                    "laser",
                    0.0,
                    True,
                )
            )
    poses.reverse()  # publication order does not matter
    err = errors_against_truth(poses, scenario, HEADER, cfg)
    assert set(err) == {"head", "left_hand", "right_hand"}
    for s in err.values():
        np.testing.assert_allclose(
            s.err_rot_rad, np.broadcast_to(d_rot, s.err_rot_rad.shape), atol=1e-8
        )
        np.testing.assert_allclose(
            s.err_pos_m, np.broadcast_to(d_pos, s.err_pos_m.shape), atol=1e-8
        )
        np.testing.assert_allclose(s.pos_mm, 3.0, atol=1e-6)
        np.testing.assert_allclose(s.rot_deg, np.degrees(0.01), atol=1e-6)
        # e^T P^-1 e = 1 (rotation) + (1 + 4 + 4) (position)
        np.testing.assert_allclose(nees(s), 10.0, rtol=1e-6)
        assert in_band(nees(s)) == 1.0
        pos, rot = phase_stats([s], "visible")
        assert pos.rms == pytest.approx(3.0, abs=1e-6) and rot.p95 == pytest.approx(0.573, abs=1e-3)
        assert pos.n == int(np.sum(s.phase == "visible")) > 1000


def test_nees_outside_the_band_when_the_covariance_is_too_small():
    n = 5
    err = error_series(
        "c",
        np.arange(n) * 0.1,
        np.broadcast_to(np.eye(4), (n, 4, 4)),
        _translate(np.full((n, 3), 0.01)),
        np.broadcast_to(np.eye(6) * 1e-6, (n, 6, 6)),
        np.ones(n, bool),
        np.full(n, "visible"),
    )
    np.testing.assert_allclose(nees(err), 3 * 0.01**2 / 1e-6)  # 300: overconfident
    assert in_band(nees(err)) == 0.0


def test_stat_rms_and_p95():
    s = stat(np.arange(1, 101, dtype=float))
    assert s.rms == pytest.approx(np.sqrt(np.mean(np.arange(1, 101) ** 2)))
    assert s.p95 == pytest.approx(95.05)
    assert s.n == 100
    assert np.isnan(stat(np.array([])).rms)


def test_outage_end_window_is_the_last_50_ms():
    t = np.arange(0.0, 10.0, 0.01)
    err_pos = np.zeros((len(t), 3))
    err_pos[:, 0] = t * 1e-3  # error in mm equals the time in s
    s = error_series(
        "c",
        t,
        np.broadcast_to(np.eye(4), (len(t), 4, 4)),
        _translate(err_pos),
        np.broadcast_to(np.eye(6), (len(t), 6, 6)),
        np.ones(len(t), bool),
        np.full(len(t), "x"),
    )
    e = outage_ends(s, [Outage(2.0, 2.5), Outage(4.0, 9.0)])
    assert [x.length_s for x in e] == [0.5, 5.0]
    np.testing.assert_allclose(e[0].pos_mm, [2.45, 2.46, 2.47, 2.48, 2.49], atol=1e-9)
    assert e[1].mean_pos_mm == pytest.approx(8.97, abs=1e-9)
    pos, _ = outage_end_stats(e, 0.5)
    assert pos.n == 5 and pos.rms == pytest.approx(np.sqrt(np.mean(e[0].pos_mm ** 2)))


def _translate(p: np.ndarray) -> np.ndarray:
    T = np.broadcast_to(np.eye(4), (len(p), 4, 4)).copy()
    T[:, :3, 3] = p
    return T
