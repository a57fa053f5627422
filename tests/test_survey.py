"""`hybridd survey`: distortion zones fitted to readings of a transmitter on a stand.

Synthetic readings with a known zone (the fit's equations), then the emulated
survey of the press (`Scenario("survey")`: the readings the real decoders
and clock mapping give), through the library and the command."""

from __future__ import annotations

import heapq
import subprocess
import sys
import tomllib
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hybridd.calibration.survey import (
    Stand,
    SurveyReadings,
    _deviance,
    _deviance_dE,
    _expected,
    _expected_jac,
    find_stands,
    readings_in_sight,
    stands_of,
    survey,
)
from hybridd.config.emulated import emulated_config, emulated_distortion_zone
from hybridd.config.load import parse_config
from hybridd.config.toml_out import dumps
from hybridd.drivers import make_driver
from hybridd.emulator.scenario import SURVEY_STANDS_M, Scenario
from hybridd.evaluation.replay import emulated_session, estimator_config_for_truth, observations
from hybridd.evaluation.truth import scenario_for, scenario_s
from hybridd.fusion.noise import MagneticNoiseModel
from hybridd.geometry import mean_pose
from hybridd.geometry.se3 import T_from_rotvec, T_from_Rp
from hybridd.recording.capture import CaptureWriter
from hybridd.records import LaserCycle, MagneticRecord

ZONE_C = np.array([2.0, 0.4, 1.0])
ZONE_SIGMA = 0.9


