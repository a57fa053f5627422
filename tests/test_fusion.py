"""The estimator: its algebra, gating, time order, reacquisition and determinism."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise
from scipy.spatial.transform import Rotation

from hybridd.emulator.scenario import Scenario
from hybridd.evaluation.replay import emulated_session, estimator_config_for_truth, replay
from hybridd.evaluation.replay import tracker_for_truth as make_tracker
from hybridd.fusion.estimator import EstimatorConfig, ObjectEstimator
from hybridd.fusion.motion import Body
from hybridd.fusion.object_filter import DIM, ObjectFilter
from hybridd.fusion.observations import LaserObservation, MagneticObservation
from hybridd.fusion.so3 import exp_so3, log_so3, quat_to_matrix
from hybridd.geometry.fixture import FixtureGeometry


def test_so3_helpers_agree_with_scipy():
    rng = np.random.default_rng(0)
    for v in [*rng.normal(size=(100, 3)) * 1.5, np.array([0, 0, math.pi - 1e-7]), np.zeros(3)]:
        R = Rotation.from_rotvec(v)
        np.testing.assert_allclose(exp_so3(v), R.as_matrix(), atol=1e-12)
        np.testing.assert_allclose(exp_so3(log_so3(R.as_matrix())), R.as_matrix(), atol=1e-9)
        w, x, y, z = R.as_quat(scalar_first=True)
        np.testing.assert_allclose(quat_to_matrix(w, x, y, z), R.as_matrix(), atol=1e-12)


def test_process_noise_is_filterpys_continuous_white_noise():
    """The noise a prediction adds (P = 0 before it) is filterpy's, block by block."""
    dt = 0.013
    f = ObjectFilter(np.eye(4))
    f.init_fixture(0, np.eye(3), np.zeros(3), np.eye(6))
    f.init_transmitter(np.eye(3), np.array([0.3, 0.0, 0.0]), 1e-3, 1e-3)
    f.P = np.zeros((DIM, DIM))
    f.fixture.v[:] = 0.0  # the transmitter at rest: its still noise
    f.predict(round(dt * 1e9))
    Q, n = f.P, f.noise
    for off, qa, qw in (
        (0, n.fixture_accel, n.fixture_angacc),
        (18, n.tx_accel_still, n.tx_angacc_still),
    ):
        ref_a = Q_continuous_white_noise(dim=2, dt=dt, spectral_density=qa)
        ref_w = Q_continuous_white_noise(dim=2, dt=dt, spectral_density=qw)
        for axis in range(3):
            p, v, th, w = (off + k + axis for k in (3, 6, 0, 9))
            np.testing.assert_allclose(Q[np.ix_([p, v], [p, v])], ref_a)
            np.testing.assert_allclose(Q[np.ix_([th, w], [th, w])], ref_w)


