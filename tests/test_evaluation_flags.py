"""Flag timing against the true error crossing the limit, on synthetic series."""

import math

import numpy as np
import pytest

from hybridd.emulator.scenario import Outage
from hybridd.evaluation.flags import flag_cases, flag_from_cov, summarise
from hybridd.evaluation.metrics import error_series
from hybridd.fusion.estimator import AccuracyLimit

LIMIT = AccuracyLimit(pos_m=0.010, rot_rad=math.radians(2.0))
OUTAGES = [Outage(1.0, 3.0), Outage(4.0, 6.0), Outage(7.0, 9.0)]


def series(err_mm: np.ndarray, flag_up: np.ndarray, t: np.ndarray, pred_mm=None):
    n = len(t)
    T_true = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    T_true[:, 0, 3] = err_mm * 1e-3
    pred = np.where(flag_up, 20.0, 1.0) if pred_mm is None else pred_mm
    cov = np.zeros((n, 6, 6))
    cov[:, 3:, 3:] = np.eye(3) * ((pred * 1e-3) ** 2 / 3)[:, None, None]
    cov[:, :3, :3] = np.eye(3) * 1e-8
    return error_series(
        "c", t, np.broadcast_to(np.eye(4), (n, 4, 4)), T_true, cov, ~flag_up, np.full(n, "x")
    )


def ramp(t, t_cross):
    """An error growing by 10 mm/s that crosses 10 mm at t_cross."""
    return np.maximum(0.0, 10.0 + (t - t_cross) * 10.0)


def test_hit_late_miss_false_alarm_quiet():
    t = np.arange(0.0, 10.0, 0.005)
    err = np.zeros_like(t)
    up = np.zeros_like(t, bool)
    # outage 1: crosses at 2.0, flagged 80 ms later: hit
    m = (t >= 1.0) & (t < 3.0)
    err[m] = ramp(t[m], 2.0)
    up[(t >= 2.08) & (t < 3.0)] = True
    # outage 2: crosses at 5.0, flagged 150 ms later: late
    m = (t >= 4.0) & (t < 6.0)
    err[m] = ramp(t[m], 5.0)
    up[(t >= 5.15) & (t < 6.0)] = True
    # outage 3: never crosses, flagged: false alarm
    up[(t >= 8.0) & (t < 9.0)] = True
    cases = flag_cases(series(err, up, t), OUTAGES, LIMIT)
    assert [c.outcome for c in cases] == ["hit", "late", "false-alarm"]
    assert cases[0].t_cross_s == pytest.approx(2.005) and cases[0].delay_s == pytest.approx(0.075)
    assert cases[1].delay_s == pytest.approx(0.145)
    s = summarise(cases)
    assert s.success_rate == pytest.approx(1 / 3) and s.counts == {
        "hit": 1,
        "late": 1,
        "false-alarm": 1,
    }


def test_early_flag_is_a_hit_and_no_flag_is_a_miss():
    t = np.arange(0.0, 10.0, 0.005)
    err = np.zeros_like(t)
    up = np.zeros_like(t, bool)
    m = (t >= 1.0) & (t < 3.0)
    err[m] = ramp(t[m], 2.5)
    up[(t >= 1.2) & (t < 3.0)] = True  # conservative: up 1.3 s ahead of the crossing
    m = (t >= 4.0) & (t < 6.0)
    err[m] = ramp(t[m], 4.5)  # crosses, never flagged
    cases = flag_cases(series(err, up, t), OUTAGES, LIMIT)
    assert [c.outcome for c in cases] == ["hit", "miss", "quiet"]
    assert cases[0].delay_s < -1.0
    assert summarise(cases).success_rate == pytest.approx(2 / 3)


def test_rotation_alone_crosses_too():
    t = np.arange(0.0, 10.0, 0.01)
    s = series(np.zeros_like(t), np.zeros_like(t, bool), t)
    rot = s.err_rot_rad.copy()
    rot[(t >= 1.5) & (t < 3.0), 2] = math.radians(2.5)
    s2 = type(s)(s.component, s.t_s, rot, s.err_pos_m, s.cov, s.accuracy_ok, s.phase)
    cases = flag_cases(s2, OUTAGES[:1], LIMIT)
    assert cases[0].outcome == "miss" and cases[0].t_cross_s == pytest.approx(1.5)


def test_flag_from_cov_is_the_estimators_rule():
    t = np.arange(0.0, 1.0, 0.1)
    pred = np.linspace(5.0, 14.0, len(t))  # predicted RMS position error, mm
    s = series(np.zeros_like(t), np.zeros_like(t, bool), t, pred_mm=pred)
    np.testing.assert_array_equal(flag_from_cov(s, LIMIT), pred > 10.0)
