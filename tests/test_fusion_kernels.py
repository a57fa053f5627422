"""The compiled kernels against independent numpy/scipy statements of the same equations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hybridd.fusion import kernels
from hybridd.fusion.component_filter import ComponentFilter
from hybridd.fusion.object_filter import DIM, TX0, ObjectFilter, ProcessNoise
from hybridd.fusion.so3 import exp_so3, log_so3


def test_exp_and_log_agree_with_scipy_including_near_180_degrees():
    rng = np.random.default_rng(1)
    vs = [*rng.normal(size=(200, 3)) * 1.5, np.zeros(3), np.array([0.0, 0.0, math.pi - 1e-9])]
    vs += [rng.normal(size=3) * 1e-9, np.array([math.pi - 1e-4, 0.0, 0.0])]
    for v in vs:
        R = Rotation.from_rotvec(v).as_matrix()
        np.testing.assert_allclose(kernels.exp3(*v), R, atol=1e-12)
        np.testing.assert_allclose(kernels.exp3(*kernels.log3(R)), R, atol=1e-9)
        np.testing.assert_allclose(kernels.log3(R), log_so3(R), atol=1e-9)


def test_kalman_update_is_the_textbook_update():
    rng = np.random.default_rng(2)
    A = rng.normal(size=(DIM, DIM))
    P = A @ A.T + np.eye(DIM)
    H = rng.normal(size=(6, DIM))
    y = rng.normal(size=6)
    Rm = np.diag(rng.uniform(0.5, 2.0, 6))
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + Rm)
    expected_P = (np.eye(DIM) - K @ H) @ P
    P_k = P.copy()
    dx = kernels.kalman_update(P_k, H, y, Rm, False)
    np.testing.assert_allclose(dx, K @ y, rtol=1e-9)
    np.testing.assert_allclose(P_k, 0.5 * (expected_P + expected_P.T), rtol=1e-8, atol=1e-10)
    # Schmidt: the fixture's states do not move, and P stays symmetric positive definite
    P_s = P.copy()
    dx_s = kernels.kalman_update(P_s, H, y, Rm, True)
    assert np.all(dx_s[:18] == 0.0) and np.any(dx_s[18:] != 0.0)
    np.testing.assert_allclose(P_s, P_s.T, atol=1e-12)
    assert np.linalg.eigvalsh(P_s).min() > 0


def test_prediction_matches_the_block_model():
    """P = F P F^T + Q with the fixture's and the transmitter's blocks written out in numpy."""
    X = np.eye(4)
    f = ObjectFilter(X, ProcessNoise())
    rng = np.random.default_rng(3)
    f.init_fixture(0, Rotation.random(random_state=4).as_matrix(), rng.normal(size=3), np.eye(6))
    f.init_transmitter(np.eye(3), np.array([0.3, 0.1, 0.0]), 1e-3, 1e-3)
    f.fixture.v[:] = [0.5, 0.0, 0.1]
    f.fixture.w[:] = [0.0, 0.3, 0.0]
    f.tx.v[:] = [0.2, 0.1, 0.0]
    A = rng.normal(size=(DIM, DIM))
    f.P = A @ A.T
    P0, R0, p0 = f.P.copy(), f.fixture.R.copy(), f.fixture.p.copy()
    dt = 0.005
    f.predict(5_000_000)
    n = ProcessNoise()
    step = exp_so3(np.array([0.0, 0.3, 0.0]) * dt)
    F = np.eye(DIM)
    F[0:3, 0:3] = step
    F[0:3, 9:12] = F[3:6, 6:9] = np.eye(3) * dt
    F[9:12, 9:12] = np.eye(3) * math.exp(-dt / n.fixture_w_tau_s)
    F[0:3, 15:18] = F[3:6, 12:15] = np.eye(3) * dt * dt / 2
    F[6:9, 12:15] = F[9:12, 15:18] = np.eye(3) * dt
    F[12:18, 12:18] = np.eye(6) * math.exp(-dt / n.fixture_acc_tau_s)
    o = TX0
    F[o : o + 3, o : o + 3] = exp_so3(np.zeros(3))
    F[o : o + 3, o + 9 : o + 12] = F[o + 3 : o + 6, o + 6 : o + 9] = np.eye(3) * dt
    F[o + 9 : o + 12, o + 9 : o + 12] = np.eye(3) * math.exp(-dt / n.tx_w_tau_s)
    FPF = F @ P0 @ F.T
    Q = f.P - FPF
    # what is left is the process noise: symmetric, only on the blocks the model drives
    np.testing.assert_allclose(Q, Q.T, atol=1e-12)
    assert abs(Q[3, 3] - n.fixture_accel * dt**3 / 3) < 1e-15
    assert abs(Q[12, 12] - n.fixture_jerk * dt) < 1e-12
    np.testing.assert_allclose(Q[0:18, 18:30], 0.0, atol=1e-12)  # (P is O(30): rounding)
    np.testing.assert_allclose(f.fixture.R, step @ R0, atol=1e-15)
    np.testing.assert_allclose(f.fixture.p, p0 + np.array([0.5, 0.0, 0.1]) * dt, atol=1e-15)


def test_component_pose_is_the_transmitter_composed_with_the_receiver():
    rng = np.random.default_rng(5)
    f = ObjectFilter(np.eye(4), ProcessNoise())
    f.init_fixture(0, np.eye(3), np.zeros(3), np.eye(6) * 1e-6)
    R_tx = Rotation.random(random_state=6).as_matrix()
    f.init_transmitter(R_tx, np.array([0.2, -0.1, 0.3]), 1e-3, 1e-3)
    A = rng.normal(size=(DIM, DIM)) * 1e-3
    f.P = A @ A.T
    t = f.tx
    t.v[:] = [0.3, 0.0, 0.1]
    t.w[:] = [0.0, 0.0, 0.5]
    c = ComponentFilter()
    R_rx = Rotation.random(random_state=7).as_matrix()
    c.update(0, R_rx, np.array([0.4, 0.2, -0.1]), 1e-3, 1e-3)
    dt = 0.004
    R, p, v, w, cov = kernels.component_world(
        f.P, t.R, t.p, t.v, t.w, dt, 0.1, 0.2, c.body.R, c.body.p, c.body.v, c.body.w,
        c.Pc, 0.0, c.accel_psd, c.angacc_psd,
    )  # fmt: skip
    R_wt = exp_so3(t.w * dt) @ t.R
    p_wt = t.p + t.v * dt
    np.testing.assert_allclose(R, R_wt @ c.body.R, atol=1e-14)
    lever = R_wt @ c.body.p
    np.testing.assert_allclose(p, p_wt + lever, atol=1e-14)
    np.testing.assert_allclose(v, t.v + np.cross(t.w, lever), atol=1e-14)
    np.testing.assert_allclose(w, t.w, atol=1e-14)
    # covariance: the transmitter's pose block grown over dt, moved to the lever arm
    Pt = f.P[TX0:, TX0:]
    Fp = np.zeros((6, 12))  # [theta, p] <- [theta, p, v, w]: theta moves with w, p with v
    Fp[:, :6] = np.eye(6)
    Fp[0:3, 9:12] = np.eye(3) * dt
    Fp[3:6, 6:9] = np.eye(3) * dt
    Pp = Fp @ Pt @ Fp.T + np.diag([0.2] * 3 + [0.1] * 3) * dt**3 / 3
    J = np.eye(6)
    J[3:, :3] = -np.array(
        [[0, -lever[2], lever[1]], [lever[2], 0, -lever[0]], [-lever[1], lever[0], 0]]
    )
    expected = J @ Pp @ J.T + np.diag([c.Pc[3]] * 3 + [c.Pc[0]] * 3)
    np.testing.assert_allclose(cov, expected, rtol=1e-9, atol=1e-18)


def test_component_covariance_grows_as_the_filter_predicts_the_transmitter():
    """With no lever arm and no receiver noise, a component's covariance at t + dt is the
    transmitter's pose block after `predict(t + dt)` (its angular rate zero: no rotation step)."""
    rng = np.random.default_rng(11)
    f = ObjectFilter(np.eye(4), ProcessNoise())
    f.init_fixture(0, np.eye(3), np.zeros(3), np.eye(6) * 1e-6)
    f.init_transmitter(np.eye(3), np.array([0.2, -0.1, 0.3]), 1e-3, 1e-3)
    A = rng.normal(size=(DIM, DIM)) * 1e-2
    f.P = A @ A.T
    f.tx.v[:] = [0.3, 0.0, 0.1]
    c = np.zeros(18)
    c[0:9] = np.eye(3).ravel()  # the receiver at the transmitter's origin
    n, m = f.noise, f.tx_moving
    qa = n.tx_accel_still + m * (n.tx_accel_moving - n.tx_accel_still)
    qw = n.tx_angacc_still + m * (n.tx_angacc_moving - n.tx_angacc_still)
    *_, cov = kernels.component_world_c(f.P, f.x, 0.01, qa, qw, c, np.zeros(6), 0.0, 1.0, 1.0)
    f.predict(10_000_000)
    np.testing.assert_allclose(cov, f.P[TX0 : TX0 + 6, TX0 : TX0 + 6], rtol=1e-9, atol=1e-15)


