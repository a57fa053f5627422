"""Two beacon pairs along the floor: the worker walks out of one's reach into the other's,
or through a gap between them."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hybridd.config.emulated import emulated_config
from hybridd.config.model import HybriddConfig
from hybridd.config.specs import plan
from hybridd.emulator.beacons import OVERLAP_M, SPLIT_X_M, BeaconView, beacon_pairs
from hybridd.emulator.scenario import Scenario, default_site
from hybridd.evaluation.metrics import errors_against_truth, in_band, nees
from hybridd.evaluation.replay import (
    emulated_session,
    estimator_config_for_truth,
    replay,
    tracker_for_truth,
)
from hybridd.evaluation.truth import scenario_for
from hybridd.fusion.object_filter import T_V, TX0, ObjectFilter, ProcessNoise

LO_X, HI_X = SPLIT_X_M - OVERLAP_M / 2, SPLIT_X_M + OVERLAP_M / 2


@pytest.fixture(scope="module")
def session():
    return emulated_session(seconds=45.0, seed=1, beacon_pairs=2)  # x 28 -> 60 m


def _head(session, chunks=None):
    """The head's errors (visible phase) and sources, by stretch of floor."""
    if chunks is not None:
        session = replace(session, capture=replace(session.capture, chunks=chunks))
    header = session.header
    cfg = estimator_config_for_truth(header)
    poses = replay(session, tracker_for_truth(header, cfg))
    scenario = scenario_for(header)
    head = errors_against_truth(poses, scenario, header, cfg)["head"]
    x = scenario.body(head.t_s)["fixture"][:, 0, 3]
    by_t = sorted((p for p in poses if p.component == "head"), key=lambda p: p.t_ns)
    source = np.array([p.source for p in by_t])
    ok = np.array([p.accuracy_ok for p in by_t])
    visible = head.phase == "visible"
    stretches = {"first": x < LO_X, "both": (x >= LO_X) & (x <= HI_X), "second": x > HI_X}
    return {k: (head.pos_mm[m & visible], source[m & visible], ok[m & visible])
            for k, m in stretches.items()}  # fmt: skip


def test_each_pair_sees_only_its_stretch_in_its_own_frame():
    scenario = Scenario("default", seconds=45.0, seed=1)
    first, second = (BeaconView(scenario, p) for p in beacon_pairs(scenario.site, 2))
    t = np.arange(0.0, 45.0, 0.1)
    x = scenario.body(t)["fixture"][:, 0, 3]
    assert (x < LO_X).any() and (x > HI_X).any()  # the walk crosses from one to the other
    plain = scenario.pt_status(t)
    assert (first.pt_status(t)[x > HI_X] == "N").all()
    assert (second.pt_status(t)[x < LO_X] == "N").all()
    both = (x >= LO_X) & (x <= HI_X)
    assert (first.pt_status(t)[both] == plain[both]).all()
    assert (second.pt_status(t)[both] == plain[both]).all()
    # the same PTs in each pair's beacon frame: one world point
    for view in (first, second):
        T_wb = view.pair.T_world_beacon
        pts_world = view.pts_beacon_m(t) @ T_wb[:3, :3].T + T_wb[:3, 3]
        np.testing.assert_allclose(pts_world, scenario.pts_beacon_m(t, np.eye(4)), atol=1e-9)
    (one,) = beacon_pairs(scenario.site, 1)  # the default floor: the site's beacon, everywhere
    np.testing.assert_array_equal(one.T_world_beacon, scenario.site.T_world_beacon)
    assert one.x_range_m == (-np.inf, np.inf)


def test_the_emulated_config_has_a_laser_per_pair():
    ports = {"laser": "/dev/a", "laser2": "/dev/b", "magnetic": "/dev/c"}
    cfg = HybriddConfig.model_validate(emulated_config(ports))
    p = plan(cfg, Path("."))
    assert [spec.port for spec in p.lasers] == ["laser", "laser2"]
    pairs = beacon_pairs(default_site(), 2)
    for spec, pair in zip(p.lasers, pairs, strict=True):
        np.testing.assert_allclose(spec.T_world_beacon, pair.T_world_beacon, atol=1e-12)
    assert p.objects[0].lasers == ()  # the worker: seen by every laser


