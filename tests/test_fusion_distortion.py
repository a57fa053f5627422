"""Surveyed distortion zones: a component's published covariance there says what the field's
bend may add, the poses stay as they are (hybridd.fusion.distortion)."""

import math

import numpy as np
import pytest

from hybridd.evaluation.replay import (
    emulated_session,
    estimator_config_for_truth,
    replay,
    smoothed,
    tracker_for_truth,
)
from hybridd.evaluation.truth import scenario_for, scenario_s
from hybridd.fusion.distortion import REACH_SIGMAS, DistortionZone, component_bias_var

ZONE = DistortionZone((10.0, 0.0, 1.0), sigma_m=1.0, pos_m=0.02, rot_rad=math.radians(3.0))


def test_the_bias_is_the_zones_own_and_the_transmitters_turned_about_the_head():
    centre, far = np.array([10.0, 0.0, 1.0]), np.array([30.0, 0.0, 1.0])
    # both at the centre, no lever: a third of each bias squared per axis, twice
    pos_var, rot_var = component_bias_var([ZONE], centre, centre)
    assert pos_var == pytest.approx(2 * 0.02**2 / 3)
    assert rot_var == pytest.approx(2 * math.radians(3.0) ** 2 / 3)
    # the head far off, the hand at the centre: its own bias only
    assert component_bias_var([ZONE], centre, far) == pytest.approx(
        (0.02**2 / 3, math.radians(3.0) ** 2 / 3)
    )
    # the head at the centre, the hand 0.7 m from it: the transmitter's turn about the head
    hand = centre + [0.0, 0.0, -0.7]
    pos_var, _ = component_bias_var([ZONE], hand, centre)
    w = math.exp(-0.5 * 0.7**2)
    lever = (math.radians(3.0) * 0.7) ** 2
    assert pos_var == pytest.approx(((0.02 * w) ** 2 + 0.02**2 + lever) / 3)
    # far from every zone nothing is added (beyond REACH_SIGMAS, exactly nothing); two
    # zones add their biases
    assert component_bias_var([ZONE], far, far) == (0.0, 0.0)
    inside, beyond = centre + [REACH_SIGMAS - 0.01, 0, 0], centre + [REACH_SIGMAS + 0.01, 0, 0]
    assert 0.0 < ZONE.weight(inside) < 1.2e-4 and ZONE.weight(beyond) == 0.0
    pos2, _ = component_bias_var([ZONE, ZONE], centre, far)
    assert pos2 == pytest.approx(4 * 0.02**2 / 3)


@pytest.fixture(scope="module")
def metal_crossing():
    """The default scenario's walk through the emulated press's metal zone (13-17 s), replayed
    with the zone surveyed (the emulated floor's configuration) and without."""
    session = emulated_session(seconds=20.0, seed=1)
    header = session.header
    runs = {}
    for name, zones in (("surveyed", None), ("unsurveyed", ())):
        overrides = {} if zones is None else {"distortion_zones": zones}
        config = estimator_config_for_truth(header, **overrides)
        runs[name] = replay(session, tracker_for_truth(header, config))
        runs[f"{name} smoothed"] = smoothed(session, config)
    return scenario_for(header), header, runs


@pytest.mark.parametrize("run", ["", " smoothed"])
def test_poses_are_unchanged_and_far_from_the_zone_so_are_their_covariances(metal_crossing, run):
    _, _, runs = metal_crossing
    a, b = runs[f"surveyed{run}"], runs[f"unsurveyed{run}"]
    assert len(a) == len(b)
    for p, q in zip(a, b, strict=True):
        assert (p.component, p.t_ns) == (q.component, q.t_ns)
        assert np.array_equal(p.p_world_m, q.p_world_m)
        assert np.array_equal(p.R_world, q.R_world)
        if p.component == "head":
            assert np.array_equal(p.cov, q.cov)  # the head does not use a bent reading
    late = [(p, q) for p, q in zip(a, b, strict=True) if p.component != "head"]
    assert late and any(not np.array_equal(p.cov, q.cov) for p, q in late)


def test_in_the_zone_the_hands_flag_says_their_error(metal_crossing):
    scenario, header, runs = metal_crossing
    for comp, rx in (("left_hand", "rx2"), ("right_hand", "rx3")):
        flagged_share = {}
        for name in ("surveyed", "unsurveyed"):
            poses = runs[name]
            ps = [p for p in poses if p.component == comp and p.source == "laser"]
            t_s = scenario_s(np.array([p.t_ns for p in ps]), header)
            true_p = scenario.body(t_s)[rx][:, :3, 3]
            err_m = np.linalg.norm(np.array([p.p_world_m for p in ps]) - true_p, axis=1)
            inside = scenario.metal_weight(true_p) > 0.3
            beyond = inside & (err_m > 0.010)  # over the default 10 mm limit
            assert beyond.sum() > 50, (comp, name, beyond.sum())  # the bend is there
            ok = np.array([p.accuracy_ok for p in ps])
            flagged_share[name] = float(np.mean(~ok[beyond]))
            if name == "surveyed":
                # and the covariance is of the error's size there: its NEES, 3-dof
                cov = np.array([p.cov[3:, 3:] for p in ps])[inside]
                e = (np.array([p.p_world_m for p in ps]) - true_p)[inside]
                nees = np.einsum("ni,nij,nj->n", e, np.linalg.inv(cov), e)
                assert 0.5 < np.median(nees) < 6.0, np.median(nees)
        # surveyed, the flag is down for nearly every pose past the limit; unsurveyed it
        # stayed up for most of them
        assert flagged_share["surveyed"] > 0.9, flagged_share
        assert flagged_share["unsurveyed"] < 0.5, flagged_share


