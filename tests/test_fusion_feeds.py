"""The feeds and the magnetic noise model give what their first, plainer versions gave.

They were rewritten for speed (one pass over the fixes, no matmul dispatch
for a three-element dot): each is checked here bit for bit against the
plain formula it replaced.
"""

from __future__ import annotations

import math

import numpy as np

from hybridd.fusion.feeds import LaserFeed, MagneticFeed
from hybridd.fusion.kernels import quat3
from hybridd.fusion.noise import MagneticNoiseModel
from hybridd.records import LaserCycle, MagneticRecord, TransponderFix
from hybridd.timebase import LaserClock, SlotClock


def _plain_sigmas(model: MagneticNoiseModel, p: np.ndarray) -> tuple[float, float]:
    ratio = math.sqrt(float(p @ p)) / model.ref_range_m
    return (
        math.hypot(model.pos_sigma_m * ratio**model.pos_exponent, model.pos_floor_m),
        math.hypot(model.rot_sigma_rad * ratio**model.rot_exponent, model.rot_floor_rad),
    )


def test_sigmas_are_the_plain_formula_bit_for_bit():
    model = MagneticNoiseModel()
    rng = np.random.default_rng(0)
    for T in rng.normal(0.0, 1.0, (2000, 4, 4)) * rng.choice([1e-3, 1.0, 1e3], (2000, 1, 1)):
        for p in (T[:3, 3], T[3, :3], T[:3, 3].copy()):  # columns (paper.py), rows, copies
            assert model.sigmas(p) == _plain_sigmas(model, p)


def _plain_laser_observations(feed: LaserFeed, cycle: LaserCycle) -> dict:
    out = {}
    for name, ids in feed.objects.items():
        mine = [f for f in cycle.fixes if f.pt_id in ids]
        valid = [f for f in mine if f.status == "V" and f.pos_m is not None]
        seen = sum(f.status != "N" for f in mine)
        pts = np.array([f.pos_m for f in valid], float).reshape(-1, 3)
        out[name] = (tuple(f.pt_id for f in valid), pts @ feed.R_wb.T + feed.p_wb, seen)
    return out


def test_laser_feed_splits_and_maps_cycles_as_the_plain_version():
    rng = np.random.default_rng(1)
    T = np.eye(4)
    T[:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    T[:3, 3] = rng.normal(0.0, 5.0, 3)
    feed = LaserFeed(T, LaserClock(2_000_000, 86806), {"a": (1, 2, 3, 4), "b": (5, 6), "c": ()})
    for seq in range(500):
        fixes = []
        for pt_id in range(1, 8):
            status = str(rng.choice(["V", "V", "A", "B", "N"]))
            pos = tuple(rng.normal(0.0, 3.0, 3).tolist()) if status == "V" else None
            fixes.append(TransponderFix(pt_id, status, pos))
        cycle = LaserCycle(seq, seq * 22000, seq * 22000, tuple(fixes), 10**12 + seq * 22_000_000)
        got = feed.observations(cycle)
        want = _plain_laser_observations(feed, cycle)
        assert got.keys() == want.keys()
        for name, (pt_ids, pts_world, seen) in want.items():
            obs = got[name]
            assert (obs.pt_ids, obs.seen) == (pt_ids, seen)
            assert obs.pts_world_m.shape == pts_world.shape == (len(pt_ids), 3)
            assert obs.pts_world_m.dtype == np.float64
            assert np.array_equal(obs.pts_world_m, pts_world)


def test_magnetic_feed_gives_float_positions_and_the_rotation_matrix():
    clock = SlotClock([1, 2], slot_ns=5_000_000, latency_ns=0, byte_ns=0, record_bytes=15)
    feed = MagneticFeed(clock, [1, 2])
    obs = feed.observation(MagneticRecord(2, (0, 1, 0), (0.9, 0.1, -0.2, 0.3), 10**12))
    assert obs.address == 2
    assert obs.p_tx_rx_m.dtype == np.float64 and obs.p_tx_rx_m.tolist() == [0.0, 1.0, 0.0]
    assert np.array_equal(obs.R_tx_rx, quat3(0.9, 0.1, -0.2, 0.3))


def test_a_reading_whose_quaternion_is_no_rotation_is_skipped_and_counted():
    """Bits flipped inside a record whose framing held: all-zero or far from unit words are
    no rotation's (the device's are unit within 14 bits); skipped, not a tracker error."""
    from hybridd.evaluation.replay import emulated_session, objects_for_truth, specs_for_truth
    from hybridd.fusion.tracker import Tracker

    clock = SlotClock([1, 2], slot_ns=5_000_000, latency_ns=0, byte_ns=0, record_bytes=15)
    feed = MagneticFeed(clock, [1, 2])
    assert feed.observation(MagneticRecord(1, (0, 1, 0), (0.0, 0.0, 0.0, 0.0), 10**12)) is None
    assert (
        feed.observation(MagneticRecord(2, (0, 1, 0), (1.0, 0.5, 0.0, 0.0), 10**12 + 5_000_000))
        is None
    )
    # the slots were taken all the same: the next reading is stamped one cycle on
    ok = feed.observation(MagneticRecord(1, (0, 1, 0), (1.0, 0.0, 0.0, 0.0), 10**12 + 10_000_000))
    after = clock.measured_ns(MagneticRecord(2, (0, 1, 0), (1.0, 0, 0, 0), 10**12 + 15_000_000))
    assert ok is not None and after - ok.t_ns == 5_000_000
    session = emulated_session(seconds=2.0, seed=1)
    lasers, _ = specs_for_truth(session.header)
    (obj,) = objects_for_truth(session.header)
    tracker = Tracker(lasers, [obj])
    assert (
        tracker.on_record(obj.magnetic_port, MagneticRecord(1, (0, 1, 0), (0.0,) * 4, 10**12)) == []
    )
    assert tracker.stats.bad_readings == 1
