"""The ground-truth scenario is what the issue fixes, and deterministic."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hybridd.emulator.measurements import sample_laser, sample_magnetic
from hybridd.emulator.scenario import DEFAULT_OUTAGES_S, MagneticNoise, Scenario
from hybridd.geometry import T_inv


@pytest.fixture(scope="module")
def walk() -> Scenario:
    return Scenario("default", seconds=100.0, seed=1)


@pytest.fixture(scope="module")
def times() -> np.ndarray:
    return np.arange(0.0, 100.0, 0.01)


def test_same_seed_same_truth(times):
    a = Scenario("default", seconds=100.0, seed=7).body(times[::50])
    b = Scenario("default", seconds=100.0, seed=7).body(times[::50])
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])


def test_worker_walks_20_to_60_m_from_the_beacon_at_1_2_m_s(walk, times):
    parts = walk.body(times)
    T_beacon_fixture = T_inv(walk.site.T_world_beacon) @ parts["fixture"]
    dist = np.linalg.norm(T_beacon_fixture[:, :3, 3], axis=1)
    assert dist.min() >= 19.5 and dist.max() <= 60.5
    pelvis = parts["pelvis"][:, :3, 3]
    speed = np.linalg.norm(np.diff(pelvis[:, :2], axis=0), axis=1) / 0.01
    walking = speed > 0.5
    assert abs(np.median(speed[walking]) - 1.2) < 0.05


def test_full_outages_have_the_fixed_lengths(walk):
    lengths = [round(o.seconds, 6) for o in walk.outages]
    assert lengths == list(DEFAULT_OUTAGES_S)
    status = walk.pt_status(np.array([(o.start_s + o.end_s) / 2 for o in walk.outages]))
    assert (status == "N").all()


def test_transmitter_moves_at_most_15_mm_and_3_degrees_during_outages(walk):
    for o in walk.outages:
        t = np.linspace(o.start_s, o.end_s - 1e-6, 200)
        T_tx = walk.body(t)["transmitter"]
        rel = T_inv(T_tx[0]) @ T_tx
        assert np.linalg.norm(rel[:, :3, 3], axis=1).max() <= 0.015
        assert np.degrees(Rotation.from_matrix(rel[:, :3, :3]).magnitude()).max() <= 3.0
        assert np.linalg.norm(rel[-1, :3, 3]) > 0.005  # it does move


def test_partial_occlusions_hide_one_or_two_pts_while_walking(walk):
    assert len(walk.partials) >= 5
    for p in walk.partials:
        assert 1 <= len(p.hidden) <= 2
        mid = walk.pt_status(np.array([(p.start_s + p.end_s) / 2]))[0]
        assert (mid != "V").sum() == len(p.hidden)


def test_reference_receiver_rides_on_the_fixture_at_X(walk, times):
    parts = walk.body(times[::97])
    X = T_inv(parts["fixture"]) @ parts["rx1"]
    np.testing.assert_allclose(X, np.broadcast_to(walk.site.X_fixture_refrx, X.shape), atol=1e-12)


def test_magnetic_noise_follows_range_law():
    sc = Scenario("default", seconds=10.0, seed=1)
    T = np.tile(np.eye(4), (2, 1, 1))
    T[0, :3, 3] = [0.5, 0.0, 0.0]
    T[1, :3, 3] = [1.0, 0.0, 0.0]
    far = np.tile(np.eye(4), (2, 1, 1))
    far[:, :3, 3] = [0.0, 100.0, 0.0]  # far from the metal zone
    _, _, sig_p, sig_r = sc.magnetic_errors(T, far)
    np.testing.assert_allclose(sig_p, [0.0005, 0.0005 * 16])
    np.testing.assert_allclose(np.degrees(sig_r), [0.1, 0.8])


def test_distortion_bounded_and_metal_zone_strong(walk, times):
    rx = walk.rx_poses(times)
    parts = walk.body(times)
    worst_field, worst_metal = 0.0, 0.0
    mag = MagneticNoise()
    for a in walk.addresses:
        d_p, d_r, _, _ = walk.magnetic_errors(rx[a], parts[f"rx{a}"])
        dist = np.linalg.norm(parts[f"rx{a}"][:, :3, 3] - walk.site.metal_zone_m, axis=1)
        far = dist > 6 * walk.site.metal_zone_sigma_m
        worst_field = max(worst_field, np.linalg.norm(d_p[far], axis=1).max())
        worst_metal = max(worst_metal, np.linalg.norm(d_p, axis=1).max())
        assert np.linalg.norm(d_r[far], axis=1).max() <= mag.field_rot_rad + 1e-9
    assert worst_field <= 0.003 + 1e-9
    assert 0.010 < worst_metal <= 0.023


def test_laser_noise_is_0_2_mm_per_axis(walk):
    rng = np.random.default_rng(0)
    block = sample_laser(walk, np.linspace(1.0, 4.0, 2000), rng)
    err = (block.pts_m - block.true_pts_m).reshape(-1, 3)
    np.testing.assert_allclose(err.std(axis=0), 0.0002, rtol=0.05)


def test_magnetic_samples_are_close_to_truth(walk):
    rng = np.random.default_rng(0)
    t = np.linspace(1.0, 4.0, 600)
    block = sample_magnetic(walk, t, np.tile([1, 2, 3], 200), rng)
    err = np.linalg.norm(block.pos_m - block.true_pos_m, axis=1)
    assert np.median(err) < 0.01
    assert np.allclose(np.linalg.norm(block.quat_wxyz, axis=1), 1.0)


def test_calibration_scenario_holds_still_at_stations():
    sc = Scenario("calibration", seconds=60.0, seed=2)
    assert len(sc.station_windows_s) >= 10
    for a, b in sc.station_windows_s:
        parts = sc.body(np.linspace(a, b, 20))
        p = parts["fixture"][:, :3, 3]
        assert np.ptp(p, axis=0).max() < 1e-12
        assert np.ptp(parts["transmitter"][:, :3, 3], axis=0).max() == 0.0
    starts = [sc.body(np.array([a]))["fixture"][0] for a, _ in sc.station_windows_s]
    angles = [
        np.degrees(Rotation.from_matrix((T_inv(starts[0]) @ T)[:3, :3]).magnitude())
        for T in starts[1:]
    ]
    assert min(angles) > 10.0


def test_bad_scenario_arguments_are_refused():
    with pytest.raises(ValueError, match="receivers"):
        Scenario(receivers=31)
    with pytest.raises(ValueError, match="unknown scenario"):
        Scenario("nope")  # type: ignore[arg-type]


def test_the_walking_speed_is_the_pelvis_speed_over_the_floor():
    sc = Scenario("default", seconds=120.0, seed=3)
    t = np.arange(1.0, 119.0, 0.5)
    dt = 0.01
    xy = sc.body(np.concatenate([t, t + dt]))["pelvis"][:, :2, 3]
    moved = np.linalg.norm(xy[len(t) :] - xy[: len(t)], axis=1) / dt
    speed = sc.walking_speed_m_s(t + dt / 2)
    assert speed.max() > 1.0 and speed.min() < 0.05  # walks and stops
    np.testing.assert_allclose(moved, speed, atol=0.02)
