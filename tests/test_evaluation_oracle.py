"""The oracle's error is the transmitter's own motion since the last laser fix, nothing else."""

import numpy as np
import pytest

from hybridd.emulator.scenario import Scenario
from hybridd.evaluation.oracle import anchor_index, oracle_poses
from hybridd.fusion.estimator import EstimatorConfig
from hybridd.geometry import T_inv
from hybridd.geometry.fixture import FixtureGeometry


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return Scenario("default", seconds=30.0, seed=2)


def test_anchor_index_is_the_last_fix_at_or_before():
    np.testing.assert_array_equal(
        anchor_index(np.array([1.0, 2.0, 3.0]), np.array([0.5, 1.0, 2.5, 9.0])), [-1, 0, 1, 2]
    )


def test_oracle_error_equals_the_transmitter_motion(scenario):
    cfg = EstimatorConfig(
        X_fixture_refrx=scenario.site.X_fixture_refrx,
        fixture=FixtureGeometry(scenario.fixture_pts_m, (1, 2, 3)),
    )
    epochs = np.arange(0.011, 30.0, 0.022)
    t_fix = epochs[np.all(scenario.pt_status(epochs) == "V", axis=1)]
    t = np.arange(0.0, 30.0, 0.005)
    names = {"head": "fixture", "left_hand": "rx2", "right_hand": "rx3"}
    est = oracle_poses(scenario, cfg, t_fix, dict.fromkeys(names, t))
    truth = scenario.body(t)
    visible = np.all(scenario.pt_status(t) == "V", axis=1)
    k = anchor_index(t_fix, t)
    then = scenario.body(t_fix[k])
    # the transmitter held at a: T_world_tx(a) @ inv(T_world_tx(b)) applied to the truth at b
    D = then["transmitter"] @ T_inv(truth["transmitter"])
    for name, key in names.items():
        np.testing.assert_allclose(est[name][visible], truth[key][visible], atol=1e-12)
        np.testing.assert_allclose(est[name][~visible], (D @ truth[key])[~visible], atol=1e-9)
    # and it is not nothing: the lower back shifts while the worker is bent
    o = scenario.outages[1]  # 1 s
    end = (t > o.end_s - 0.05) & (t < o.end_s)
    err_mm = 1e3 * np.linalg.norm(est["head"][end, :3, 3] - truth["fixture"][end, :3, 3], axis=1)
    tx_move_mm = 1e3 * np.linalg.norm(D[end, :3, 3], axis=1)
    assert np.all(err_mm > 1.0) and np.all(tx_move_mm > 1.0)
