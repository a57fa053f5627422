"""Record a live daemon session and replay it: the same poses, bit for bit."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import tomllib
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import uvloop
from e2e_helpers import (
    occluded,
    occluded_spans_s,
    record_emulated_session,
    until,
)
from rosbags.highlevel import AnyReader

from hybridd.camera.poses import read_poses
from hybridd.config.emulated import emulated_config
from hybridd.config.toml_out import dumps
from hybridd.evaluation.truth_file import read_truth_file
from hybridd.recording.capture import CaptureWriter, read_capture, record_json
from hybridd.records import MagneticRecord


def _records_in(path) -> int:
    if not path.exists():
        return 0
    with open(path) as fh:
        return sum(1 for line in fh if '"type":"magnetic"' in line)


def _empty_capture(tmp_path) -> Path:
    """A capture of the emulated site's configuration that holds no records yet."""
    capture = tmp_path / "session.jsonl"
    doc = emulated_config({"laser": "/dev/null", "magnetic": "/dev/null"})
    CaptureWriter(capture, dumps(doc), tmp_path).close()
    return capture


def _hybridd(*args: object) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hybridd", *map(str, args)], capture_output=True, text=True,
        timeout=120,
    )  # fmt: skip


def _hybridd_all(*argvs: tuple) -> list[subprocess.CompletedProcess]:
    """Several `hybridd` commands, each a child process, three at a time; in order."""
    with ThreadPoolExecutor(max_workers=3) as pool:
        return list(pool.map(lambda argv: _hybridd(*argv), argvs))


