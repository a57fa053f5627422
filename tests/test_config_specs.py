"""From the file to the tracker: units become SI at this edge, names become port ids."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from hybridd.calibration.calfile import CalibrationFile, write
from hybridd.config import load_config, parse_config, plan
from hybridd.config.calibration import CalibrationFileError, load_calibration
from hybridd.config.emulated import emulated_config
from hybridd.config.toml_out import dumps
from hybridd.emulator.scenario import MagneticNoise, default_site
from hybridd.fusion.tracker import Tracker

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "config" / "hybridd.example.toml"


def test_the_example_becomes_the_emulated_site_in_si_units():
    loaded = load_config(EXAMPLE, ports_must_exist=False)
    p = plan(loaded.config, loaded.base_dir)
    site = default_site()
    (laser,) = p.lasers
    np.testing.assert_allclose(laser.T_world_beacon, site.T_world_beacon, atol=1e-7)
    assert laser.latency_ns == 2_000_000 and laser.byte_ns == 86806
    (obj,) = p.objects
    assert obj.magnetic_port == "worker1/magnetic" and obj.lasers == ("laser",)
    assert obj.addresses == (1, 2, 3) and obj.slot_ns == 5_000_000
    assert obj.latency_ns == 2_500_000 and obj.record_bytes == 15
    est = obj.estimator
    np.testing.assert_allclose(est.X_fixture_refrx, site.X_fixture_refrx, atol=1e-7)
    assert est.components == {2: "left_hand", 3: "right_hand"} and est.head_name == "head"
    assert est.laser_sigma_m == pytest.approx(0.0002)
    assert est.magnetic.rot_sigma_rad == pytest.approx(math.radians(0.1))
    assert est.limits["left_hand"].pos_m == pytest.approx(0.010)
    assert est.limits["head"].rot_rad == pytest.approx(math.radians(2.0))
    assert est.laser_fresh_ns == 50_000_000
    # the emulated press's metal zone, as the emulator bends the field there
    (zone,) = est.distortion_zones
    assert zone.centre_world_m == tuple(site.metal_zone_m) and zone.sigma_m == 1.2
    assert zone.pos_m == pytest.approx(MagneticNoise().metal_pos_m)
    assert zone.rot_rad == pytest.approx(MagneticNoise().metal_rot_rad)
    assert [(x.role, x.settings.name, x.driver.protocol) for x in p.ports] == [
        ("laser", "laser", "lbt1"),
        ("magnetic", "worker1/magnetic", "ascension"),
    ]
    Tracker(p.lasers, p.objects)  # the tracker accepts what the plan gives it


def test_reads_the_file_the_calibration_tool_writes(tmp_path):
    rng = np.random.default_rng(7)
    X = default_site().X_fixture_refrx
    cov = np.diag(rng.uniform(1e-6, 1e-5, 6))
    c = CalibrationFile(
        X_fixture_refrx=X,
        cov_X=cov,
        method="robust",
        date_utc="2025-01-01T00:00:00Z",
        stations_used=(0, 1, 2),
        n_stations=3,
        rot_deg_1sigma=0.1,
        trans_mm_1sigma=0.2,
        residual_rot_deg=np.zeros(3),
        residual_trans_mm=np.zeros(3),
        mahalanobis2=np.zeros(3),
        outlier=np.zeros(3, bool),
    )
    write(tmp_path / "cal.toml", c)
    got = load_calibration(tmp_path / "cal.toml")
    np.testing.assert_allclose(got.X_fixture_refrx, X, atol=1e-12)
    np.testing.assert_array_equal(got.cov_X, cov)


def test_the_shipped_calibration_is_the_emulators_X():
    got = load_calibration(ROOT / "config" / "calibration" / "worker1.toml")
    np.testing.assert_allclose(got.X_fixture_refrx, default_site().X_fixture_refrx, atol=1e-7)
    assert got.cov_X is None


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("", "missing table [calibration]"),
        ('[calibration]\nframe = "refrx"\nchild = "fixture"', "calibration.frame must be"),
        (
            '[calibration]\nframe = "fixture"\nchild = "refrx"\n[calibration.transform]\n'
            "translation_m = [0, 0]\nquaternion_wxyz = [1, 0, 0, 0]",
            "translation_m must be 3 finite numbers",
        ),
        (
            '[calibration]\nframe = "fixture"\nchild = "refrx"\n[calibration.transform]\n'
            "translation_m = [0, 0, 0]",
            "missing key calibration.transform.quaternion_wxyz",
        ),
    ],
)
def test_a_bad_calibration_file_names_its_key(tmp_path, text, words):
    (tmp_path / "cal.toml").write_text(text)
    with pytest.raises(CalibrationFileError, match=words.replace("[", r"\[").replace("]", r"\]")):
        load_calibration(tmp_path / "cal.toml")


def test_generated_configs_read_back_exactly():
    doc = emulated_config(
        {"laser": "/dev/ttyUSB0", "magnetic": "/dev/ttyUSB1"},
        receivers=5,
        listen=["tcp/127.0.0.1:7447"],
        encoding="binary",
    )
    text = dumps(doc)
    assert tomllib.loads(text) == doc
    cfg, problems = parse_config(text)
    assert problems == [] and cfg is not None
    assert [c.name for c in cfg.object[0].component] == ["left_hand", "right_hand", "rx4", "rx5"]


@pytest.mark.parametrize(
    ("mode", "cls"),
    [("hybrid", "ObjectEstimator"), ("paper", "PaperEstimator"), ("hold", "HoldEstimator")],
)
def test_estimator_mode_picks_the_estimator(tmp_path, mode, cls):
    from hybridd.config.load import Loaded
    from hybridd.daemon.app import Daemon

    text = EXAMPLE.read_text().replace('mode = "hybrid"', f'mode = "{mode}"')
    cfg, problems = parse_config(text)
    assert not problems and cfg is not None
    daemon = Daemon(Loaded(cfg, EXAMPLE, []))
    (est,) = daemon.tracker.estimators.values()
    assert type(est).__name__ == cls
    doc = daemon.status()  # the status document copes with every estimator
    assert doc["objects"]["worker1"]["los"] in ("laser", "bridged", "magnetic-only", "unknown")
    # nothing seen yet: hybridd's estimator waits for the laser, a baseline does not say
    placement = "awaiting-laser" if mode == "hybrid" else "unknown"
    assert doc["objects"]["worker1"]["placement"] == placement
