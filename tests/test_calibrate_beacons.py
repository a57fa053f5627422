"""`hybridd calibrate-beacons`: a mis-surveyed second beacon pair found and corrected from a
capture of the worker walking through the stretch both pairs see."""

from __future__ import annotations

import heapq
import subprocess
import sys
import tomllib
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hybridd.calibration.beacons import register, sightings
from hybridd.config.emulated import emulated_config
from hybridd.config.specs import transform_table
from hybridd.config.toml_out import dumps
from hybridd.drivers import make_driver
from hybridd.evaluation.metrics import errors_against_truth
from hybridd.evaluation.replay import (
    emulated_session,
    estimator_config_for_truth,
    replay,
    specs_for_truth,
)
from hybridd.evaluation.truth import scenario_for
from hybridd.fusion.tracker import Tracker
from hybridd.geometry import T_from_rotvec
from hybridd.geometry.se3 import T_from_pose
from hybridd.recording.capture import CaptureWriter
from hybridd.records import LaserCycle, MagneticRecord
from hybridd.timebase import LaserClock

# a survey error of 0.05 deg of yaw and 3 mm: 40 m from its beacon, 35 mm on the floor
SURVEY_ERROR = T_from_rotvec([0.002, -0.003, 0.001], [0.0, 0.0, np.radians(0.05)])


@pytest.fixture(scope="module")
def session():
    return emulated_session(seconds=40.0, seed=1, beacon_pairs=2)  # crosses the overlap


def _records(session):
    """(port, record, lost) in arrival order, as the daemon's transport hands them over."""
    decs = {n: make_driver(o).decoder for n, o in session.driver_options.items()}
    streams = [[(t, n, d) for t, d in session.capture.chunks[n]] for n in decs]
    for t, n, data in heapq.merge(*streams):
        dec = decs[n]
        before = dec.counters.discarded_bytes
        dec.receive_data(data, t)
        for rec in dec.drain():
            if isinstance(rec, LaserCycle | MagneticRecord):
                yield n, rec, dec.counters.discarded_bytes != before


def _mis_surveyed(session):
    lasers, obj = specs_for_truth(session.header)
    true = {spec.port: spec.T_world_beacon for spec in lasers}
    wrong = [replace(lasers[0]), replace(lasers[1], T_world_beacon=true["laser2"] @ SURVEY_ERROR)]
    return true, wrong, obj


def test_the_second_pair_is_registered_to_the_first(session):
    true, lasers, _ = _mis_surveyed(session)
    clocks = {s.port: LaserClock(s.latency_ns, s.byte_ns) for s in lasers}
    cycles = ((n, r) for n, r, _ in _records(session) if isinstance(r, LaserCycle))
    seen = sightings(cycles, clocks)
    reg = register("laser", seen["laser"], "laser2", seen["laser2"])
    assert reg.cycles > 150 and reg.rejected < reg.points // 20
    assert reg.rms_mm < 1.0  # the PTs' noise (0.2 mm per axis, two of them, interpolated)
    assert abs(reg.time_offset_ns) < 100_000  # both latencies configured right
    T = reg.T_world_other(true["laser"])
    d = np.linalg.inv(true["laser2"]) @ T
    # the rotation about the walk is pinned least (the points span 1 m along it, 3-8 cm
    # across): within 4 of its predicted sigmas, whatever the seed
    assert np.degrees(Rotation.from_matrix(d[:3, :3]).magnitude()) < 4 * max(reg.rot_sigma_deg)
    assert max(reg.rot_sigma_deg) < 0.01
    # where the overlap is (x = 40 m, the lower straight, head height): within 0.1 mm
    p = np.array([40.0, -8.0, 1.8, 1.0])
    p_b2 = np.linalg.inv(true["laser2"]) @ p
    assert np.linalg.norm((T @ p_b2 - p)[:3]) < 1e-4


def test_a_mis_surveyed_pair_shakes_the_head_where_the_pairs_overlap(session):
    true, wrong, obj = _mis_surveyed(session)
    header = session.header
    cfg = estimator_config_for_truth(header)
    scenario = scenario_for(header)

    def overlap_rms_mm(lasers) -> float:
        poses = replay(session, Tracker(lasers, [obj]))
        head = errors_against_truth(poses, scenario, header, cfg)["head"]
        x = scenario.body(head.t_s)["fixture"][:, 0, 3]
        m = (x > 38.5) & (x < 41.5) & (head.phase == "visible")
        return float(np.sqrt(np.mean(head.pos_mm[m] ** 2)))

    right = [replace(wrong[1], T_world_beacon=true["laser2"])]
    assert overlap_rms_mm(wrong) > 5 * overlap_rms_mm([wrong[0], *right])