def test_rigid_misfit_is_the_largest_distance_error():
    D = np.array([[0.0, 0.2, 0.2], [0.2, 0.0, 0.2], [0.2, 0.2, 0.0]])
    pts = np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.1, 0.173205, 0.0]])
    assert kernels.rigid_misfit(pts, np.arange(3), D) < 1e-5
    pts[2, 2] = 0.01
    expected = abs(np.linalg.norm(pts[2] - pts[0]) - 0.2)
    assert abs(kernels.rigid_misfit(pts, np.arange(3), D) - expected) < 1e-12


def test_warm_up_runs_every_kernel():
    assert kernels.warm_up() >= 0.0


def _error_between(a: ObjectFilter, b: ObjectFilter) -> np.ndarray:
    """The 30-vector error state that takes a's nominal state to b's (left rotations)."""
    fa, fb, ta, tb = a.fixture, b.fixture, a.tx, b.tx
    return np.concatenate(
        [
            log_so3(fb.R @ fa.R.T), fb.p - fa.p, fb.v - fa.v, fb.w - fa.w,
            b.f_acc - a.f_acc, b.f_alpha - a.f_alpha,
            log_so3(tb.R @ ta.R.T), tb.p - ta.p, tb.v - ta.v, tb.w - ta.w,
        ]
    )  # fmt: skip