def test_the_head_is_tracked_by_the_laser_along_the_whole_floor(session):
    assert len(session.capture.chunks["laser2"]) > 1000
    for name, (err_mm, source, ok) in _head(session).items():
        assert len(err_mm) > 300, name
        assert (source == "laser").all(), name
        rms = float(np.sqrt(np.mean(err_mm**2)))
        assert rms < 2.0, (name, rms)  # one pair's figure (README: 0.9 mm)
        assert np.percentile(err_mm, 99) < 6.0, name  # no jump where the two pairs meet
        assert ok.mean() > 0.99, name


def test_without_the_second_pair_its_stretch_is_an_outage(session):
    chunks = dict(session.capture.chunks)
    chunks["laser2"] = []
    head = _head(session, chunks)
    err_mm, source, ok = head["second"]
    assert (source != "laser").mean() > 0.95
    assert np.sqrt(np.mean(err_mm**2)) > 100.0  # walking away unseen: metres off in the end
    assert (~ok).mean() > 0.95  # ... and flagged as beyond the limit


# ------------------------------------------------------------ a gap between the two pairs


@pytest.fixture(scope="module")
def gap_session():
    # the pairs 6 m apart: the worker walks through the gap, unseen, on the upper straight
    # 63.3-68.3 s into the scenario (seed 1), heading -x at 1.1-1.2 m/s, without stopping
    return emulated_session(seconds=70.0, seed=1, beacon_pairs=2, beacon_overlap_m=-6.0)


def test_a_worker_walking_through_a_gap_walks_on_with_an_honest_covariance(gap_session):
    header = gap_session.header
    cfg = estimator_config_for_truth(header)
    poses = replay(gap_session, tracker_for_truth(header, cfg))
    scenario = scenario_for(header)
    head = errors_against_truth(poses, scenario, header, cfg)["head"]
    by_t = sorted((p for p in poses if p.component == "head"), key=lambda p: p.t_ns)
    bridged_s = np.array([p.bridged_ms for p in by_t]) / 1e3
    ok = np.array([p.accuracy_ok for p in by_t])
    crossing = (head.t_s > 63.0) & (head.t_s < 68.5) & (bridged_s > 0.05)
    assert 4.5 < bridged_s[crossing].max() < 5.5  # the gap's 5 s
    at_2s = crossing & (np.abs(bridged_s - 2.0) < 0.05)
    err_2s = float(np.mean(head.pos_mm[at_2s]))
    # coming to rest as after a stop-and-bend, the head was 2.0 m behind by then
    assert err_2s < 700.0, err_2s
    # the covariance grows with the distance walked: NEES mostly in band (was 3 %)
    assert in_band(nees(head.where(crossing))) > 0.5
    assert not ok[crossing].any()  # and flagged throughout
    # back in sight: laser-tracked again at once
    after = (head.t_s > 69.0) & (head.phase == "visible")
    assert after.sum() > 30 and np.sqrt(np.mean(head.pos_mm[after] ** 2)) < 3.0


