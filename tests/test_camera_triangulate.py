"""Triangulation with tracked poses: midpoint, DLT and refinement, predicted covariance, checks."""

from __future__ import annotations

import numpy as np

from hybridd.camera.synthetic import look_at
from hybridd.camera.triangulate import (
    dlt,
    midpoint,
    point_covariance,
    refine,
    reprojection_error,
    sampson_error,
)
from hybridd.geometry.se3 import T_inv, se3_exp


def _views_and_points(rng: np.random.Generator, n_views: int = 4, n_pts: int = 200):
    """Cameras 3-5 m from a 1.2 x 0.8 x 1.0 m box, points on its surface."""
    centre = np.array([1.2, 0.9, 0.5])
    T = []
    for k in range(n_views):
        az = np.radians(-60 + 40 * k)
        r = rng.uniform(3.0, 5.0)
        eye = centre + [r * np.cos(az), r * np.sin(az), 1.0]
        T.append(look_at(eye, centre, rng.uniform(-0.2, 0.2)))
    p = centre + rng.uniform(-0.5, 0.5, size=(n_pts, 3)) * [1.2, 0.8, 1.0]
    return np.stack(T), p


def _observe(T_world_camera: np.ndarray, p: np.ndarray) -> np.ndarray:
    T_cw = T_inv(T_world_camera)
    pc = np.einsum("vij,nj->vni", T_cw[:, :3, :3], p) + T_cw[:, None, :3, 3]
    return pc[..., :2] / pc[..., 2:3]


def test_noise_free_points_are_recovered_exactly():
    T, p = _views_and_points(np.random.default_rng(0))
    xy = _observe(T, p)
    m, gap = midpoint(T[0], xy[0], T[2], xy[2])
    assert np.abs(m - p).max() < 1e-9 and gap.max() < 1e-9
    assert np.abs(dlt(T, xy) - p).max() < 1e-9
    assert reprojection_error(T, xy, p).max() < 1e-12
    assert sampson_error(T[0], xy[0], T[3], xy[3]).max() < 1e-12


def test_with_noise_dlt_and_midpoint_agree_and_the_error_is_as_expected():
    rng = np.random.default_rng(1)
    T, p = _views_and_points(rng)
    f_px = 520.0
    xy = _observe(T, p) + rng.normal(scale=0.3 / f_px, size=(len(T), len(p), 2))
    m, _ = midpoint(T[0], xy[0], T[3], xy[3])
    x = dlt(T, xy)
    rms_dlt = np.sqrt(np.mean(np.sum((x - p) ** 2, axis=1))) * 1000
    rms_mid = np.sqrt(np.mean(np.sum((m - p) ** 2, axis=1))) * 1000
    # 0.3 px at 3-5 m with f = 520 px: measured 2.8 mm (DLT, 4 views), 4.5 mm (midpoint, 2)
    assert rms_dlt < rms_mid < 7.0
    assert rms_dlt < 4.5


def test_wrong_matches_fail_the_epipolar_and_reprojection_checks():
    rng = np.random.default_rng(2)
    T, p = _views_and_points(rng)
    xy = _observe(T, p)
    wrong = xy[1][rng.permutation(len(p))]
    d_good = sampson_error(T[0], xy[0], T[1], xy[1])
    d_bad = sampson_error(T[0], xy[0], T[1], wrong)
    assert np.median(d_bad) > 100 * max(d_good.max(), 1e-9)
    assert np.median(d_bad) * 520 > 5.0  # pixels (measured: 24)
    bad_xy = np.stack([xy[0], wrong])
    x = dlt(T[:2], bad_xy)
    err = reprojection_error(T[:2], bad_xy, x)
    assert np.median(err.max(axis=0)) * 520 > 5.0  # pixels (measured: 22)


def test_refinement_reaches_the_least_squares_point_from_a_poor_start():
    rng = np.random.default_rng(3)
    T, p = _views_and_points(rng, n_views=5, n_pts=300)
    xy = _observe(T, p)
    seen = np.ones((len(p), len(T)), bool)
    start = p + rng.normal(scale=0.05, size=p.shape)  # 5 cm off
    exact = refine(T, np.swapaxes(xy, 0, 1), seen, start)
    assert np.abs(exact - p).max() < 1e-9
    f_px = 520.0
    noisy = xy + rng.normal(scale=0.3 / f_px, size=xy.shape)
    x_dlt = dlt(T, noisy)
    x_gn = refine(T, np.swapaxes(noisy, 0, 1), seen, x_dlt)
    x_far = refine(T, np.swapaxes(noisy, 0, 1), seen, start)
    assert np.abs(x_gn - x_far).max() < 1e-7  # one minimum, whatever the start
    sq_dlt = np.sum(reprojection_error(T, noisy, x_dlt) ** 2, axis=0)
    sq_gn = np.sum(reprojection_error(T, noisy, x_gn) ** 2, axis=0)
    assert np.all(sq_gn <= sq_dlt * (1 + 1e-9)) and np.mean(sq_gn) < np.mean(sq_dlt)
    # a point seen by only some views: the others are ignored
    part = seen.copy()
    part[:, 3:] = False
    wrong = np.swapaxes(noisy, 0, 1).copy()
    wrong[:, 3:] += 0.1  # far off, but unseen
    x_part = refine(T, wrong, part, start)
    assert np.sqrt(np.mean(np.sum((x_part - p) ** 2, axis=1))) < 0.01


def test_predicted_covariance_matches_the_scatter():
    """Monte Carlo: 0.3 px noise on five views, and then the cameras' pose noise as well."""
    rng = np.random.default_rng(4)
    T, p = _views_and_points(rng, n_views=5, n_pts=1)
    n = 3000
    truth = np.repeat(p, n, axis=0)
    seen = np.ones((n, len(T)), bool)
    sigma_xy = 0.3 / 520.0
    xy = _observe(T, truth) + rng.normal(scale=sigma_xy, size=(len(T), n, 2))
    x = refine(T, np.swapaxes(xy, 0, 1), seen, truth)
    C = point_covariance(T, p, seen[:1], sigma_xy)[0]
    C_mc = np.cov((x - truth).T)
    assert abs(np.trace(C_mc) / np.trace(C) - 1) < 0.1
    w, _ = np.linalg.eigh(C)
    w_mc = np.linalg.eigvalsh(C_mc)
    assert np.allclose(w_mc, w, rtol=0.15)
    # pose noise: 0.02 deg and 0.05 mm per camera, right perturbation in the camera frame
    cov_pose = np.diag([np.radians(0.02) ** 2] * 3 + [5e-5**2] * 3)
    C_pose = point_covariance(T, p, seen[:1], sigma_xy, np.stack([cov_pose] * len(T)))[0]
    assert np.trace(C_pose) > 1.2 * np.trace(C)
    out = []
    for _ in range(600):
        xi = rng.multivariate_normal(np.zeros(6), cov_pose, size=len(T))
        T_k = T @ se3_exp(xi)  # the true poses; T is what the tracker says
        xy_k = _observe(T_k, p) + rng.normal(scale=sigma_xy, size=(len(T), 1, 2))
        out.append(refine(T, np.swapaxes(xy_k, 0, 1), seen[:1], p)[0])
    C_mc = np.cov((np.array(out) - p).T)
    assert abs(np.trace(C_mc) / np.trace(C_pose) - 1) < 0.2
