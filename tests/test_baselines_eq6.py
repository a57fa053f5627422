"""The baselines on noise-free synthetic data: the paper's scheme is eq. (6), hold holds."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hybridd.emulator.scenario import fixture_points_m
from hybridd.fusion.estimator import EstimatorConfig, ObjectEstimator
from hybridd.fusion.hold import HoldEstimator
from hybridd.fusion.modes import ModeTracker, make_estimator
from hybridd.fusion.observations import LaserObservation, MagneticObservation
from hybridd.fusion.paper import PaperEstimator, PaperOptions
from hybridd.geometry import T_from_Rp, T_inv, los_recovery
from hybridd.geometry.fixture import FixtureGeometry

FRAME_NS = 22_000_000
SLOT_NS = 5_000_000
FIXES = 5  # laser frames that see the fixture, then an outage


def random_T(rng, scale_m):
    return T_from_Rp(Rotation.random(rng=rng).as_matrix(), rng.uniform(-scale_m, scale_m, 3))


def small_T(rng, rot_rad, pos_m):
    return T_from_Rp(
        Rotation.from_rotvec(rng.normal(scale=rot_rad, size=3)).as_matrix(),
        rng.normal(scale=pos_m, size=3),
    )


class World:
    """A still transmitter, a fixture that jumps once per laser frame, a hand.

    Every pose is constant within a frame (t_{k-1}, t_k], so the readings in a
    frame are all alike and the paper's box average is exact.
    """

    def __init__(self, seed: int, frames: int = 12) -> None:
        rng = np.random.default_rng(seed)
        pts = fixture_points_m()
        self.config = EstimatorConfig(
            X_fixture_refrx=random_T(rng, 0.08),
            fixture=FixtureGeometry(pts, (1, 2, 3)),
            components={2: "hand"},
        )
        self.X = self.config.X_fixture_refrx
        self.T_world_tx = random_T(rng, 5.0)
        T_wf0 = self.T_world_tx @ T_from_Rp(np.eye(3), [0.0, 0.0, 0.7])
        T_wh0 = self.T_world_tx @ T_from_Rp(np.eye(3), [0.3, 0.2, 0.1])
        self.T_wf, self.T_wh = [], []
        for _ in range(frames):
            T_wf0 = T_wf0 @ small_T(rng, 0.05, 0.02)
            T_wh0 = T_wh0 @ small_T(rng, 0.1, 0.03)
            self.T_wf.append(T_wf0)
            self.T_wh.append(T_wh0)
        self.t_ns = [(k + 1) * FRAME_NS for k in range(frames)]

    def readings(self, k: int) -> list[MagneticObservation]:
        """Reference and hand readings inside frame k, before its epoch."""
        T_tx_ref = T_inv(self.T_world_tx) @ self.T_wf[k] @ self.X
        T_tx_hand = T_inv(self.T_world_tx) @ self.T_wh[k]
        out = []
        for j, (addr, T) in enumerate([(1, T_tx_ref), (2, T_tx_hand), (1, T_tx_ref)]):
            t = self.t_ns[k] - FRAME_NS + (j + 1) * SLOT_NS
            out.append(MagneticObservation(t, addr, T[:3, :3].copy(), T[:3, 3].copy()))
        return out

    def laser(self, k: int) -> LaserObservation:
        if k >= FIXES:
            return LaserObservation(self.t_ns[k], (), np.zeros((0, 3)), 0)
        s = self.config.fixture.pts_fixture_m
        T = self.T_wf[k]
        return LaserObservation(self.t_ns[k], (1, 2, 3), s @ T[:3, :3].T + T[:3, 3], 3)

    def feed(self, est, k: int) -> list:
        """Frame k's readings, then its laser cycle (late, as on the wire)."""
        out = []
        for obs in self.readings(k):
            out.extend(est.observe(obs))
        out.extend(est.observe(self.laser(k)))
        return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_paper_bridges_the_outage_by_eq6_exactly(seed):
    w = World(seed)
    est = PaperEstimator("obj", w.config, PaperOptions(kalman=False))
    a = FIXES - 1
    for k in range(len(w.t_ns)):
        poses = {p.component: p for p in w.feed(est, k)}
        head, hand = poses["head"], poses["hand"]
        if k >= FIXES:
            T_tx_ref = [T_inv(w.T_world_tx) @ w.T_wf[i] @ w.X for i in (a, k)]
            A_ab = T_inv(T_tx_ref[0]) @ T_tx_ref[1]
            expected = los_recovery(w.T_wf[a], w.X, A_ab)
            np.testing.assert_allclose(est.raw["head"], expected, atol=1e-12)
            # within laser_fresh_ns of the fix a pose still counts as laser, as in the main one
            age_ms = (k - a) * FRAME_NS / 1e6
            assert head.bridged_ms == (pytest.approx(age_ms) if age_ms > 50 else 0.0)
        # a still transmitter: eq. (6) is exact, and so is eq. (1) for the hand
        np.testing.assert_allclose(head.T_world(), w.T_wf[k], atol=1e-9)
        np.testing.assert_allclose(hand.T_world(), w.T_wh[k], atol=1e-9)
        assert head.t_ns == w.t_ns[k]
        assert head.source == ("laser" if k - a <= 2 else "bridged")


