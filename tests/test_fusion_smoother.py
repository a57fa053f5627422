"""The offline smoother: the two passes' fusion, time mirroring, and what it buys on a session."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hybridd.emulator.scenario import Scenario
from hybridd.evaluation.metrics import errors_against_truth, in_band, nees
from hybridd.evaluation.replay import (
    emulated_session,
    estimator_config_for_truth,
    replay,
    smoothed,
    specs_for_truth,
    tracker_for_truth,
)
from hybridd.evaluation.truth import scenario_for
from hybridd.fusion.estimator import AccuracyLimit, ObjectEstimator
from hybridd.fusion.observations import LaserObservation, MagneticObservation, PoseEstimate
from hybridd.fusion.smoother import ObservationLog, SessionSmoother, fuse, mirrored
from hybridd.fusion.tracker import Tracker


def _pose(rotvec, p, cov, source="bridged", bridged_ms=100.0, v=(0.0, 0.0, 0.0)) -> PoseEstimate:
    R = Rotation.from_rotvec(rotvec).as_matrix()
    z = np.zeros(3)
    return PoseEstimate(
        "w", "head", 5, R, np.array(p, float), np.array(v, float), z, cov, source, bridged_ms, True
    )


@pytest.fixture(scope="module")
def config():
    return estimator_config_for_truth(emulated_session(seconds=1.0, seed=3).header)


def test_two_equal_estimates_fuse_to_their_middle_with_half_the_covariance(config):
    cov = np.diag([1e-4, 2e-4, 3e-4, 1e-6, 2e-6, 3e-6])
    f = _pose([0.0, 0.0, 0.0], [1.0, 2.0, 3.0], cov, v=(1.0, 0.0, 0.0))
    # the backward pass's velocity is the mirrored one: -v
    b = _pose([0.0, 0.0, 0.02], [1.002, 2.0, 3.0], cov, source="laser", bridged_ms=30.0,
              v=(-1.0, 0.0, 0.0))  # fmt: skip
    (s,) = fuse([f], [b], config.limits)
    np.testing.assert_allclose(s.p_world_m, [1.001, 2.0, 3.0], atol=1e-12)
    rv = Rotation.from_matrix(s.R_world).as_rotvec()
    np.testing.assert_allclose(rv, [0.0, 0.0, 0.01], atol=1e-12)
    np.testing.assert_allclose(s.cov, cov / 2, rtol=1e-12, atol=1e-20)
    np.testing.assert_allclose(s.v_world_m_s, [1.0, 0.0, 0.0])
    assert s.source == "laser" and s.bridged_ms == 30.0  # the nearest fix, either side
    assert s.t_ns == f.t_ns and s.component == "head"


def test_a_sure_estimate_outweighs_a_vague_one(config):
    sure = np.diag([1e-8] * 3 + [1e-10] * 3)
    vague = np.diag([1e-2] * 3 + [1e-2] * 3)
    f = _pose([0.0, 0.1, 0.0], [0.0, 0.0, 0.0], vague)
    b = _pose([0.0, 0.0, 0.0], [0.5, 0.0, 0.0], sure)
    (s,) = fuse([f], [b], config.limits)
    np.testing.assert_allclose(s.p_world_m, [0.5, 0.0, 0.0], atol=1e-6)
    assert np.linalg.norm(Rotation.from_matrix(s.R_world).as_rotvec()) < 1e-5
    assert np.all(s.cov.diagonal() <= sure.diagonal() * (1 + 1e-6))


def test_the_fused_accuracy_flag_follows_the_fused_covariance(config):
    limit = config.limits.get("head", AccuracyLimit())
    var = (limit.pos_m**2) / 3 * 1.5  # each pass alone over the limit, fused (half) within
    cov = np.diag([1e-8] * 3 + [var] * 3)
    (s,) = fuse(
        [_pose([0, 0, 0], [0, 0, 0], cov)], [_pose([0, 0, 0], [0, 0, 0], cov)], config.limits
    )
    assert s.accuracy_ok
    assert np.trace(cov[3:, 3:]) > limit.pos_m**2


def test_mirrored_reverses_order_and_time():
    a = MagneticObservation(10, 1, np.eye(3), np.zeros(3))
    b = LaserObservation(25, (1,), np.zeros((1, 3)), 1)
    m = mirrored([a, b], 35)
    assert [type(o) for o in m] == [LaserObservation, MagneticObservation]
    assert [o.t_ns for o in m] == [10, 25]
    assert a.t_ns == 10 and b.t_ns == 25  # the originals are left alone


@pytest.fixture(scope="module")
def session():
    return emulated_session(seconds=30.0, seed=1)  # outages of 0.5 and 1 s


def _rms_mm(series, mask) -> float:
    return float(np.sqrt(np.mean(series.pos_mm[mask] ** 2)))


def test_smoothing_a_session_beats_the_live_estimator_where_it_can(session):
    header = session.header
    scenario = scenario_for(header)
    config = estimator_config_for_truth(header)
    live = errors_against_truth(
        replay(session, tracker_for_truth(header, config)), scenario, header, config
    )
    smooth_poses = smoothed(session, config)
    smooth = errors_against_truth(smooth_poses, scenario, header, config)
    assert {p.component for p in smooth_poses} == {"head", "left_hand", "right_hand"}
    t = [p.t_ns for p in smooth_poses]
    assert t == sorted(t)
    (one_s,) = [o for o in Scenario(seconds=30.0, seed=1).outages if math.isclose(o.seconds, 1.0)]
    for comp in ("head", "left_hand", "right_hand"):
        lv, sm = live[comp], smooth[comp]
        # a pose wherever the live run gave one; the head also at every laser epoch (live,
        # most cycles arrive after a newer reading and give no pose of their own)
        assert np.isin(lv.t_s, sm.t_s).mean() > 0.99
        in_l = (lv.t_s > one_s.start_s) & (lv.t_s < one_s.end_s)
        in_s = (sm.t_s > one_s.start_s) & (sm.t_s < one_s.end_s)
        assert in_s.sum() > 20
        # over the outage: about half the live error (seed 1: head 14 -> 6 mm)
        assert _rms_mm(sm, in_s) < 0.7 * _rms_mm(lv, in_l), comp
    head_l, head_s = live["head"], smooth["head"]
    vis_l, vis_s = head_l.phase == "visible", head_s.phase == "visible"
    # with the laser in sight: interpolated between cycles, not extrapolated (0.9 -> 0.3 mm)
    assert _rms_mm(head_s, vis_s) < 0.5 * _rms_mm(head_l, vis_l)


def test_the_smoothed_head_covariance_is_consistent(session):
    """Each head pose's observation counts once (the backward pass's prediction is fused):
    its NEES is in the two-sided 95 % band as often as the live filter's. Fusing the two
    passes' estimates after the observation instead gives 83 % here."""
    header = session.header
    config = estimator_config_for_truth(header)
    smooth = errors_against_truth(smoothed(session, config), scenario_for(header), header, config)
    assert in_band(nees(smooth["head"])) > 0.88  # 0.906