def test_an_outage_walks_on_only_if_it_began_walking():
    n = ProcessNoise()
    f = ObjectFilter(np.eye(4), n)
    f.init_fixture(0, np.eye(3), np.zeros(3), np.eye(6) * 1e-8)
    f.init_transmitter(np.eye(3), np.array([0.3, 0.0, 0.0]), 1e-3, 1e-3)
    unknown = ObjectFilter(np.eye(4), n)
    unknown.restore(f.snapshot())  # its velocity's prior, 1 m/s: no reading has told it yet
    unknown.x[36:39] = (2.0, 0.0, -1.0)  # what a bending fixture's extrapolation leaves
    unknown.freeze_motion = True
    unknown.predict(1_000_000_000)
    assert unknown.in_outage and unknown.walk == 0.0
    assert np.hypot(*unknown.x[36:38]) < 0.1  # coming to rest, as after a stop
    f.P[T_V, T_V] = np.eye(3) * 0.15**2  # known, as walking it is (0.1-0.2 m/s)
    rest = ObjectFilter(np.eye(4), n)
    rest.restore(f.snapshot())
    rest.x[36:39] = (0.0, 0.0, 0.05)
    rest.freeze_motion = True
    rest.predict(1_000_000_000)  # standing when the outage began, 1 s into it
    for speed, walk in ((0.0, 0.0), (0.6, 0.5), (1.2, 1.0)):
        g = ObjectFilter(np.eye(4), n)
        g.restore(f.snapshot())
        g.x[36:39] = (speed * 0.6, speed * 0.8, 0.05)  # the transmitter's velocity, world
        g.freeze_motion = True  # the outage begins
        g.predict(1_000_000_000)  # 1 s into it
        assert g.in_outage and g.walk == pytest.approx(walk)
        # the vertical velocity and its variance come to rest as in any outage
        assert g.x[38] == 0.0 or walk == 0.0
        vz = TX0 + 8  # the transmitter's vertical velocity in the error state
        assert g.P[vz, vz] == pytest.approx(rest.P[vz, vz], rel=1e-12)
        C = g.drift_cov(g.x[33:36].copy())
        if walk == 0.0:
            np.testing.assert_array_equal(g.x[36:38], 0.0)  # at rest, as after a stop
            np.testing.assert_array_equal(C, rest.drift_cov(rest.x[33:36].copy()))
            continue
        # walks on: the mean's velocity decays at the blended rate, level
        rate = walk / n.tx_v_tau_walking_s + (1 - walk) / n.tx_v_tau_outage_s
        np.testing.assert_allclose(np.hypot(g.x[36], g.x[37]), speed * np.exp(-rate), rtol=1e-9)

        # its covariance: the mean square error if the worker walks on or stops, along the
        # heading, the heading's uncertainty across it, nothing added vertically
        def walked(tau, v=speed):
            return v * tau * (1 - np.exp(-1.0 / tau))

        p_on = walk * n.tx_walk_on_probability
        d_mean, d_rest, d_on = walked(1 / rate), walked(n.tx_v_tau_outage_s), speed * 1.0
        along = (1 - p_on) * (d_mean - d_rest) ** 2 + p_on * (d_on - d_mean) ** 2
        across = p_on * (n.tx_walk_heading_sigma_rad * d_on) ** 2
        u = np.array([0.6, 0.8])
        w = np.array([-0.8, 0.6])
        np.testing.assert_allclose(u @ g.walk_cov_xy @ u, along, rtol=1e-9)
        np.testing.assert_allclose(w @ g.walk_cov_xy @ w, across, rtol=1e-9, atol=1e-15)
        # the stop-and-bend drift, the same here (each at its own transmitter: no lever)
        bounded = rest.drift_cov(rest.x[33:36].copy())
        np.testing.assert_allclose(C - bounded, np.pad(g.walk_cov_xy, ((3, 1), (3, 1))),
                                   atol=1e-15)  # fmt: skip
        snap = g.snapshot()  # the walk is part of the state a late observation rewinds to
        h = ObjectFilter(np.eye(4), n)
        h.restore(snap)
        assert (h.in_outage, h.walk, h.walk_heading_xy, h.outage_s) == (
            g.in_outage, g.walk, g.walk_heading_xy, g.outage_s)  # fmt: skip
        np.testing.assert_array_equal(h.walk_cov_xy, g.walk_cov_xy)
        h.predict(1_500_000_000)  # carrying on after a restore: the outage does not restart
        assert h.outage_s == pytest.approx(1.5) and h.walk == g.walk
        g.end_outage()
        assert (g.in_outage, g.walk, g.outage_s) == (False, 0.0, 0.0)
        assert not g.walk_cov_xy.any() and g.drift_cov(g.x[33:36].copy()) is None