@pytest.mark.e2e
def test_replay_of_a_recorded_session_gives_the_live_poses(tmp_path):
    capture = tmp_path / "session.jsonl"

    async def reload_tighter_hands(daemon, cfg_path) -> None:
        """A reload halfway: the hands' limit down to 0.001 mm, every hand pose flagged from
        there on; a replay that did not take it where the live run did would differ."""
        await until(lambda: _records_in(capture) > 300, 40.0, "records before the reload")
        doc = tomllib.loads(cfg_path.read_text())
        for comp in doc["object"][0]["component"]:
            comp["accuracy_limit_mm"] = 0.001
        cfg_path.write_text(dumps(doc))
        daemon.send_signal(signal.SIGHUP)
        log = tmp_path / "daemon.log"
        await until(lambda: "reload applied" in log.read_text(), 10.0, "the reload applied")

    # the capture is buffered: wait for a good part of a few seconds of records to land
    main = record_emulated_session(tmp_path, ["--seconds", "40", "--seed", "12"],
                                   lambda sim: _records_in(capture) > 1000, 40.0,
                                   "records in the capture", reload_tighter_hands)  # fmt: skip
    rc, truth = uvloop.run(main)
    assert rc == 0
    header, events = read_capture(capture)
    assert "[site]" in header["config"]
    events = list(events)
    kinds = [e["type"] for e in events]
    assert kinds.count("pose") > 1000 and kinds.count("laser") > 100
    (at,) = [i for i, k in enumerate(kinds) if k == "config"]  # the reload, among the records
    hands = [e for e in events[at:] if e["type"] == "pose" and e["component"] != "head"]
    assert len(hands) > 100 and not any(e["accuracy_ok"] for e in hands)
    # what the capture is for, run side by side (both cores are free now): the replays, the
    # decodes, the export, the live poses' evaluation
    recorded = [e for e in events if e["type"] in ("laser", "magnetic")]
    ports = sorted({e["port"] for e in recorded})
    errors_of = {name: tmp_path / f"{name}_errors.jsonl" for name in ("live", "smoothed")}
    out, *decodes, verdict, paper, smooth, ex, ev_live = _hybridd_all(
        ("replay", capture, "--check", "--out", tmp_path / "poses.jsonl"),
        *(("decode", capture, "--port", port) for port in ports),
        ("replay", capture, "--check"),
        ("replay", capture, "--mode", "paper", "--out", tmp_path / "paper.jsonl"),
        ("replay", capture, "--smooth", "--out", tmp_path / "smooth.jsonl"),
        ("export", capture, "--bag", tmp_path / "bag", "--truth", truth),
        ("evaluate", capture, "--truth", truth, "--errors", errors_of["live"], "--json", "-"),
    )
    assert out.returncode == 0, out.stderr
    poses = [json.loads(x) for x in (tmp_path / "poses.jsonl").read_text().splitlines()]
    assert " 0 different" in out.stderr and "1 reload(s) taken" in out.stderr
    assert len(poses) == kinds.count("pose")
    assert {p["component"] for p in poses} == {"head", "left_hand", "right_hand"}
    # the bytes on the wire: decoded again, they give every record the tracker was fed
    for port, dec in zip(ports, decodes, strict=True):
        assert dec.returncode == 0, dec.stderr
        assert "discarded" not in dec.stderr and "errors" not in dec.stderr, dec.stderr
        lines = [json.loads(x) for x in dec.stdout.splitlines()]
        assert any(d["type"] == "Sent" for d in lines)  # the start-up's commands
        again = [(d["t_rx_ns"], d.get("seq", d.get("pos_m") and tuple(d["pos_m"])))
                 for d in lines if d["fed"]]  # fmt: skip
        fed = [(e["t_rx_ns"], e.get("seq", e.get("pos_m") and tuple(e["pos_m"])))
               for e in recorded if e["port"] == port]  # fmt: skip
        assert len(fed) > 100 and again == fed, port  # exactly what the tracker was fed
    # --check alone is the verdict: no poses on stdout
    assert verdict.returncode == 0 and " 0 different" in verdict.stderr, verdict.stderr
    assert verdict.stdout == ""
    # another estimator on the same records, for comparison
    assert paper.returncode == 0, paper.stderr
    assert (tmp_path / "paper.jsonl").stat().st_size > 0
    # the offline smoother on the same capture: a pose wherever the live run gave one
    assert smooth.returncode == 0, smooth.stderr
    smoothed = [json.loads(line) for line in (tmp_path / "smooth.jsonl").open()]
    assert " smoothed poses" in smooth.stderr
    live_stamps = {(p["component"], p["t_ns"]) for p in poses}
    assert live_stamps <= {(p["component"], p["t_ns"]) for p in smoothed}
    t = [p["t_ns"] for p in smoothed]
    assert t == sorted(t)
    # the fixture's smoothed pose at a camera's image instants: the poses file of
    # calibrate-camera and reconstruct
    head = [p for p in smoothed if p["component"] == "head"]
    mid = head[len(head) // 2]
    # "between": two live head poses (the smoother's own can start earlier, before the live
    # estimator's first, where the replay without --smooth has none)
    live_head = sorted(p["t_ns"] for p in poses if p["component"] == "head")
    instants = {"on_a_pose": mid["t_ns"], "between": (live_head[10] + live_head[11]) // 2,
                "before": head[0]["t_ns"] - 1_000_000_000}  # fmt: skip
    images = tmp_path / "images.jsonl"
    lines = [json.dumps({"image": k, "t_ns": v}) for k, v in instants.items()]
    images.write_text("\n".join(lines) + "\n")
    at, gap, ev_smoothed = _hybridd_all(
        ("replay", capture, "--smooth", "--at", images, "--out", tmp_path / "image_poses.jsonl"),
        # an instant between two poses further apart than --max-gap-ms
        ("replay", capture, "--at", images, "--max-gap-ms", "0.001",
         "--out", tmp_path / "gap_poses.jsonl"),
        ("evaluate", tmp_path / "smooth.jsonl", "--truth", truth, "--errors",
         errors_of["smoothed"], "--json", "-"),
    )  # fmt: skip
    assert at.returncode == 1 and "'before': no pose" in at.stderr, at.stderr
    assert "outside the session's poses of worker1/head" in at.stderr  # the whole session's
    assert gap.returncode == 1 and "'between': no pose (t_ns" in gap.stderr, gap.stderr
    assert "tracking gap" in gap.stderr.split("'between'")[1].splitlines()[0], gap.stderr
    got = read_poses(tmp_path / "image_poses.jsonl")
    assert set(got) == {"on_a_pose", "between"}
    on = got["on_a_pose"]
    assert on.t_ns == mid["t_ns"] and on.frame == "world"
    np.testing.assert_array_equal(on.T_frame_fixture[:3, 3], mid["p_m"])
    R = np.array(mid["R"]).reshape(3, 3)
    A = np.kron(np.eye(2), R)  # the fixture-frame covariance turned back into the world
    np.testing.assert_allclose(A @ on.cov_fixture @ A.T, np.array(mid["cov"]).reshape(6, 6),
                               rtol=1e-9, atol=1e-18)  # fmt: skip
    k = next(i for i, h in enumerate(head) if h["t_ns"] > instants["between"])  # around it
    assert k > 0
    a, b = (np.array(head[i]["p_m"]) for i in (k - 1, k))
    between = got["between"].T_frame_fixture[:3, 3]
    assert np.linalg.norm(between - (a + b) / 2) < 1e-3
    # the live poses and the smoothed ones against the emulator's ground truth; the head
    # with the whole fixture in sight (a slow host starts the daemon seconds into the
    # scenario, in or before a partial occlusion: poses there are `laser` poses too, and the
    # hands 0.1-0.3 m off in one before the transmitter's heading is learnt)
    with open(truth) as fh:
        scenario = json.loads(fh.readline())
    hidden = occluded_spans_s(scenario)
    figures, in_sight_mm = {}, {}
    for name, ev in (("live", ev_live), ("smoothed", ev_smoothed)):
        errors = errors_of[name]
        assert ev.returncode == 0, ev.stderr
        doc = json.loads(ev.stdout)
        if name == "live":  # the capture's configuration says which receiver is which
            assert doc["bodies"] == {"worker1/head": "fixture", "worker1/left_hand": "rx2",
                                     "worker1/right_hand": "rx3"}  # fmt: skip
        figures[name] = {(g["component"], g["group"]): g for g in doc["groups"]}
        rows = [json.loads(line) for line in errors.read_text().splitlines()]
        for comp in ("head", "left_hand"):
            err = [
                d["pos_err_mm"]
                for d in rows
                if d["component"] == comp and d["group"] == "laser"
                and not occluded((d["t_ns"] - scenario["t0_ns"]) / 1e9, hidden)
            ]  # fmt: skip
            assert len(err) > 100, (name, comp)
            in_sight_mm[name, comp] = float(np.sqrt(np.mean(np.square(err))))
    live = figures["live"]
    assert live[("head", "laser")]["pos_rms_mm"] < 15.0  # partial occlusions included
    assert in_sight_mm["live", "head"] < 2.0  # the fusion's ~0.9 mm
    assert in_sight_mm["live", "left_hand"] < 15.0  # ~8 mm
    assert in_sight_mm["smoothed", "head"] < in_sight_mm["live", "head"]

    # the live session as a ROS 2 bag with its truth (what Foxglove opens), stamped in UTC
    assert isinstance(header["utc_offset_ns"], int)
    assert ex.returncode == 0, ex.stderr
    assert "stamps UTC" in ex.stdout
    with AnyReader([tmp_path / "bag"]) as reader:
        counts = Counter(c.topic for c, _, _ in reader.messages())
        first_ns = reader.start_time
    comps = ("head", "left_hand", "right_hand")
    assert sum(counts[f"/hybridd/worker1/{c}/pose"] for c in comps) == kinds.count("pose")
    assert counts["/hybridd/laser/laser/fixes"] == kinds.count("laser")
    bodies = read_truth_file(truth).tracks
    for body in ("fixture", "rx2", "transmitter"):
        assert counts[f"/truth/{body}/pose"] == len(bodies[body].t_ns) > 500
    assert abs(first_ns - time.time_ns()) < 600e9  # UTC, from the recording's minute


def test_smooth_refuses_to_be_checked_against_the_live_poses(tmp_path):
    capture = _empty_capture(tmp_path)
    out = _hybridd("replay", capture, "--smooth", "--check")
    assert out.returncode == 2
    assert "--smooth" in out.stderr


def test_replay_counts_records_of_ports_the_configuration_does_not_have(tmp_path):
    capture = _empty_capture(tmp_path)
    rec = MagneticRecord(1, (0.1, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), 1_000_000, False)
    with open(capture, "a") as fh:
        fh.write(json.dumps(record_json("nope/magnetic", rec, False)) + "\n")
    out = _hybridd("replay", capture, "--out", tmp_path / "poses.jsonl")
    assert out.returncode == 0, out.stderr
    assert "1 records of ports the configuration does not have (left out)" in out.stderr


def test_replay_refuses_a_file_that_is_not_a_capture(tmp_path):
    bad = tmp_path / "x.jsonl"
    bad.write_text('{"type": "header", "format": "something else"}\n')
    out = subprocess.run(
        [sys.executable, "-m", "hybridd", "replay", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2
    assert "not a hybridd-capture/1 capture" in out.stderr


def test_replay_names_a_calibration_file_that_has_gone(tmp_path):
    doc = emulated_config({"laser": "/dev/null", "magnetic": "/dev/null"})
    doc["object"][0].pop("X_fixture_refrx", None)
    doc["object"][0]["calibration"] = "calibration/worker1.toml"
    capture = tmp_path / "session.jsonl"
    CaptureWriter(capture, dumps(doc), tmp_path).close()
    out = subprocess.run(
        [sys.executable, "-m", "hybridd", "replay", str(capture)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2, out.stderr
    assert "worker1.toml" in out.stderr and "Traceback" not in out.stderr


def test_replay_uses_the_calibration_recorded_in_the_capture(tmp_path):
    """A capture carries its calibration files: a replay works after the file has gone."""
    calib = Path(__file__).parents[1] / "config" / "calibration" / "worker1.toml"
    doc = emulated_config({"laser": "/dev/null", "magnetic": "/dev/null"})
    doc["object"][0].pop("X_fixture_refrx", None)
    doc["object"][0]["calibration"] = "calibration/worker1.toml"
    capture = tmp_path / "session.jsonl"
    files = {"calibration/worker1.toml": calib.read_text()}
    CaptureWriter(capture, dumps(doc), tmp_path / "gone", files).close()
    out = subprocess.run(
        [sys.executable, "-m", "hybridd", "replay", str(capture), "--check"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    assert " 0 different" in out.stderr
    header, _ = read_capture(capture)
    assert header["files"] == files


def test_at_names_the_line_of_an_image_without_a_time_stamp(tmp_path):
    capture = _empty_capture(tmp_path)
    images = tmp_path / "images.jsonl"
    images.write_text('{"image": "a.png", "t_ns": 5}\n{"image": "b.png"}\n')
    out = _hybridd("replay", capture, "--at", images)
    assert out.returncode == 2
    assert f"{images}:2: image 'b.png' has no time stamp" in out.stderr


def test_a_capture_cut_short_is_read_to_its_last_whole_line(tmp_path):
    """A daemon killed mid-write leaves half a line: a replay reads up to it and warns; a
    line that is not JSON before the end is an exit-2 error naming it."""
    capture = _empty_capture(tmp_path)
    whole = capture.read_text()
    capture.write_text(whole + '{"type":"reset","port":"laser"}\n{"type":"lase')
    out = _hybridd("replay", capture, "--smooth")
    assert out.returncode == 0, out.stderr
    assert "cut short" in out.stderr and "Traceback" not in out.stderr
    capture.write_text(whole + '{"type":"lase\n{"type":"reset","port":"laser"}\n')
    out = _hybridd("replay", capture)
    assert out.returncode == 2
    assert f"{capture}:2: not a JSON line" in out.stderr and "Traceback" not in out.stderr
    for bad, why in ((b"[1, 2]\n", "not an event"), (b'{"type": "reset"}\xff\n', "not UTF-8")):
        capture.write_bytes(whole.encode() + bad + b'{"type":"reset","port":"laser"}\n')
        out = _hybridd("replay", capture)
        assert out.returncode == 2 and f"{capture}:2: {why}" in out.stderr, out.stderr


def test_at_refuses_an_image_twice_and_its_options_alone(tmp_path):
    capture = _empty_capture(tmp_path)
    images = tmp_path / "images.jsonl"
    images.write_text('{"image": "a.png", "t_ns": 5}\n{"image": "a.png", "t_ns": 9}\n')
    twice = _hybridd("replay", capture, "--at", images)
    assert twice.returncode == 2 and f"{images}:2: image 'a.png' appears twice" in twice.stderr
    alone = _hybridd("replay", capture, "--object", "worker1")
    assert alone.returncode == 2 and "go with --at" in alone.stderr


def _offline_capture(tmp_path) -> Path:
    """A 3 s emulated session through the configuration's tracker, recorded as the daemon
    records it (records, then the poses they gave)."""
    from hybridd.config.model import HybriddConfig
    from hybridd.config.specs import plan
    from hybridd.evaluation.replay import emulated_session, replay
    from hybridd.fusion.tracker import Tracker

    doc = emulated_config({"laser": "/dev/null", "magnetic": "/dev/null"})
    specs = plan(HybriddConfig.model_validate(doc), tmp_path)
    tracker = Tracker(specs.lasers, specs.objects)
    capture = tmp_path / "session.jsonl"
    writer = CaptureWriter(capture, dumps(doc), tmp_path)
    port_of = {"laser": "laser", "magnetic": "worker1/magnetic"}
    feed = tracker.on_record

    def on_record(port, record, maybe_lost=False):
        writer.record(port_of[port], record, maybe_lost)
        poses = feed(port_of[port], record, maybe_lost)
        writer.poses(poses)
        return poses

    tracker.on_record = on_record  # type: ignore[method-assign]
    assert replay(emulated_session(seconds=3.0, seed=2), tracker)
    writer.close()
    return capture


def test_replay_check_says_why_poses_differ(tmp_path, capsys):
    from hybridd.cli import main

    def check() -> tuple[int, str]:  # in this process: the exit status, stderr
        rc = main(["replay", str(capture), "--check"])
        return rc, capsys.readouterr().err

    capture = _offline_capture(tmp_path)
    rc, err = check()
    assert rc == 0 and " 0 different" in err, err
    lines = capture.read_text().splitlines()
    header = json.loads(lines[0])
    assert header["recorded_by"].startswith("hybridd ") and len(header["estimator_code"]) == 12
    k = next(i for i, line in enumerate(lines) if '"type":"pose"' in line)
    pose = json.loads(lines[k])
    pose["p_m"][0] += 0.001  # one live pose that this code would not give
    lines[k] = json.dumps(pose)
    capture.write_text("\n".join(lines) + "\n")
    rc, err = check()
    assert rc == 1 and " 1 different" in err
    assert "by the same estimator code as live: a bug" in err, err
    lines[0] = json.dumps({**header, "estimator_code": "0123456789ab"})
    capture.write_text("\n".join(lines) + "\n")
    rc, err = check()
    assert rc == 1
    assert "estimator code 0123456789ab; this is" in err, err
    assert "a changed estimator gives other poses" in err