def test_the_command_on_a_capture(tmp_path, session):
    _, wrong, _ = _mis_surveyed(session)
    ports = {"laser": "/dev/null", "laser2": "/dev/null", "magnetic": "/dev/null"}
    doc = emulated_config(ports)
    doc["laser"][1]["T_world_beacon"] = transform_table(wrong[1].T_world_beacon)
    assert doc["laser"][1]["latency_ms"] == 2.5  # the emulated laser2's own
    doc["laser"][1]["latency_ms"] = 2.0  # ... configured 0.5 ms short
    capture = tmp_path / "session.jsonl"
    writer = CaptureWriter(capture, dumps(doc), tmp_path)
    port_of = {"laser": "laser", "laser2": "laser2", "magnetic": "worker1/magnetic"}
    for name, rec, lost in _records(session):
        writer.record(port_of[name], rec, lost)
    writer.close()
    out = subprocess.run(
        [sys.executable, "-m", "hybridd", "calibrate-beacons", str(capture),
         "--out", str(tmp_path / "survey.toml")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "laser2:" in out.stdout and "cycles matched" in out.stdout
    # the configured survey's error, as the command sees it: 0.05 deg
    line = next(x for x in out.stdout.splitlines() if "the configured survey is" in x)
    deg = float(line.split("the configured survey is ")[1].split(" deg")[0])
    assert abs(deg - 0.05) < 0.002, line
    assert "epochs came out +0.4" in out.stdout  # the short latency, found (0.48 ms)
    laser2 = tomllib.loads((tmp_path / "survey.toml").read_text())["laser2"]
    assert laser2["latency_ms"] == pytest.approx(2.5, abs=0.05)
    fitted = laser2["T_world_beacon"]
    T = T_from_pose(fitted["translation_m"], fitted["quaternion_wxyz"])
    true_T = specs_for_truth(session.header)[0][1].T_world_beacon
    p = np.array([40.0, -8.0, 1.8, 1.0])
    assert np.linalg.norm((T @ np.linalg.inv(true_T) @ p - p)[:3]) < 2e-4
    # a reference that is not a laser of the capture: exit 2
    bad = subprocess.run(
        [sys.executable, "-m", "hybridd", "calibrate-beacons", str(capture), "--reference", "x"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert bad.returncode == 2 and "--reference 'x'" in bad.stderr
    # a laser record with a field of the wrong type: exit 2, no traceback
    lines = capture.read_text().splitlines()
    k = next(i for i, line in enumerate(lines) if '"type":"laser"' in line)
    lines[k] = lines[k].replace('"t_device_us":', '"t_device_us":"x","was":')
    capture.write_text("\n".join(lines) + "\n")
    bad = subprocess.run(
        [sys.executable, "-m", "hybridd", "calibrate-beacons", str(capture)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert bad.returncode == 2 and "Traceback" not in bad.stderr, bad.stderr


def test_the_estimator_and_the_daemon_tell_of_disagreeing_surveys(tmp_path, session, caplog):
    true, wrong, obj = _mis_surveyed(session)
    right = [wrong[0], replace(wrong[1], T_world_beacon=true["laser2"])]
    seen = {}
    for name, lasers in (("wrong", wrong), ("right", right)):
        tracker = Tracker(lasers, [obj])
        replay(session, tracker)
        seen[name] = tracker.estimators[obj.name].stats.laser_disagreement_mm
    # laser2's epochs come 0.5 ms after laser's: its fixes are compared with the state
    # laser's fix left; 0.05 deg at 40 m from its beacon is 34 mm there
    assert 25.0 < seen["wrong"]["laser2"] < 45.0
    assert seen["right"]["laser2"] < 1.0
    # the daemon warns once per object and laser, from its status document
    from hybridd.config.load import load_config
    from hybridd.daemon.app import Daemon
    from hybridd.daemon.sd_notify import Notifier

    cfg = tmp_path / "hybridd.toml"
    ports = {name: str(tmp_path / name) for name in ("laser", "laser2", "magnetic")}
    cfg.write_text(dumps(emulated_config(ports)))
    daemon = Daemon(load_config(cfg, ports_must_exist=False), Notifier(env={}))
    doc = {"objects": {"worker1": {"estimator": {"laser_disagreement_mm": seen["wrong"]}}}}
    with caplog.at_level("WARNING", logger="hybridd.daemon"):
        daemon._warn_disagreeing_lasers(doc)
        daemon._warn_disagreeing_lasers(doc)
        daemon._warn_disagreeing_lasers({"objects": {"worker1": {"estimator": {
            "laser_disagreement_mm": seen["right"]}}}})  # fmt: skip
    warnings = [r.getMessage() for r in caplog.records if "calibrate-beacons" in r.getMessage()]
    assert len(warnings) == 1 and "worker1: the fixes of laser2 are" in warnings[0]