def test_nominal_prediction_agrees_with_its_transition_matrix():
    """Finite differences of the nominal step give the columns of F (F P F^T with P = e_j e_j^T).

    A nominal step that integrates the accelerations differently from F (as
    an earlier version did: 1.5 a dt^2 instead of a dt^2 / 2) fails here.
    """
    rng = np.random.default_rng(8)
    base = ObjectFilter(np.eye(4), ProcessNoise())
    base.init_fixture(0, Rotation.random(random_state=9).as_matrix(), rng.normal(size=3), np.eye(6))
    base.init_transmitter(np.eye(3), np.array([0.3, 0.1, 0.0]), 1e-3, 1e-3)
    f = base.fixture
    f.v[:], f.w[:] = rng.normal(size=3), rng.normal(size=3) * 0.3
    base.f_acc, base.f_alpha = rng.normal(size=3) * 3, rng.normal(size=3) * 3
    base.tx.v[:], base.tx.w[:] = rng.normal(size=3) * 0.2, rng.normal(size=3) * 0.2
    dt_ns, eps = 20_000_000, 1e-6

    def stepped(dx: np.ndarray | None, P: np.ndarray) -> ObjectFilter:
        g = ObjectFilter(np.eye(4), ProcessNoise())
        g.restore(base.snapshot())
        if dx is not None:
            g.inject(dx)
        g.P = P
        g.predict(dt_ns)
        return g

    nominal = stepped(None, np.zeros((DIM, DIM)))
    Q = nominal.P
    for j in range(DIM):
        dx = np.zeros(DIM)
        dx[j] = eps
        column = _error_between(nominal, stepped(dx, np.zeros((DIM, DIM)))) / eps
        E = np.zeros((DIM, DIM))
        E[j, j] = 1.0
        FEF = stepped(None, E).P - Q
        np.testing.assert_allclose(FEF, np.outer(column, column), atol=2e-4, err_msg=f"state {j}")
    # and the step itself is constant acceleration
    np.testing.assert_allclose(
        nominal.fixture.p, f.p + f.v * 0.02 + base.f_acc * 0.02**2 / 2, atol=1e-12
    )


