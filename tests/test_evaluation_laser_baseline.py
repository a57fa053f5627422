"""The head's laser-only reference and the transmitter's sway: the accuracy bench's yardsticks."""

from __future__ import annotations

import numpy as np
import pytest

from hybridd.emulator.scenario import EVENT_STARTS_S, Scenario
from hybridd.evaluation import laser_baseline as lb
from hybridd.evaluation.metrics import phases
from hybridd.evaluation.replay import emulated_session, replay, tracker_for_truth
from hybridd.evaluation.truth import scenario_for, scenario_s, transmitter_sway_rad


def test_constant_acceleration_filter_extrapolates_a_parabola_exactly():
    t = np.arange(0.0, 2.0, 0.022)
    z = np.column_stack([0.3 + 1.2 * t - 0.5 * 2.0 * t**2, np.full_like(t, 1.7)])
    x = lb._ca_filter(t, z, jerk_psd=1.0, sigma=1e-7)
    dt = np.full(10, 0.033)
    got = lb._extrapolate(x[-10:], dt)
    t_q = t[-10:] + dt
    want = np.column_stack([0.3 + 1.2 * t_q - t_q**2, np.full_like(t_q, 1.7)])
    np.testing.assert_allclose(got, want, atol=1e-6)


@pytest.fixture(scope="module")
def session():
    return emulated_session(seconds=6.0, seed=2)


def test_the_reference_uses_only_cycles_that_had_arrived(session):
    sc = scenario_for(session.header)
    fixes = lb.laser_fixes(session.capture.truth, session.header, sc)
    # the cycles that saw the whole fixture (one partial occlusion hides about a second's),
    # registered to the laser's noise
    T = sc.body(fixes.epoch_s)["fixture"]
    err_mm = 1e3 * np.linalg.norm(fixes.p_world_m - T[:, :3, 3], axis=1)
    assert 200 < len(fixes.epoch_s) < 273
    assert 0.1 < np.sqrt(np.mean(err_mm**2)) < 0.3
    lag_ms = 1e3 * (fixes.arrival_s - fixes.epoch_s)
    assert 11.0 < np.median(lag_ms) < 14.0  # 2 ms processing + ~10.4 ms on the wire
    # the head's poses, and when each was published
    published_ns: list[int] = []
    poses = replay(session, tracker_for_truth(session.header), None, published_ns)
    head = [(p.t_ns, t) for p, t in zip(poses, published_ns, strict=True) if p.component == "head"]
    stamps = scenario_s(np.array([s for s, _ in head]), session.header)
    published = scenario_s(np.array([t for _, t in head]), session.header)
    # published once its record had arrived: a reading's ~3.8 ms, a laser sentence's ~12.5
    assert np.all(published >= stamps) and np.all(published - stamps < 0.040)
    seen = phases(sc, stamps) == "visible"  # the laser sees it all, and has for 2 s
    stamps, published = stamps[seen], published[seen]
    got = lb.baseline_errors(fixes, sc, stamps, {"lagged": published, "unlagged": None})
    lagged, unlagged = got["lagged"], got["unlagged"]
    rms = lambda v: np.sqrt(np.nanmean(v**2))  # noqa: E731
    # waiting for the sentence costs accuracy; both extrapolate, so both exceed one fix
    assert rms(unlagged.pos_mm) < rms(lagged.pos_mm)
    assert 0.25 < rms(unlagged.pos_mm) < 2.0
    assert rms(lagged.pos_mm) < 3.0
    assert rms(lagged.rot_deg) < 1.0
    # its first second of fixes is left out, and nothing after it
    warm = np.isnan(lagged.pos_mm)
    np.testing.assert_array_equal(warm, np.isnan(lagged.rot_deg))
    assert warm.any() and np.all(stamps[warm] < fixes.epoch_s[lb.WARMUP_FIXES] + 0.02)
    assert not np.isnan(lagged.pos_mm[stamps > fixes.epoch_s[lb.WARMUP_FIXES] + 0.02]).any()


def test_transmitter_sway_is_the_scenarios_pelvis_sway_while_walking():
    sc = Scenario(seconds=30.0, seed=1)
    t = np.arange(1.0, EVENT_STARTS_S[0] - 1.0, 0.005)  # walking at full speed
    sway = transmitter_sway_rad(sc, t)
    # the pelvis yaws 0.05 rad and rolls 0.03 rad, sinusoidally, about its walk
    assert np.sqrt(np.mean(sway**2)) == pytest.approx(np.sqrt((0.05**2 + 0.03**2) / 2), rel=0.05)
    assert transmitter_sway_rad(sc, np.zeros(0)).shape == (0,)
    with pytest.raises(ValueError, match="no walk"):
        Scenario("calibration", seconds=30.0, seed=1).heading_rad(np.zeros(1))