def _direction(p: np.ndarray, rng: np.random.Generator, wavelength_m: float) -> np.ndarray:
    """A smooth field of unit vectors over positions p (n, 3) that turns over this length."""
    k = rng.normal(size=(3, 3))
    k *= 2 * np.pi / wavelength_m / np.linalg.norm(k, axis=1, keepdims=True)
    u = np.sin(p @ k.T + rng.uniform(0, 2 * np.pi, size=3)) + rng.normal(scale=0.2, size=3)
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def _synthetic(
    peak_mm: float,
    peak_deg: float,
    wavelength_m: float = 0.8,
    seed: int = 7,
    zones: tuple[tuple[np.ndarray, float, float], ...] | None = None,
) -> tuple[SurveyReadings, list]:
    """Three stands, 1200 readings each around them, biased by one zone (a bias direction
    that turns over `wavelength_m`, a Gaussian size) and noised as the configured model
    says. `zones`: (centre, sigma, share of the peaks) of each zone instead of the one
    at ZONE_C."""
    zones = ((ZONE_C, ZONE_SIGMA, 1.0),) if zones is None else zones
    rng = np.random.default_rng(seed)
    noise = MagneticNoiseModel()
    parts = []
    for k, x in enumerate((1.0, 2.0, 3.0)):
        T_world_tx = T_from_rotvec([x, 0.0, 1.0], [0.02, -0.01, 0.3 * k])
        n = 1200
        d = rng.normal(size=(n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        p_world = T_world_tx[:3, 3] + d * rng.uniform(0.25, 0.65, size=(n, 1))
        R_world = Rotation.random(n, random_state=rng).as_matrix()
        T_world_rx = T_from_Rp(R_world, p_world)
        T_tx_rx = np.linalg.inv(T_world_tx) @ T_world_rx
        # the zones' bends add up as their weights do (at most one is near any reading)
        w = sum(
            share * np.exp(-0.5 * np.sum((p_world - c) ** 2, axis=1) / sigma**2)
            for c, sigma, share in zones
        )
        field = np.random.default_rng(seed + 1)  # the same field at every stand
        u, v = _direction(p_world, field, wavelength_m), _direction(p_world, field, wavelength_m)
        sig = np.array([noise.sigmas(T[:3, 3]) for T in T_tx_rx])
        e_p = 1e-3 * peak_mm * w[:, None] * u + sig[:, :1] * rng.normal(size=(n, 3))
        e_r = np.radians(peak_deg) * w[:, None] * v + sig[:, 1:] * rng.normal(size=(n, 3))
        meas = T_tx_rx.copy()
        meas[:, :3, 3] += e_p
        meas[:, :3, :3] = Rotation.from_rotvec(e_r).as_matrix() @ T_tx_rx[:, :3, :3]
        t = np.arange(n, dtype=np.int64) * 15_000_000
        parts.append(SurveyReadings(t, T_world_rx, meas, sig[:, 0], sig[:, 1]))
    return _joined(parts)


def _joined(parts: list[SurveyReadings]) -> tuple[SurveyReadings, list]:
    """The parts as one survey, each part a stand started at its readings' mean pose."""
    fields = SurveyReadings.__slots__
    readings = SurveyReadings(*(np.concatenate([getattr(r, f) for r in parts]) for f in fields))
    stands, offset = [], 0
    for r in parts:
        idx = np.arange(offset, offset + len(r))
        T0 = mean_pose(r.T_world_tx_implied)
        stands.append(Stand(idx, int(r.t_ns[0]), int(r.t_ns[-1]), T0, 0))
        offset += len(r)
    return readings, stands


def test_the_zone_models_jacobian_is_its_derivative():
    """The analytic Jacobian the fit uses, against central differences, two zones."""
    rng = np.random.default_rng(1)
    n = 300
    pos_m = rng.uniform(0.0, 3.0, size=(n, 3))
    n_p, n_r = rng.uniform(0.5, 2.0, n), rng.uniform(0.05, 0.2, n)
    mean_p, mean_r = 5 * rng.gamma(3.0, size=n), 0.5 * rng.gamma(3.0, size=n)
    shape = 1.5 * rng.integers(1, 30, n)
    theta = np.array([1.0, 1.0, 1.2, 0.2, 1.5, 1.5, 1.0, np.log(0.8), 15.0, 2.5,
                      0.5, 2.0, 1.2, np.log(0.6), 5.0, 0.9])  # fmt: skip
    # the edges: a mean at its expectation (the ratio-1 limit), one 1e-7 off, one zero
    E_p0, E_r0, _ = _expected(theta, pos_m, n_p, n_r)
    mean_p[0], mean_p[1], mean_p[2] = E_p0[0], E_p0[1] * (1 + 1e-7), 0.0
    mean_r[0] = E_r0[0]

    def residuals(t):
        E_p, E_r, _ = _expected(t, pos_m, n_p, n_r)
        return np.concatenate([_deviance(mean_p, E_p, shape), _deviance(mean_r, E_r, shape)])

    E_p, E_r, w = _expected(theta, pos_m, n_p, n_r)
    J_p, J_r = _expected_jac(theta, pos_m, n_p, n_r, w)
    J = np.vstack([_deviance_dE(mean_p, E_p, shape)[:, None] * J_p,
                   _deviance_dE(mean_r, E_r, shape)[:, None] * J_r])  # fmt: skip
    step = 1e-6 * np.maximum(np.abs(theta), 1.0)
    numeric = np.column_stack(
        [(residuals(theta + h) - residuals(theta - h)) / (2 * h[k])
         for k, h in enumerate(np.diag(step))]
    )  # fmt: skip
    assert np.abs(J - numeric).max() < 1e-6 * np.abs(numeric).max()
    for row in (0, 1, 2, n):  # the edge residuals' rows, each to its own size
        assert np.abs(J[row] - numeric[row]).max() <= 1e-5 * np.abs(numeric[row]).max()


@pytest.fixture(scope="module")
def turning():
    return survey(*_synthetic(peak_mm=20.0, peak_deg=3.0))


def test_a_known_zone_is_found_where_it_is_and_as_large(turning):
    fit = turning
    assert len(fit.zones) == 1, fit.rejected
    (z,) = fit.zones
    assert np.linalg.norm(np.array(z.centre_m) - ZONE_C) < 0.15
    assert z.sigma_m == pytest.approx(ZONE_SIGMA, rel=0.2)
    assert z.pos_mm == pytest.approx(20.0, rel=0.25)
    assert z.rot_deg == pytest.approx(3.0, rel=0.25)
    # none was put in: what it holds is the bend the Gaussian does not quite describe
    assert fit.background_mm < 3.0 and fit.background_deg < 0.5
    # the stands' poses, fitted with the zone's readings weighted down
    for s, x in zip(fit.stands, (1.0, 2.0, 3.0), strict=True):
        assert np.linalg.norm(s.T_world_tx[:3, 3] - [x, 0.0, 1.0]) < 0.006


def test_a_bend_common_to_a_tour_is_taken_for_the_stand(turning):
    """The survey's known limit: a bend whose direction holds over a stand's tour moves the
    fitted stand instead, and the peak comes out low (the command says so)."""
    common = survey(*_synthetic(peak_mm=20.0, peak_deg=3.0, wavelength_m=50.0))
    assert common.zones and common.zones[0].pos_mm < 0.8 * turning.zones[0].pos_mm


@pytest.mark.parametrize(
    "second",
    [np.array([0.8, -0.3, 1.1]), ZONE_C + [-0.9, 0.0, 0.0]],
    ids=["far", "1.5 m: 1.6 times their sigmas together"],
)
def test_two_machines_apart_are_two_zones(second):
    """A second, smaller bend at the other end of the surveyed ground, or nearer the first
    than twice its sigma, is a zone of its own, not the first one's shape."""
    zones = ((ZONE_C + [0.6 if second[0] > 1.0 else 0.9, 0.0, 0.0], 0.5, 1.0),
             (second, 0.45, 0.6))  # fmt: skip
    fit = survey(*_synthetic(peak_mm=20.0, peak_deg=3.0, zones=zones))
    assert len(fit.zones) == 2, fit.rejected
    for z, (c, sigma, share) in zip(sorted(fit.zones, key=lambda z: -z.pos_mm), zones, strict=True):
        assert np.linalg.norm(np.array(z.centre_m) - c) < 0.2  # the two pull at each other
        assert z.sigma_m == pytest.approx(sigma, rel=0.25)
        assert z.pos_mm == pytest.approx(20.0 * share, rel=0.3)


def test_no_zone_where_the_field_is_not_bent():
    readings, stands = _synthetic(peak_mm=0.0, peak_deg=0.0)
    fit = survey(readings, stands)
    assert fit.zones == ()
    assert fit.rejected and "below 5 mm and 0.75 deg" in fit.rejected[0]
    assert fit.background_mm < 0.5 and fit.background_deg < 0.1


def test_without_a_stand_there_is_nothing_to_fit():
    readings, _ = _synthetic(peak_mm=20.0, peak_deg=3.0)
    with pytest.raises(ValueError, match="no stand"):
        survey(readings, [])


# ------------------------------------------------------------ the emulated survey


@pytest.fixture(scope="module")
def session():
    return emulated_session(seconds=120.0, seed=1, scenario="survey")


def _records(session):
    decs = {n: make_driver(o).decoder for n, o in session.driver_options.items()}
    streams = [[(t, n, d) for t, d in session.capture.chunks[n]] for n in decs]
    for t, n, data in heapq.merge(*streams):
        decs[n].receive_data(data, t)
        for rec in decs[n].drain():
            if isinstance(rec, LaserCycle | MagneticRecord):
                yield n, rec


@pytest.fixture(scope="module")
def readings(session):
    cfg = estimator_config_for_truth(session.header)
    return readings_in_sight(observations(session, cfg), cfg)


def test_the_survey_scenario_stands_the_transmitter_still_by_the_press():
    sc = Scenario("survey", seconds=120.0, seed=1)
    windows = sc.stand_windows_s
    assert len(windows) == len(SURVEY_STANDS_M)
    for (a, b), xy in zip(windows, SURVEY_STANDS_M, strict=True):
        t = np.linspace(a, b, 50)
        body = sc.body(t)
        p_tx = body["transmitter"][:, :3, 3]
        assert np.allclose(p_tx[:, :2], xy) and np.ptp(p_tx, axis=0).max() == 0.0
        reach = np.linalg.norm(body["rx1"][:, :3, 3] - p_tx, axis=1)
        assert reach.min() > 0.2 and reach.max() < 0.75  # the tracker's working range
    # the tours pass through the press's bend
    t = np.arange(0.0, 120.0, 0.1)
    w = sc.metal_weight(sc.body(t)["rx1"][:, :3, 3])
    assert w.max() > 0.85 and w.min() < 0.1


def test_the_stands_are_found_and_the_carrying_left_out(session, readings):
    stands = find_stands(readings)
    truth = scenario_for(session.header).stand_windows_s
    assert len(stands) == len(truth)
    for s, (a, b) in zip(stands, truth, strict=True):
        start, end = scenario_s(np.array([s.start_ns, s.end_ns]), session.header)
        assert a <= start < a + 2.5 and b - 2.5 < end <= b  # trimmed by a window at most
        assert s.outliers == 0


def test_the_press_is_found(session, readings):
    readings_, stands = stands_of([readings])
    fit = survey(readings_, stands)
    assert len(fit.zones) == 1, fit.rejected
    (z,) = fit.zones
    true = emulated_distortion_zone()
    # a bend common to a stand's whole tour looks like the stand standing elsewhere, so the
    # fitted peak is lower than the truth's; the centre and the falloff as the truth's
    assert np.linalg.norm(np.array(z.centre_m) - true["centre_m"]) < 0.35
    assert z.sigma_m == pytest.approx(true["sigma_m"], rel=0.2)
    assert 0.6 * true["pos_mm"] < z.pos_mm < 1.2 * true["pos_mm"]
    assert 0.6 * true["rot_deg"] < z.rot_deg < 1.3 * true["rot_deg"]
    sc = scenario_for(session.header)
    for s in fit.stands:  # within the bend's pull on them
        t = scenario_s(np.array([(s.start_ns + s.end_ns) // 2]), session.header)
        T = sc.body(t)["transmitter"][0]
        assert np.linalg.norm(s.T_world_tx[:3, 3] - T[:3, 3]) < 0.015


def test_the_press_is_one_zone_on_a_survey_it_was_split_on():
    """Seed 6's survey: the press and the field's smooth bend beside it were fitted as
    three zones before the one-bump rule compared a new zone with the others as they
    were, the largest with 1.9 times the press's peak (the zone pushed aside by the new
    one, which took its place)."""
    s6 = emulated_session(seconds=120.0, seed=6, scenario="survey")
    cfg = estimator_config_for_truth(s6.header)
    fit = survey(*stands_of([readings_in_sight(observations(s6, cfg), cfg)]))
    assert len(fit.zones) == 1, fit.zones
    (z,) = fit.zones
    true = emulated_distortion_zone()
    assert np.linalg.norm(np.array(z.centre_m) - true["centre_m"]) < 0.5
    assert z.sigma_m == pytest.approx(true["sigma_m"], rel=0.25)
    assert 0.6 * true["pos_mm"] < z.pos_mm < 1.3 * true["pos_mm"]
    assert 0.5 * true["rot_deg"] < z.rot_deg < 1.3 * true["rot_deg"]


def _capture(tmp_path, session, name="survey.jsonl"):
    doc = emulated_config({"laser": "/dev/null", "magnetic": "/dev/null"})
    capture = tmp_path / name
    writer = CaptureWriter(capture, dumps(doc), tmp_path)
    port_of = {"laser": "laser", "magnetic": "worker1/magnetic"}
    for port, rec in _records(session):
        writer.record(port_of[port], rec, False)
    writer.close()
    return capture, doc


def _survey(*args):
    return subprocess.run(
        [sys.executable, "-m", "hybridd", "survey", *map(str, args)],
        capture_output=True, text=True, timeout=180,
    )  # fmt: skip


def test_the_command_writes_zones_the_configuration_takes(tmp_path, session):
    capture, doc = _capture(tmp_path, session)
    out = _survey(capture, "--out", tmp_path / "zones.toml")
    assert out.returncode == 0, out.stderr
    assert "4 stand(s)" in out.stdout and "zone 1: centre" in out.stdout
    # the stands by the press: their tours never leave its bend, and the command says so
    assert "looks like the stand standing elsewhere" in out.stdout
    text = (tmp_path / "zones.toml").read_text()
    (zone,) = tomllib.loads(text)["estimator"]["distortion_zone"]
    assert abs(zone["centre_m"][0] - 44.0) < 0.35
    # appended to the configuration, as the file says: it parses, with the zone
    del doc["estimator"]["distortion_zone"]
    cfg, problems = parse_config(dumps(doc) + "\n" + text)
    assert cfg is not None, problems
    assert [z.centre_m for z in cfg.estimator.distortion_zone] == [zone["centre_m"]]


def test_the_command_refuses_what_it_cannot_survey(tmp_path, session):
    capture, _ = _capture(tmp_path, session)
    walk = emulated_session(seconds=20.0, seed=1)  # the transmitter worn: never still
    worn, _ = _capture(tmp_path, walk, "walk.jsonl")
    bad = tmp_path / "bad.jsonl"
    bad.write_text("not a capture\n")
    with ThreadPoolExecutor(3) as pool:  # each a child process of its own, side by side
        no_stand, nobody, no_zones, not_one = pool.map(lambda a: _survey(*a), (
            (worn,),
            (capture, "--object", "nobody"),
            (capture, "--max-zones", "0"),  # not "no zone found above the thresholds"
            (bad,),
        ))  # fmt: skip
    assert no_stand.returncode == 1 and "no stand" in no_stand.stderr
    assert nobody.returncode == 2 and "--object, one of worker1" in nobody.stderr
    assert no_zones.returncode == 2 and "--max-zones must be 1 or more" in no_zones.stderr
    assert not_one.returncode == 2 and "hybridd survey:" in not_one.stderr