def test_an_outage_holds_a_still_transmitter_and_reopens_its_velocity_after():
    """In an outage a still transmitter stops at once and gains no process noise in P (only
    the bounded drift, kept outside P, widens the poses); once the laser is back its
    velocity is open again, so the filter can follow the worker walking off."""
    f = ObjectFilter(np.eye(4), ProcessNoise())
    f.init_fixture(0, np.eye(3), np.zeros(3), np.eye(6) * 1e-6)
    f.init_transmitter(np.eye(3), np.array([0.3, 0.1, 0.0]), 1e-3, 1e-3)
    f.predict(5_000_000)  # not in an outage: moving, velocity kept, process noise added
    f.tx.v[:] = [0.02, -0.01, 0.0]  # the few cm/s left over from slowing down
    f.tx_moving = 0.0
    f.P[TX0:, TX0:] = 0.0
    f.freeze_motion = True
    f.predict(105_000_000)
    np.testing.assert_array_equal(f.tx.v, 0.0)
    np.testing.assert_array_equal(f.P[TX0:, TX0:], 0.0)
    assert f.drift_rot_var > 0.0 and f.drift_cov(f.fixture.p) is not None
    f.freeze_motion = False
    f.end_outage()
    v = f.noise.tx_v_reacquire_m_s
    np.testing.assert_allclose(f.P[TX0 + 6 : TX0 + 9, TX0 + 6 : TX0 + 9], np.eye(3) * v * v)
    assert f.drift_rot_var == 0.0 and f.drift_cov(f.fixture.p) is None


def test_an_innovation_covariance_that_is_not_one_skips_the_update_instead_of_nan():
    """A P spoilt by rounding (here: negative definite) must not poison the state."""
    P = -np.eye(DIM)
    H = np.zeros((3, DIM))
    H[:, 3:6] = np.eye(3)
    before = P.copy()
    dx = kernels.kalman_update(P, H, np.ones(3), np.eye(3) * 1e-6, False)
    np.testing.assert_array_equal(dx, 0.0)
    np.testing.assert_array_equal(P, before)
    assert kernels._quad3(P, 3, np.ones(3), 0, 1e-6) == math.inf  # outside every gate


def test_a_component_reading_outside_the_gate_is_weighted_onto_its_edge():
    P = np.array([1e-4, 0.0, 1e-2])  # var x, cov xv, var v
    var = 1e-4
    y2 = 312.0 * (P[0] + var)  # far outside: squared distance 312
    ok, k0, _ = kernels._scalar_update(P.copy(), 0, y2, var)
    assert not ok
    var_edge = y2 / kernels.CHI2_3_999 - P[0]  # the noise that puts it on the gate's edge
    assert y2 / (P[0] + var_edge) == pytest.approx(kernels.CHI2_3_999)
    assert k0 == pytest.approx(P[0] / (P[0] + var_edge))
    ok, k0_in, _ = kernels._scalar_update(P.copy(), 0, 4.0 * (P[0] + var), var)
    assert ok and k0_in == pytest.approx(0.5)  # inside: the plain gain