def test_the_smoothed_hands_covariance_is_as_consistent_as_the_live_ones():
    """Both passes compose a hand with the same transmitter, whose error comes from the
    same readings: fused by covariance intersection, not as independent, the smoothed
    hands' NEES is in its band about as often as the live hands' (as independent: the
    right hand 45 % of the time, 53 % above, where live it is 78 %)."""
    session = emulated_session(seconds=30.0, seed=3)
    header = session.header
    config = estimator_config_for_truth(header)
    truth = scenario_for(header)
    live = errors_against_truth(replay(session, tracker_for_truth(header, config)), truth,
                                header, config)  # fmt: skip
    smooth = errors_against_truth(smoothed(session, config), truth, header, config)
    for hand in ("left_hand", "right_hand"):
        assert in_band(nees(smooth[hand])) > in_band(nees(live[hand])) - 0.05, hand
    assert in_band(nees(smooth["right_hand"])) > 0.7  # 0.80 (live 0.78)
    # the means are the information-weighted ones, as before: the smoothed hands no worse
    rms = {name: float(np.sqrt(np.mean(np.sum(e["left_hand"].err_pos_m ** 2, axis=1))))
           for name, e in (("live", live), ("smooth", smooth))}  # fmt: skip
    assert rms["smooth"] < rms["live"], rms


