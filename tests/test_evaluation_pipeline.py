"""One short emulated session through every mode: the benchmark's pipeline end to end."""

import numpy as np
import pytest

from hybridd.evaluation.accuracy import (
    MODES,
    SMOOTHED,
    TX_TRUTH,
    UNSURVEYED,
    at_laser_epoch,
    ends,
    flags,
    pooled,
    run_seed,
)
from hybridd.evaluation.metrics import phase_stats


@pytest.fixture(scope="module")
def run():
    return run_seed(seed=1, seconds=12.0)  # one 0.5 s outage, at 9.05 s


def test_every_mode_publishes_every_component(run):
    assert set(run.runs) == {*MODES, TX_TRUTH, SMOOTHED, UNSURVEYED}
    assert set(run.runs[TX_TRUTH].series) == {"left_hand", "right_hand"}
    for m in (*MODES, SMOOTHED, UNSURVEYED):
        assert set(run.runs[m].series) == {"head", "left_hand", "right_hand"}
        for s in run.runs[m].series.values():
            assert np.all(np.diff(s.t_s) >= 0) and len(s.t_s) > 300


def test_laser_registration_is_the_baselines_head_while_visible(run):
    # hold publishes the registered fixture itself: the PT noise (0.2 mm per axis) and
    # nothing else, so the clock mapping and the truth's time base agree
    pos, rot = phase_stats(pooled([run], "hold", "head"), "visible")
    assert pos.rms < 0.4 and rot.rms < 0.2


def test_oracle_is_exact_while_visible_and_errs_by_the_transmitter_drift(run):
    pos, _ = phase_stats(pooled([run], "oracle", "head"), "visible")
    assert pos.rms == 0.0
    (end,) = ends([run], "oracle", "head")
    assert end.length_s == 0.5 and end.pos_mm.size >= 3
    assert 1.0 < end.mean_pos_mm < 100.0


def test_flag_cases_cover_each_outage_and_component(run):
    cases = flags([run], "hybridd")
    assert len(cases) == 3 and {c.component for c in cases} == {"head", "left_hand", "right_hand"}


def test_head_poses_at_laser_epochs_are_told_apart(run):
    s = run.runs["hold"].series["head"]
    at = at_laser_epoch(run, s)
    # hold publishes the head at each fix (a laser epoch), at reference readings once the fix
    # is over 50 ms old (outages; a cycle lost to line noise); the clock fit settles first
    assert at[s.phase == "visible"].mean() > 0.9
    assert not at[s.phase == "outage"].any()


def test_hands_from_the_true_transmitter_err_by_the_readings_alone(run):
    pos, _ = phase_stats(pooled([run], TX_TRUTH, "hands"), "visible")
    floor = np.concatenate([d for d, _ in run.floor.values()])
    # the static distortion dominates at the hands' range; white noise adds little
    assert np.sqrt(np.mean(floor**2)) <= pos.rms < 1.5 * np.sqrt(np.mean(floor**2)) + 0.5
