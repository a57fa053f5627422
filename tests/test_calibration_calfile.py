"""The TOML calibration file round-trips."""

import tomllib

import numpy as np
import pytest

from hybridd.calibration import SensorNoise, calibrate
from hybridd.calibration.calfile import CalibrationFile, dumps, loads, read, write
from hybridd.calibration.synthetic import perturb, random_stations


@pytest.fixture(scope="module")
def result():
    rng = np.random.default_rng(4)
    st = random_stations(8, rng)
    T_tr = perturb(st.T_transmitter_refrx, 0.2, 0.8, rng)
    T_bf = perturb(st.T_beacon_fixture, 0.05, 0.1, rng)
    return calibrate(T_bf, T_tr, laser=SensorNoise(0.05, 0.1), magnetic=SensorNoise(0.2, 0.8))


def test_round_trip(tmp_path, result):
    c = CalibrationFile.from_result(result, date_utc="2025-03-04T05:06:07Z")
    path = tmp_path / "calibration.toml"
    write(path, c)
    back = read(path)
    np.testing.assert_allclose(back.X_fixture_refrx, c.X_fixture_refrx, atol=1e-15)
    np.testing.assert_array_equal(back.cov_X, c.cov_X)
    np.testing.assert_allclose(back.C_beacon_transmitter, c.C_beacon_transmitter, atol=1e-15)
    for k in ("residual_rot_deg", "residual_trans_mm", "mahalanobis2", "outlier"):
        np.testing.assert_array_equal(getattr(back, k), getattr(c, k))
    assert (back.method, back.date_utc, back.frame, back.child) == (
        "robust",
        "2025-03-04T05:06:07Z",
        "fixture",
        "refrx",
    )
    assert back.stations_used == tuple(range(8)) and back.n_stations == 8
    assert back.rot_deg_1sigma == result.sigma_rot_deg
    assert back.trans_mm_1sigma == result.sigma_trans_mm
    # and the text is plain TOML with the documented keys
    doc = tomllib.loads(path.read_text())
    assert doc["calibration"]["covariance"]["order"].startswith("rot_x")
    q = doc["calibration"]["transform"]["quaternion_wxyz"]
    assert len(q) == 4 and q[0] >= 0


def test_default_date_is_utc_now(result):
    c = CalibrationFile.from_result(result)
    assert c.date_utc.endswith("Z") and c.date_utc[:2] == "20"


def test_missing_key_names_it(result):
    text = dumps(CalibrationFile.from_result(result)).replace("method =", "methd =")
    with pytest.raises(ValueError, match="method"):
        loads(text)