def test_predicting_the_head_changes_nothing(session):
    header = session.header
    config = estimator_config_for_truth(header)
    est = ObjectEstimator("worker", config)
    log = ObservationLog("worker", config)
    lasers, obj = specs_for_truth(header, config)
    tracker = Tracker(lasers, [obj], estimator_factory=lambda n, c: log)
    replay(session, tracker)
    obs = sorted(log.observations[:400], key=lambda o: o.t_ns)
    # the last reference reading: applying it publishes a head pose
    k = max(i for i, o in enumerate(obs) if isinstance(o, MagneticObservation) and o.address == 1)
    assert est.predicted_head(obs[0].t_ns) is None  # nothing to predict from yet
    for o in obs[:k]:
        est.observe(o)
    x, P, t = est.filter.x.copy(), est.filter.P.copy(), est.filter.t_ns
    frozen = est.filter.freeze_motion
    est.filter.freeze_motion = not frozen  # whatever it is, it is left so
    p = est.predicted_head(obs[k].t_ns)
    assert est.filter.freeze_motion is (not frozen)
    est.filter.freeze_motion = frozen
    assert p is not None and p.component == "head" and p.t_ns == obs[k].t_ns
    assert np.array_equal(est.filter.x, x) and np.array_equal(est.filter.P, P)
    assert est.filter.t_ns == t
    assert est.predicted_head(t - 1) is None  # before the filter's own instant
    # the pose the reading then gives starts from the prediction: close to it, and surer
    (after,) = [q for q in est.observe(obs[k]) if q.component == "head"]
    assert np.linalg.norm(after.p_world_m - p.p_world_m) < 0.005
    assert np.trace(after.cov) <= np.trace(p.cov)


def test_smoothing_is_deterministic_bit_for_bit(session):
    config = estimator_config_for_truth(session.header)
    a, b = smoothed(session, config), smoothed(session, config)
    assert len(a) == len(b) > 1000
    for x, y in zip(a, b, strict=True):
        assert x.t_ns == y.t_ns and x.component == y.component and x.source == y.source
        assert np.array_equal(x.R_world, y.R_world) and np.array_equal(x.p_world_m, y.p_world_m)
        assert np.array_equal(x.cov, y.cov)


def test_a_session_is_smoothed_a_segment_at_a_time_in_bounded_memory(session):
    """Segments of 8 s with 4 s pads: the poses come out while the capture is read, each
    once, in time order; the observations kept never exceed a segment and its pads; the
    result is the whole-session smoothing's, but near the segments' edges."""
    header = session.header
    config = estimator_config_for_truth(header)
    lasers, obj = specs_for_truth(header, config)
    smoother = SessionSmoother(lasers, [obj], segment_s=8.0, pad_s=4.0)
    (log,) = smoother.tracker.estimators.values()
    kept = []

    class Counting:  # the smoother, with the observations it keeps counted after each record
        def on_record(self, port, record, maybe_lost=False):
            out = smoother.on_record(port, record, maybe_lost)
            kept.append(len(log.observations))
            return out

    streamed = replay(session, Counting())
    seg = streamed + smoother.finish()
    assert len(streamed) > 0.5 * len(seg)  # out before the capture had been read
    keys = [(p.t_ns, p.component) for p in seg]
    assert len(set(keys)) == len(keys)
    assert [k[0] for k in keys] == sorted(k[0] for k in keys)
    # a segment plus its pads, 16 s of ~245 observations a second, not the whole 30 s
    assert max(kept) < 16.5 * 260
    whole = smoothed(session, config)
    assert len(set(keys) ^ {(p.t_ns, p.component) for p in whole}) < 0.005 * len(whole)
    scenario = scenario_for(header)
    a = errors_against_truth(seg, scenario, header, config)["head"]
    b = errors_against_truth(whole, scenario, header, config)["head"]
    assert _rms_mm(a, a.phase == "outage") < 1.1 * _rms_mm(b, b.phase == "outage")
    assert _rms_mm(a, a.phase == "visible") < 1.1 * _rms_mm(b, b.phase == "visible")