def test_the_smoother_adds_a_zones_bias_once_not_once_per_pass(metal_crossing):
    """Both passes would carry the same bias: fused as two independent errors it would be
    halved. The smoothed covariance is the zone-free one plus the bias, once."""
    _, header, runs = metal_crossing
    head = {p.t_ns: p.p_world_m for p in runs["surveyed smoothed"] if p.component == "head"}
    zones = estimator_config_for_truth(header).distortion_zones
    added = 0
    for p, q in zip(runs["surveyed smoothed"], runs["unsurveyed smoothed"], strict=True):
        if p.component == "head":
            continue
        t = min(head, key=lambda t: abs(t - p.t_ns))
        pos_var, rot_var = component_bias_var(zones, p.p_world_m, head[t])
        bias = np.diag([rot_var] * 3 + [pos_var] * 3)
        np.testing.assert_allclose(p.cov, q.cov + bias, rtol=1e-12, atol=1e-18)
        added += pos_var > 1e-6  # 1 mm^2 per axis
    assert added > 100


def test_the_live_term_is_the_zones_bias_at_the_component_and_the_head(metal_crossing):
    """Surveyed minus unsurveyed covariance: the rotation block's and the position block's
    diagonals get the bias computed from where the component and its head are, nothing
    else changes (the head taken from its nearest pose: the filter's own is some ms off, a
    few per cent of the bias where the zone's falloff is steepest)."""
    _, header, runs = metal_crossing
    zones = estimator_config_for_truth(header).distortion_zones
    heads = [p for p in runs["surveyed"] if p.component == "head"]
    head_t = np.array([p.t_ns for p in heads])
    checked = 0
    for p, q in zip(runs["surveyed"], runs["unsurveyed"], strict=True):
        if p.component == "head":
            continue
        k = int(np.argmin(np.abs(head_t - p.t_ns)))
        pos_var, rot_var = component_bias_var(zones, p.p_world_m, heads[k].p_world_m)
        diff = p.cov - q.cov
        np.testing.assert_array_equal(diff - np.diag(np.diag(diff)), 0.0)
        if pos_var < 1e-6:  # 1 mm^2 per axis
            continue
        np.testing.assert_allclose(np.diag(diff)[:3], rot_var, rtol=0.1)
        np.testing.assert_allclose(np.diag(diff)[3:], pos_var, rtol=0.1)
        checked += 1
    assert checked > 100


def test_a_head_walked_into_a_zone_out_of_sight_gets_the_bends_change():
    """Through a 6 m gap between two beacon pairs (unseen, 63.3-68.3 s, seed 1) into a zone
    marked mid-gap: the transmitter carries the bend of where the laser left the head, the
    head bridged by its reference readings gets the bend's change since (its rotation
    share exactly; its position share at least the bend's own)."""
    session = emulated_session(seconds=70.0, seed=1, beacon_pairs=2, beacon_overlap_m=-6.0)
    header = session.header
    scenario = scenario_for(header)
    centre = scenario.body(np.array([65.8]))["fixture"][0, :3, 3]
    zone = DistortionZone(tuple(centre.tolist()), 1.0, 0.02, math.radians(3.0))
    heads = {}
    for name, zones in (("zone", (zone,)), ("none", ())):
        config = estimator_config_for_truth(header, distortion_zones=zones)
        poses = replay(session, tracker_for_truth(header, config))
        heads[name] = sorted((p for p in poses if p.component == "head"), key=lambda p: p.t_ns)
    t0 = session.capture.t0_ns
    last_fix = None
    checked = 0
    for p, q in zip(heads["zone"], heads["none"], strict=True):
        assert p.t_ns == q.t_ns and np.array_equal(p.p_world_m, q.p_world_m)
        t_s = (p.t_ns - t0) / 1e9
        if p.source == "laser":
            assert np.array_equal(p.cov, q.cov)  # in sight: the laser's head, no share
            if t_s < 63.5:
                last_fix = p.p_world_m
            continue
        if not 63.5 < t_s < 68.0:
            continue
        dw = zone.weight(p.p_world_m) - zone.weight(last_fix)
        diff = np.diag(p.cov - q.cov)
        assert np.all(diff >= 0.0)
        if abs(dw) < 0.3:  # near the zone's edge the fix's exact place (mm) weighs in
            continue
        np.testing.assert_allclose(diff[:3], (dw * zone.rot_rad) ** 2 / 3, rtol=0.1)
        assert np.all(diff[3:] >= 0.9 * (dw * zone.pos_m) ** 2 / 3)
        checked += 1
    assert checked > 20  # poses inside the zone, unseen
