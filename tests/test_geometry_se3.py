"""SE(3) helpers: exp/log, adjoint, composition, rigidity, interpolation, averages, errors."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation, Slerp

from hybridd.geometry import (
    T_from_Rp,
    T_inv,
    adjoint,
    compose,
    interpolate,
    interpolate_at,
    interpolate_stream,
    is_rigid,
    mean_pose,
    mean_rotation,
    pose_error,
    relative,
    se3_exp,
    se3_log,
)

SETTINGS = settings(derandomize=True, max_examples=60, deadline=None)
seeds = st.integers(0, 2**32 - 1)


def random_T(rng: np.random.Generator, n: int | None = None, scale_m: float = 2.0) -> np.ndarray:
    shape = () if n is None else (n,)
    R = Rotation.random(int(np.prod(shape)) if shape else 1, rng=rng).as_matrix()
    p = rng.uniform(-scale_m, scale_m, size=(*shape, 3))
    return T_from_Rp(R.reshape(*shape, 3, 3), p)


@SETTINGS
@given(seeds)
def test_exp_log_round_trip(seed):
    rng = np.random.default_rng(seed)
    xi = np.concatenate([Rotation.random(20, rng=rng).as_rotvec(), rng.normal(size=(20, 3))], 1)
    xi[:3, :3] *= 1e-7  # rotations near the identity (the series branch)
    np.testing.assert_allclose(se3_log(se3_exp(xi)), xi, atol=1e-9)
    T = random_T(rng, 20)
    np.testing.assert_allclose(se3_exp(se3_log(T)), T, atol=1e-9)


def test_exp_matches_matrix_exponential():
    from scipy.linalg import expm

    xi = np.array([0.3, -0.2, 0.5, 0.1, 0.7, -0.4])
    hat = np.zeros((4, 4))
    hat[:3, :3] = [[0, -xi[2], xi[1]], [xi[2], 0, -xi[0]], [-xi[1], xi[0], 0]]
    hat[:3, 3] = xi[3:]
    np.testing.assert_allclose(se3_exp(xi), expm(hat), atol=1e-12)


@SETTINGS
@given(seeds)
def test_adjoint_moves_a_body_perturbation_to_the_parent_frame(seed):
    rng = np.random.default_rng(seed)
    T_a_b = random_T(rng)
    xi_b = rng.normal(size=6) * 0.3
    np.testing.assert_allclose(
        T_a_b @ se3_exp(xi_b) @ T_inv(T_a_b), se3_exp(adjoint(T_a_b) @ xi_b), atol=1e-10
    )


def test_inverse_compose_relative_and_rigidity():
    rng = np.random.default_rng(1)
    T_a_b, T_b_c = random_T(rng, 5), random_T(rng, 5)
    np.testing.assert_allclose(
        T_inv(T_a_b) @ T_a_b, np.broadcast_to(np.eye(4), (5, 4, 4)), atol=1e-12
    )
    np.testing.assert_allclose(compose(T_a_b, T_b_c, T_inv(T_b_c)), T_a_b, atol=1e-12)
    np.testing.assert_allclose(relative(T_a_b, T_a_b @ T_b_c), T_b_c, atol=1e-12)
    assert is_rigid(T_a_b).all()
    bad = T_a_b.copy()
    bad[0, 0, 0] += 1e-3
    bad[1, 2, 3] = np.nan
    bad[2, :3, :3] *= -1  # a reflection
    assert is_rigid(bad).tolist() == [False, False, False, True, True]


def test_interpolate_endpoints_midpoint_and_times():
    rng = np.random.default_rng(2)
    T0, T1 = random_T(rng), random_T(rng)
    np.testing.assert_allclose(interpolate(T0, T1, 0.0), T0, atol=1e-12)
    np.testing.assert_allclose(interpolate(T0, T1, 1.0), T1, atol=1e-12)
    mid = interpolate(T0, T1, 0.5)
    key = Rotation.from_matrix(np.stack([T0[:3, :3], T1[:3, :3]]))
    ref = Slerp([0.0, 1.0], key)([0.5]).as_matrix()[0]
    np.testing.assert_allclose(mid[:3, :3], ref, atol=1e-12)
    np.testing.assert_allclose(mid[:3, 3], 0.5 * (T0[:3, 3] + T1[:3, 3]), atol=1e-12)
    # at a time stamp: big ns stamps, vectorised over the queries
    t0 = 1_000_000_000_000
    out = interpolate_at(
        np.array([t0, t0 + 5_000_000, t0 + 20_000_000]), t0, T0, t0 + 20_000_000, T1
    )
    np.testing.assert_allclose(out[1], interpolate(T0, T1, 0.25), atol=1e-12)
    np.testing.assert_allclose(out[2], T1, atol=1e-12)
    stream_t = t0 + np.array([0, 10, 30]) * 1_000_000
    stream = np.stack([T0, T1, T0])
    got = interpolate_stream(np.array([t0 + 20_000_000]), stream_t, stream)
    np.testing.assert_allclose(got[0], interpolate(T1, T0, 0.5), atol=1e-12)
    with pytest.raises(ValueError):
        interpolate_stream(np.array([t0 - 1]), stream_t, stream)


def test_weighted_mean_rotation_and_pose():
    rng = np.random.default_rng(3)
    base = Rotation.from_rotvec([0.2, -0.4, 1.0])
    R = base * Rotation.from_rotvec(rng.normal(scale=0.01, size=(200, 3)))
    T = T_from_Rp(R.as_matrix(), rng.normal(size=(200, 3)) * 0.001 + [1.0, 2.0, 3.0])
    m = mean_pose(T)
    assert pose_error(m, T_from_Rp(base.as_matrix(), [1.0, 2.0, 3.0]))[0] < 0.15
    # weights select: all the weight on one pose gives that pose
    w = np.zeros(200)
    w[7] = 1.0
    np.testing.assert_allclose(mean_pose(T, w), T[7], atol=1e-12)
    assert np.allclose(mean_rotation(R, w).as_matrix(), R[7].as_matrix(), atol=1e-12)
    with pytest.raises(ValueError):
        mean_rotation(R, np.zeros(200))


def test_pose_error_degrees_and_millimetres():
    T = np.eye(4)
    U = T_from_Rp(Rotation.from_euler("z", 3.0, degrees=True).as_matrix(), [0.003, 0.004, 0.0])
    rot_deg, trans_mm = pose_error(np.stack([U, T]), T)
    np.testing.assert_allclose(rot_deg, [3.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(trans_mm, [5.0, 0.0], atol=1e-12)