def test_a_segment_is_not_cut_inside_an_outage(session):
    """The 1 s outage at 23.1 s, a nominal cut in its middle and pads shorter than it:
    the cut waits for the laser's return, so both passes still bridge the whole outage."""
    header = session.header
    config = estimator_config_for_truth(header)
    lasers, obj = specs_for_truth(header, config)
    scenario = scenario_for(header)
    (outage,) = [o for o in scenario.outages if math.isclose(o.seconds, 1.0)]
    smoother = SessionSmoother(lasers, [obj], segment_s=23.6, pad_s=0.3)
    seg = replay(session, smoother) + smoother.finish()
    whole = smoothed(session, config)
    a = errors_against_truth(seg, scenario, header, config)["head"]
    b = errors_against_truth(whole, scenario, header, config)["head"]
    in_a = (a.t_s > outage.start_s) & (a.t_s < outage.end_s)
    in_b = (b.t_s > outage.start_s) & (b.t_s < outage.end_s)
    assert in_a.sum() == in_b.sum() > 20
    assert _rms_mm(a, in_a) < 1.05 * _rms_mm(b, in_b)


def test_several_objects_come_out_merged_in_time_order(session):
    """Two objects on one laser (the same worker's readings on a second port): each
    object's poses are what smoothing it alone gives, the two merged by time stamp."""
    header = session.header
    config = estimator_config_for_truth(header)
    lasers, obj = specs_for_truth(header, config)
    twin = replace(obj, name="twin", magnetic_port="magnetic2")
    chunks = {**session.capture.chunks, "magnetic2": session.capture.chunks["magnetic"]}
    options = {**session.driver_options, "magnetic2": session.driver_options["magnetic"]}
    both = replace(session, capture=replace(session.capture, chunks=chunks),
                   driver_options=options)  # fmt: skip
    smoother = SessionSmoother(lasers, [obj, twin], segment_s=8.0, pad_s=4.0)
    streamed = replay(both, smoother)
    out = streamed + smoother.finish()
    assert streamed and [p.t_ns for p in out] == sorted(p.t_ns for p in out)
    alone = SessionSmoother(lasers, [obj], segment_s=8.0, pad_s=4.0)
    single = replay(session, alone) + alone.finish()
    for name in ("worker", "twin"):
        mine = [p for p in out if p.object == name]
        assert [(p.t_ns, p.component) for p in mine] == [(p.t_ns, p.component) for p in single]
        for a, b in zip(mine, single, strict=True):
            assert np.array_equal(a.p_world_m, b.p_world_m)


def _without_laser(session, lo_s: float, hi_s: float):
    """The session with the laser controller's bytes between lo_s and hi_s taken out."""
    t0 = session.capture.chunks["laser"][0][0]
    lo, hi = t0 + int(lo_s * 1e9), t0 + int(hi_s * 1e9)
    chunks = dict(session.capture.chunks)
    chunks["laser"] = [c for c in chunks["laser"] if not lo <= c[0] < hi]
    return replace(session, capture=replace(session.capture, chunks=chunks))