def _random_filter(seed: int) -> tuple[ObjectFilter, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = np.eye(4)
    X[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    X[:3, 3] = [0.03, -0.02, -0.06]
    f = ObjectFilter(X)
    f.fixture = Body(
        Rotation.random(random_state=seed + 1).as_matrix(),
        rng.normal(size=3),
        np.zeros(3),
        np.zeros(3),
    )
    f.tx = Body(
        Rotation.random(random_state=seed + 2).as_matrix(),
        rng.normal(size=3),
        np.zeros(3),
        np.zeros(3),
    )
    f.P = np.eye(DIM)
    return f, X


def test_reference_reading_jacobian_matches_finite_differences():
    f, X = _random_filter(3)
    R0, p0 = f.predicted_refrx()
    y, H = f.refrx_model(R0, p0)
    np.testing.assert_allclose(y, 0.0, atol=1e-12)
    eps = 1e-7
    H_num = np.zeros((6, DIM))
    for j in range(DIM):
        g = ObjectFilter(X)
        g.fixture, g.tx = f.fixture.copy(), f.tx.copy()
        dx = np.zeros(DIM)
        dx[j] = eps
        g.inject(dx)
        R1, p1 = g.predicted_refrx()
        H_num[:3, j] = log_so3(R0.T @ R1) / eps
        H_num[3:, j] = (p1 - p0) / eps
    np.testing.assert_allclose(H, H_num, atol=1e-6)


def _config(sc: Scenario) -> EstimatorConfig:
    return EstimatorConfig(
        X_fixture_refrx=sc.site.X_fixture_refrx,
        fixture=FixtureGeometry(sc.fixture_pts_m, (1, 2, 3)),
    )


def _synthetic(sc: Scenario, t0_s: float, t1_s: float, drop_laser=None, seed: int = 0):
    """Observations from the truth (small noise), in the order a host receives them."""
    rng = np.random.default_rng(seed)
    T0 = 10**12
    Twb = sc.site.T_world_beacon
    out = []
    for k in range(int((t1_s - t0_s) / 0.022)):
        t = t0_s + k * 0.022
        if drop_laser is not None and drop_laser(t):
            continue
        pts = sc.pts_beacon_m(np.array([t]))[0] @ Twb[:3, :3].T + Twb[:3, 3]
        pts = pts + rng.normal(scale=0.0002, size=pts.shape)
        out.append((t + 0.012, LaserObservation(T0 + round(t * 1e9), (1, 2, 3), pts, 3)))
    for j in range(int((t1_s - t0_s) / 0.005)):
        t = t0_s + j * 0.005
        a = 1 + j % 3
        T = sc.rx_poses(np.array([t]))[a][0]
        R = Rotation.from_rotvec(rng.normal(scale=0.002, size=3)).as_matrix() @ T[:3, :3]
        p = T[:3, 3] + rng.normal(scale=0.0005, size=3)
        out.append((t + 0.004, MagneticObservation(T0 + round(t * 1e9), a, R, p)))
    out.sort(key=lambda x: x[0])
    return T0, [o for _, o in out]


def test_late_laser_cycles_give_the_state_of_time_ordered_processing():
    sc = Scenario(seconds=10.0, seed=2)
    _, arrival = _synthetic(sc, 1.0, 4.0)
    by_time = sorted(arrival, key=lambda o: o.t_ns)
    a = ObjectEstimator("w", _config(sc))
    b = ObjectEstimator("w", _config(sc))
    for o in arrival:
        a.observe(o)
    for o in by_time:
        b.observe(o)
    assert a.stats.replayed > 50  # the laser really did arrive late
    assert b.stats.replayed == 0
    np.testing.assert_allclose(a.filter.fixture.p, b.filter.fixture.p, atol=1e-9)
    np.testing.assert_allclose(a.filter.tx.p, b.filter.tx.p, atol=1e-9)
    np.testing.assert_allclose(a.filter.P, b.filter.P, atol=1e-12)
    # the gait prior's statistics too: learnt from the same states in either order
    assert a._gait_M is not None and b._gait_M is not None
    np.testing.assert_allclose(a._gait_M, b._gait_M, atol=1e-9)
    np.testing.assert_allclose(a._gait_var, b._gait_var, rtol=1e-6)


def test_gating_rejects_a_stray_single_pt_but_accepts_a_rigid_fix():
    sc = Scenario(seconds=10.0, seed=2)
    _, obs = _synthetic(sc, 1.0, 2.0)
    est = ObjectEstimator("w", _config(sc))
    for o in obs:
        est.observe(o)
    t = est.filter.t_ns + 22_000_000
    f = est.filter.fixture
    pts = f.p + sc.fixture_pts_m @ f.R.T
    stray = LaserObservation(t, (1,), pts[:1] + [0.05, 0.0, 0.0], 1)
    est.observe(stray)
    assert est.stats.laser_pts_rejected == 1
    # all three PTs, rigid, 30 mm away from the prediction: accepted (a reacquisition)
    moved = LaserObservation(t + 22_000_000, (1, 2, 3), pts + [0.0, 0.03, 0.0], 3)
    p_before = est.filter.fixture.p.copy()
    est.observe(moved)
    assert np.linalg.norm(est.filter.fixture.p - p_before) > 0.02
    # three PTs that are not the fixture (a reflection moved one): dropped
    bent = pts + [0.0, 0.03, 0.0]
    bent[2] += [0.02, 0.0, 0.0]
    est.observe(LaserObservation(t + 44_000_000, (1, 2, 3), bent, 3))
    assert est.last_laser_ns == t + 22_000_000


@pytest.fixture(scope="module")
def long_session():
    return emulated_session(seconds=92.0, seed=1)


def test_replay_is_deterministic_bit_for_bit(long_session):
    short = emulated_session(seconds=8.0, seed=4)
    a = replay(short, make_tracker(short.header))
    b = replay(short, make_tracker(short.header))
    assert len(a) == len(b) > 1000
    for x, y in zip(a, b, strict=True):
        assert x.t_ns == y.t_ns and x.component == y.component and x.source == y.source
        assert np.array_equal(x.p_world_m, y.p_world_m) and np.array_equal(x.cov, y.cov)


@pytest.mark.parametrize("n_pts", [1, 2])
def test_one_or_two_pts_reacquire_a_worker_who_walked_on_in_an_outage(n_pts):
    """The worker walks into a 2.2 s outage and stops in it, 1.6 m from where the estimate
    walked them; the laser comes back seeing one or two PTs only. The drift the outage kept
    out of P is in it as they come (`ObjectFilter.absorb_drift`): the gate takes them, and
    the head is back within millimetres at once (before, 67 of 68 single PTs were refused
    and the head stayed 1.6-1.9 m off for the 1.5 s)."""
    sc = Scenario(seconds=30.0, seed=2)
    t_out0, t_out1, part_s = 7.8, 10.0, 1.5
    T0, arrival = _synthetic(sc, 1.0, t_out1 + 2.0, drop_laser=lambda t: t_out0 <= t < t_out1)
    est = ObjectEstimator("w", _config(sc))
    err_mm: dict[str, list[float]] = {"before": [], "after": []}
    sd_mm = []
    for o in arrival:
        t_s = (o.t_ns - T0) / 1e9
        if isinstance(o, LaserObservation) and t_out1 <= t_s < t_out1 + part_s:
            o = LaserObservation(o.t_ns, o.pt_ids[:n_pts], o.pts_world_m[:n_pts], n_pts)
        for p in est.observe(o):
            t_s = (p.t_ns - T0) / 1e9
            if p.component != "head" or not t_out1 - 0.1 < t_s < t_out1 + part_s:
                continue
            e = 1e3 * float(
                np.linalg.norm(p.p_world_m - sc.body(np.array([t_s]))["fixture"][0, :3, 3])
            )
            err_mm["before" if t_s < t_out1 else "after"].append(e)
            if t_s > t_out1 + 0.1:
                sd_mm.append(1e3 * math.sqrt(np.trace(p.cov[3:, 3:])))
    assert max(err_mm["before"]) > 1000.0  # the estimate had walked them on
    assert est.stats.laser_pts_rejected == 0
    late = err_mm["after"][len(err_mm["after"]) // 10 :]
    assert max(late) < 15.0 and np.median(late) < 6.0, (max(late), np.median(late))
    assert np.median(sd_mm) < 10.0  # and says so


def test_laser_is_reacquired_after_the_10_s_outage(long_session):
    sc = Scenario(seconds=92.0, seed=1)
    outage = max(sc.outages, key=lambda o: o.seconds)
    assert outage.seconds == pytest.approx(10.0)
    poses = replay(long_session, make_tracker(long_session.header))
    t0 = long_session.capture.t0_ns
    head = [p for p in poses if p.component == "head"]
    during = [p for p in head if outage.start_s + 1 < (p.t_ns - t0) / 1e9 < outage.end_s - 0.1]
    assert during and all(p.source == "bridged" for p in during)
    assert during[-1].bridged_ms > 8000
    after = [p for p in head if outage.end_s + 0.1 < (p.t_ns - t0) / 1e9 < outage.end_s + 0.5]
    assert after and all(p.source == "laser" for p in after)
    t_s = np.array([(p.t_ns - t0) / 1e9 for p in after])
    truth = sc.body(t_s)["fixture"][:, :3, 3]
    err_mm = np.linalg.norm(np.array([p.p_world_m for p in after]) - truth, axis=1) * 1000
    assert np.median(err_mm) < 3.0


def test_stats_count_every_observation_once_late_or_not(long_session):
    """Most laser cycles arrive late and are applied through the history: they count as
    cycles (and an outage's end as a reacquisition) once, not again when replayed."""
    tracker = make_tracker(long_session.header)
    replay(long_session, tracker)
    (est,) = tracker.estimators.values()
    cycles = sum(e["type"] == "laser" for e in long_session.capture.truth)
    st = est.stats
    assert st.replayed > 0.3 * cycles  # most cycles did go through the history
    assert abs(st.laser_cycles - cycles) <= 0.01 * cycles, (st.laser_cycles, cycles)
    outages = Scenario(seconds=92.0, seed=1).outages
    assert st.reacquisitions == len(outages), (st.reacquisitions, outages)


def test_a_replaced_estimator_gets_every_record_of_its_object():
    """What bench/fusion_speed.py relies on to time each observation."""
    session = emulated_session(seconds=3.0, seed=4)
    tracker = make_tracker(session.header)
    (name, est) = next(iter(tracker.estimators.items()))
    seen: list[type] = []

    class Counting:
        def observe(self, obs):
            seen.append(type(obs))
            return est.observe(obs)

    tracker.set_estimator(name, Counting())  # type: ignore[arg-type]
    poses = replay(session, tracker)
    kinds = {"laser": 0, "magnetic": 0}
    for e in session.capture.truth:
        if e["type"] in kinds:
            kinds[e["type"]] += 1
    n_laser = sum(k.__name__ == "LaserObservation" for k in seen)
    assert poses and len(seen) == n_laser + sum(k.__name__ == "MagneticObservation" for k in seen)
    assert abs(n_laser - kinds["laser"]) <= 2  # the first cycles come before the start-up ends
    assert kinds["magnetic"] - 5 <= len(seen) - n_laser <= kinds["magnetic"]


def test_pose_estimate_fields_keep_the_order_the_estimator_builds_them_in():
    from dataclasses import fields

    from hybridd.fusion.observations import PoseEstimate

    assert [f.name for f in fields(PoseEstimate)] == [
        "object", "component", "t_ns", "R_world", "p_world_m", "v_world_m_s",
        "w_world_rad_s", "cov", "source", "bridged_ms", "accuracy_ok",
    ]  # fmt: skip


@pytest.mark.parametrize("baud", [115200, 460800])
def test_a_replay_maps_the_laser_epochs_at_its_own_line_speed(baud):
    """The tracker takes a sentence's wire time from the capture's line speed: assuming
    115200 for a 460800 controller mapped every epoch 8 ms early, the head 10 mm off."""
    session = emulated_session(seconds=6.0, seed=2, laser_baud=baud)
    poses = replay(session, make_tracker(session.header))
    sc = Scenario(seconds=6.0, seed=2)
    t0 = session.capture.t0_ns
    head = [p for p in poses if p.component == "head" and (p.t_ns - t0) / 1e9 > 2.0]
    t_s = np.array([(p.t_ns - t0) / 1e9 for p in head])
    seen = np.all(sc.pt_status(t_s) == "V", axis=1)
    err_mm = 1e3 * np.linalg.norm(
        np.array([p.p_world_m for p in head])[seen] - sc.body(t_s[seen])["fixture"][:, :3, 3],
        axis=1,
    )
    assert seen.sum() > 100 and np.median(err_mm) < 1.0, np.median(err_mm)


def test_config_for_the_emulated_site_names_the_hands(long_session):
    cfg = estimator_config_for_truth(long_session.header)
    assert cfg.components == {2: "left_hand", 3: "right_hand"}
    assert cfg.fixture.ids == (1, 2, 3)


def _tx_rotation_errors_deg(session, sc, window_s, **overrides):
    """The transmitter's world rotation error at each head pose inside `window_s`."""
    h = session.header
    tracker = make_tracker(h, estimator_config_for_truth(h, **overrides))
    est = next(iter(tracker.estimators.values()))
    t0 = session.capture.t0_ns
    errs = []

    def on_pose(p):
        t = (est.filter.t_ns - t0) / 1e9
        if p.component == "head" and window_s[0] <= t < window_s[1]:
            R = sc.body(np.array([t]))["transmitter"][0, :3, :3]
            errs.append(math.degrees(np.linalg.norm(log_so3(est.filter.tx.R @ R.T))))

    replay(session, tracker, on_pose)
    return np.array(errs), est


def test_gait_prior_keeps_the_transmitter_upright_while_two_pts_are_seen():
    # seed 1 hides PT 0 over [27.44, 27.90) s while the worker walks: the fixture and the
    # transmitter could turn together about the PT-PT axis; the gait prior holds the
    # transmitter's orientation to its walking heading
    session = emulated_session(seconds=29.0, seed=1)
    sc = Scenario(seconds=29.0, seed=1)
    (p,) = [p for p in sc.partials if 27.0 < p.start_s < 28.0]
    assert p.hidden == (0,)
    window = (p.start_s, p.end_s)
    without, _ = _tx_rotation_errors_deg(session, sc, window, gait_prior=False)
    with_prior, est = _tx_rotation_errors_deg(session, sc, window)
    assert len(with_prior) > 20
    assert np.sqrt(np.mean(with_prior**2)) < 0.75 < np.sqrt(np.mean(without**2))  # 0.59, 1.07
    assert with_prior.max() < 1.0
    sway = np.degrees(np.sqrt(est._gait_var))
    assert np.all(sway < 5.0)  # learnt while the fixture was in full sight


def test_gait_prior_changes_nothing_while_the_fixture_is_fully_seen():
    sc = Scenario(seconds=10.0, seed=2)
    _, obs = _synthetic(sc, 1.0, 4.0)
    a = ObjectEstimator("w", _config(sc))
    b = ObjectEstimator("w", replace(_config(sc), gait_prior=False))
    for o in obs:
        a.observe(o)
        b.observe(o)
    assert a._gait_M is not None  # it did learn the offset
    assert np.array_equal(a.filter.x, b.filter.x) and np.array_equal(a.filter.P, b.filter.P)


def test_bytes_corrupted_on_the_line_move_no_pose_far_from_its_covariance():
    """One byte in a thousand inserted, dropped or flipped on both lines (`simulate
    --line-noise 0.001`): a record whose framing held but whose words were hit is either
    skipped (a quaternion that is no rotation's) or weighted onto its gate's edge. Before,
    three hand poses were 0.87-0.92 m off with covariances of 13-26 mm."""
    from hybridd.emulator.line import LineNoise

    session = emulated_session(seconds=20.0, seed=1, line_noise=LineNoise(1e-3, 1e-3, 1e-3))
    tracker = make_tracker(session.header)
    poses = replay(session, tracker)
    sc = Scenario(seconds=20.0, seed=1)
    body = {"head": "fixture", "left_hand": "rx2", "right_hand": "rx3"}
    t0 = int(session.header["t0_ns"])  # type: ignore[call-overload]
    far = []
    for p in poses:
        T = sc.body(np.array([(p.t_ns - t0) / 1e9]))[body[p.component]][0]
        err_m = float(np.linalg.norm(p.p_world_m - T[:3, 3]))
        sd_m = math.sqrt(float(np.trace(p.cov[3:, 3:])))
        if err_m > 0.1:
            far.append((err_m, sd_m))
    assert tracker.stats.bad_readings > 0  # the line did hit some quaternions
    assert len(poses) > 3000 and all(err < 5 * sd for err, sd in far), far