def test_paper_kalman_filter_smooths_positions_and_trusts_less_without_los():
    w = World(3, frames=14)
    est = PaperEstimator("obj", w.config)
    var = {}
    for k in range(len(w.t_ns)):
        poses = {p.component: p for p in w.feed(est, k)}
        head = poses["head"]
        # orientation passes through unfiltered: exactly eq. (1) / eq. (6)
        np.testing.assert_allclose(head.R_world, w.T_wf[k][:3, :3], atol=1e-9)
        var[k] = np.trace(head.cov[3:, 3:])
        assert np.linalg.norm(head.p_world_m - w.T_wf[k][:3, 3]) < 0.05
    assert var[FIXES + 5] > 10.0 * var[FIXES - 1]  # measurement noise scaled up in the outage
    assert len(est.tracks) == 2


def test_paper_averages_the_readings_between_two_laser_frames():
    w = World(4)
    est = PaperEstimator("obj", w.config, PaperOptions(kalman=False))
    w.feed(est, 0)
    # frame 1: two hand readings 2 cm apart; the hand comes out at their mean
    T_tx_ref = T_inv(w.T_world_tx) @ w.T_wf[1] @ w.X
    T_tx_hand = T_inv(w.T_world_tx) @ w.T_wh[1]
    t0 = w.t_ns[1] - FRAME_NS
    est.observe(MagneticObservation(t0 + SLOT_NS, 1, T_tx_ref[:3, :3], T_tx_ref[:3, 3]))
    for j, dx in enumerate((-0.01, 0.01)):
        p = T_tx_hand[:3, 3] + [dx, 0.0, 0.0]
        est.observe(MagneticObservation(t0 + (2 + j) * SLOT_NS, 2, T_tx_hand[:3, :3], p))
    later = T_tx_hand[:3, 3] + [0.5, 0.0, 0.0]  # measured after the epoch: next frame's
    est.observe(MagneticObservation(w.t_ns[1] + 1, 2, T_tx_hand[:3, :3], later))
    poses = {p.component: p for p in est.observe(w.laser(1))}
    np.testing.assert_allclose(poses["hand"].T_world(), w.T_wh[1], atol=1e-9)
    assert est.pending[2] and est.pending[2][0].t_ns == w.t_ns[1] + 1


def test_hold_holds_the_last_fix_and_puts_components_by_eq1():
    w = World(5)
    est = HoldEstimator("obj", w.config)
    a = FIXES - 1
    for k in range(len(w.t_ns)):
        poses = w.feed(est, k)
        heads = [p for p in poses if p.component == "head"]
        hands = [p for p in poses if p.component == "hand"]
        for h in heads:
            np.testing.assert_allclose(h.T_world(), w.T_wf[min(k, a)], atol=1e-9)
        assert bool(hands) == (k > 0)  # frame k's readings come before frame k's fix
        T_fix = w.T_wf[min(k - 1, a)]
        for h in hands:
            # the held fixture with the current readings: T_wf(fix) X inv(ref(k)) hand(k)
            T_tx_ref = T_inv(w.T_world_tx) @ w.T_wf[k] @ w.X
            T_tx_hand = T_inv(w.T_world_tx) @ w.T_wh[k]
            expected = T_fix @ w.X @ T_inv(T_tx_ref) @ T_tx_hand
            np.testing.assert_allclose(h.T_world(), expected, atol=1e-9)
        if k > a + 2:
            assert heads and all(h.source == "bridged" for h in heads)
    # the held pose's uncertainty grows with its age
    first, last = (est._head(w.t_ns[i]) for i in (a, len(w.t_ns) - 1))
    assert np.trace(last.cov) > np.trace(first.cov) * 100


def test_make_estimator_and_mode_tracker():
    w = World(6)
    assert isinstance(make_estimator("hybridd", "o", w.config), ObjectEstimator)
    assert isinstance(make_estimator("paper", "o", w.config), PaperEstimator)
    assert (
        make_estimator("paper", "o", w.config, PaperOptions(kalman=False)).options.kalman is False
    )
    assert isinstance(make_estimator("hold", "o", w.config), HoldEstimator)
    with pytest.raises(ValueError, match="unknown estimator mode"):
        make_estimator("kalman", "o", w.config)
    tracker = ModeTracker([], [], "hold")
    assert tracker.mode == "hold" and tracker.estimators == {}


@pytest.mark.parametrize("cls", [PaperEstimator, HoldEstimator])
def test_baselines_are_deterministic(cls):
    def run():
        w = World(7)
        est = cls("obj", w.config)
        return [p for k in range(len(w.t_ns)) for p in w.feed(est, k)]

    a, b = run(), run()
    assert len(a) == len(b) > 20
    for p, q in zip(a, b, strict=True):
        assert (p.component, p.t_ns, p.source, p.accuracy_ok) == (
            q.component,
            q.t_ns,
            q.source,
            q.accuracy_ok,
        )
        assert p.R_world.tobytes() == q.R_world.tobytes()
        assert p.p_world_m.tobytes() == q.p_world_m.tobytes()
        assert p.cov.tobytes() == q.cov.tobytes()