def test_an_outage_longer_than_segments_is_bridged_throughout(session):
    """The laser gone for 18 s, segments of 4 s: the forward pass carries on through it as
    the live run does (no segment of the outage is left without poses)."""
    cut = _without_laser(session, 6.0, 24.0)
    config = estimator_config_for_truth(session.header)
    lasers, obj = specs_for_truth(session.header, config)
    t0 = cut.capture.chunks["magnetic"][0][0]
    live = replay(cut, tracker_for_truth(session.header, config))
    smoother = SessionSmoother(lasers, [obj], segment_s=4.0, pad_s=2.0)
    seg = replay(cut, smoother) + smoother.finish()
    bins = np.arange(0.0, 31.0, 2.0)

    def per_bin(poses):
        return np.histogram([(p.t_ns - t0) / 1e9 for p in poses if p.component == "head"], bins)[0]

    # the outage's 2 s bins: as many head poses as the live run gave (its edges aside)
    assert np.all(np.abs(per_bin(seg)[3:12] - per_bin(live)[3:12]) <= 2)
    assert np.all(per_bin(seg)[3:12] > 100)


def test_an_object_that_falls_silent_holds_no_one_back(session):
    """A second object whose laser and tracker are unplugged at 10 s: the first object's
    poses still come out as the capture is read; the silent one's up to its last reading."""
    config = estimator_config_for_truth(session.header)
    lasers, obj = specs_for_truth(session.header, config)
    obj = replace(obj, lasers=("laser",))
    twin = replace(obj, name="twin", magnetic_port="magnetic2", lasers=("laser2",))
    t_cut = session.capture.chunks["laser"][0][0] + 10_000_000_000
    chunks = dict(session.capture.chunks)
    chunks["laser2"] = [c for c in chunks["laser"] if c[0] < t_cut]
    chunks["magnetic2"] = [c for c in chunks["magnetic"] if c[0] < t_cut]
    options = {**session.driver_options, "laser2": session.driver_options["laser"],
               "magnetic2": session.driver_options["magnetic"]}  # fmt: skip
    both = replace(session, capture=replace(session.capture, chunks=chunks),
                   driver_options=options)  # fmt: skip
    alone = SessionSmoother(lasers, [obj], segment_s=8.0, pad_s=4.0)
    streamed_alone = replay(session, alone)
    smoother = SessionSmoother([*lasers, replace(lasers[0], port="laser2")], [obj, twin],
                               segment_s=8.0, pad_s=4.0)  # fmt: skip
    streamed = replay(both, smoother)
    first = [p for p in streamed if p.object == "worker"]
    assert len(first) >= len(streamed_alone) > 1000  # not held back by the silent one
    out = streamed + smoother.finish()
    assert [p.t_ns for p in out] == sorted(p.t_ns for p in out)
    twin_t = [p.t_ns for p in out if p.object == "twin"]
    assert twin_t and max(twin_t) < t_cut and smoother.late == 0


def test_readings_that_arrive_late_are_smoothed_as_the_live_run_applied_them(session):
    """The tracker's bytes held up for 0.4 s (a stalled port) while the laser's keep
    coming: the live run applies the late hand readings; so does the smoother."""
    t0 = session.capture.chunks["magnetic"][0][0]
    lo, hi = t0 + 10_000_000_000, t0 + 10_400_000_000
    chunks = dict(session.capture.chunks)
    chunks["magnetic"] = [(hi if lo <= t < hi else t, d) for t, d in chunks["magnetic"]]
    stalled = replace(session, capture=replace(session.capture, chunks=chunks))
    config = estimator_config_for_truth(session.header)
    lasers, obj = specs_for_truth(session.header, config)
    live = replay(stalled, tracker_for_truth(session.header, config))
    smoother = SessionSmoother(lasers, [obj], segment_s=5.0, pad_s=2.0)
    out = replay(stalled, smoother) + smoother.finish()
    late_live = [p for p in live if lo - t0 < p.t_ns - t0 < hi - t0 - 300_000_000]
    assert late_live  # poses the live run gave from the held-up readings
    assert {(p.t_ns, p.component) for p in live} <= {(p.t_ns, p.component) for p in out}
    assert smoother.late == 0
