"""`hybridd export`: a capture (or a replay's poses) and its truth as a ROS 2 bag, MCAP.

The bag is read back with Foxglove's own MCAP reader and ROS 2 decoder (the
`mcap` and `mcap-ros2-support` packages, not the rosbags that wrote it), and
its folder with rosbags' reader as `ros2 bag` would see it: topics, message
types, stamps (UTC from the capture's offset, the step of the wall clock
taken where it happened), the covariance in ROS's order, the quality
fields, the frames, the laser's fixes at their epochs.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from scipy.spatial.transform import Rotation

from hybridd.config.emulated import emulated_config
from hybridd.config.toml_out import dumps
from hybridd.fusion.observations import PoseEstimate
from hybridd.protocols.serial_line import byte_ns
from hybridd.recording.capture import CaptureWriter, pose_json
from hybridd.records import LaserCycle, TransponderFix

START_UTC_NS = 1_780_000_000_000_000_000
STEP_NS = 37_000_000_000  # the wall clock set 37 s forward at T_STEP_NS
T0_NS = 5_000_000_000
T_STEP_NS = T0_NS + 500_000_000
LASER_RX_NS = 20_000_000  # a laser sentence's last byte arrives this long after its epoch


def _hybridd(*args: object) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hybridd", *map(str, args)], capture_output=True, text=True,
        timeout=120,
    )  # fmt: skip


def _pose(k: int, component: str, source: str, bridged_ms: float, ok: bool) -> PoseEstimate:
    rng = np.random.default_rng(k)
    A = rng.normal(size=(6, 6)) * 1e-3
    R = Rotation.from_rotvec(rng.normal(size=3) * 0.3).as_matrix()
    return PoseEstimate(
        "worker1", component, T0_NS + k * 10_000_000, R, rng.normal(size=3) + [44.0, -8.0, 1.0],
        rng.normal(size=3), rng.normal(size=3), A @ A.T, source, bridged_ms, ok,
    )  # fmt: skip


@pytest.fixture(scope="module")
def capture(tmp_path_factory) -> tuple[Path, list[PoseEstimate]]:
    """A capture as the daemon writes one: a laser cycle every 22 ms (the PTs seen change),
    a head and a hand pose every 10 ms, and a step of the wall clock half-way."""
    tmp = tmp_path_factory.mktemp("export")
    doc = emulated_config({"laser": "/dev/null", "magnetic": "/dev/null"})
    path = tmp / "session.jsonl"
    writer = CaptureWriter(path, dumps(doc), tmp, utc_offset_ns=START_UTC_NS)
    poses: list[PoseEstimate] = []
    for k in range(100):
        t_ns = T0_NS + k * 10_000_000
        if k % 2 == 0:
            n_seen = 1 + k % 3
            fixes = tuple(
                TransponderFix(pt, "V", (1.0 + pt, 2.0, 0.5 * k)) if pt <= n_seen
                else TransponderFix(pt, "L", None)
                for pt in (1, 2, 3)
            )  # fmt: skip
            cycle = LaserCycle(k, 10_000 * k, 10_000 * k, fixes, t_ns + LASER_RX_NS, 0, 148)
            writer.record("laser", cycle, False)
        if t_ns == T_STEP_NS:
            writer.utc(T_STEP_NS, START_UTC_NS + STEP_NS)
        head = ("head", "laser", 0.0, True)
        hand = ("left_hand", "bridged", 120.0 + k if k else math.inf, k % 5 != 0)
        for comp, src, bridged, ok in (head, hand):
            p = _pose(k, comp, src, bridged, ok)
            writer.poses([p])
            poses.append(p)
    writer.close()
    return path, poses


@pytest.fixture(scope="module")
def bag(capture, tmp_path_factory) -> tuple[Path, str]:
    path, _ = capture
    out = tmp_path_factory.mktemp("bag") / "session"
    run = _hybridd("export", path, "--bag", out)
    assert run.returncode == 0, run.stderr
    return out, run.stdout


def _messages(bag_dir: Path) -> list[tuple[str, str, int, object]]:
    """(topic, schema name, log time, decoded message) of every message, by Foxglove's reader."""
    (mcap_file,) = bag_dir.glob("*.mcap")
    with open(mcap_file, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        return [
            (ch.topic, sc.name, m.log_time, msg)
            for sc, ch, m, msg in reader.iter_decoded_messages(log_time_order=True)
        ]


def _utc(t_ns: int) -> int:
    return t_ns + START_UTC_NS + (STEP_NS if t_ns >= T_STEP_NS else 0)


def _stamp_ns(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def test_every_pose_is_in_the_bag_with_its_covariance_in_ros_order(capture, bag):
    _, poses = capture
    msgs = _messages(bag[0])
    by_topic: dict[str, list] = {}
    for topic, schema, t, msg in msgs:
        by_topic.setdefault(topic, []).append((schema, t, msg))
    hand = [p for p in poses if p.component == "left_hand"]
    got = by_topic["/hybridd/worker1/left_hand/pose"]
    assert len(got) == len(hand)
    for p, (schema, t, msg) in zip(hand, got, strict=True):
        assert schema == "geometry_msgs/msg/PoseWithCovarianceStamped"
        assert t == _stamp_ns(msg.header) == _utc(p.t_ns) and msg.header.frame_id == "world"
        pos = msg.pose.pose.position
        assert [pos.x, pos.y, pos.z] == p.p_world_m.tolist()
        q = msg.pose.pose.orientation
        R = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
        np.testing.assert_allclose(R, p.R_world, atol=1e-12)
        C = np.array(msg.pose.covariance).reshape(6, 6)
        # ROS: position then rotation; hybridd: rotation then position
        np.testing.assert_array_equal(C[:3, :3], p.cov[3:, 3:])
        np.testing.assert_array_equal(C[3:, 3:], p.cov[:3, :3])
        np.testing.assert_array_equal(C[:3, 3:], p.cov[3:, :3])


def test_the_quality_topic_says_source_bridging_flag_and_predicted_error(capture, bag):
    _, poses = capture
    hand = [p for p in poses if p.component == "left_hand"]
    got = [(s, m) for topic, s, _, m in _messages(bag[0])
           if topic == "/hybridd/worker1/left_hand/quality"]  # fmt: skip
    assert len(got) == len(hand)
    for p, (schema, q) in zip(hand, got, strict=True):
        assert schema == "hybridd_msgs/msg/PoseQuality"
        assert q.header.frame_id == "worker1/left_hand" and _stamp_ns(q.header) == _utc(p.t_ns)
        assert q.source == "bridged" and q.accuracy_ok == p.accuracy_ok
        never = math.isinf(p.bridged_ms)  # NaN in the message
        assert math.isnan(q.bridged_ms) if never else q.bridged_ms == p.bridged_ms
        d = p.cov.diagonal()
        assert q.pos_rms_mm == pytest.approx(1e3 * math.sqrt(d[3:].sum()), rel=1e-12)
        assert q.rot_rms_deg == pytest.approx(math.degrees(math.sqrt(d[:3].sum())), rel=1e-12)


def test_frames_laser_fixes_and_stamps(capture, bag):
    msgs = _messages(bag[0])
    static = [m for topic, _, _, m in msgs if topic == "/tf_static"]
    assert len(static) == 1
    (beacon,) = static[0].transforms
    assert beacon.header.frame_id == "world" and beacon.child_frame_id == "laser/laser"
    children = {t.child_frame_id for topic, _, _, m in msgs if topic == "/tf" for t in m.transforms}
    assert children == {"worker1/head", "worker1/left_hand"}
    clouds = [(t, m) for topic, _, t, m in msgs if topic == "/hybridd/laser/laser/fixes"]
    assert len(clouds) == 50
    for k, (_, cloud) in zip(range(0, 100, 2), clouds, strict=True):
        assert cloud.header.frame_id == "laser/laser" and [f.name for f in cloud.fields] == [
            "x", "y", "z", "pt_id"]  # fmt: skip
        pts = np.frombuffer(bytes(cloud.data), "<f4").reshape(-1, 4)
        assert pts[:, 3].tolist() == [1.0, 2.0, 3.0][: 1 + k % 3]  # the PTs seen, only
        np.testing.assert_allclose(pts[:, 2], 0.5 * k)
    # a cycle is stamped at its epoch, mapped as live: its arrival, less the sentence's
    # time on the wire and the controller's latency
    laser = emulated_config({"laser": "/dev/null", "magnetic": "/dev/null"})["laser"][0]
    before_ns = 148 * byte_ns(laser["baud"]) + round(laser["latency_ms"] * 1e6)
    for k, (t, _) in enumerate(clouds):
        t_rx_ns = T0_NS + 2 * k * 10_000_000 + LASER_RX_NS
        assert abs(t - _utc(t_rx_ns - before_ns)) < 1_000, k
    # UTC throughout, with the wall clock's step taken where it happened
    times = [t for _, _, t, _ in msgs]
    assert times == sorted(times) and times[0] >= START_UTC_NS
    assert "stamps UTC" in bag[1] and "200 poses of 2 components" in bag[1]


def test_rosbags_reads_the_folder_as_ros2_bag_would(bag):
    with AnyReader([bag[0]]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics["/hybridd/worker1/head/pose"] == "geometry_msgs/msg/PoseWithCovarianceStamped"
        assert topics["/hybridd/worker1/head/quality"] == "hybridd_msgs/msg/PoseQuality"
        assert topics["/tf"] == "tf2_msgs/msg/TFMessage"
        n = sum(1 for _ in reader.messages())
    meta = (bag[0] / "metadata.yaml").read_text()
    assert "storage_identifier: mcap" in meta and f"message_count: {n}" in meta


def test_a_replay_and_its_truth(capture, tmp_path):
    """A replay's poses have no UTC: stamps stay host monotonic; truth bodies get topics."""
    _, poses = capture
    replayed = tmp_path / "poses.jsonl"
    replayed.write_text("".join(json.dumps(pose_json(p)) + "\n" for p in poses))
    truth = tmp_path / "truth.jsonl"
    lines = [
        {"type": "pose", "t_ns": T0_NS + k * 10_000_000, "left_hand": [44, -8, k, 1, 0, 0, 0]}
        for k in range(30)
    ]
    truth.write_text("".join(json.dumps(d) + "\n" for d in lines))
    run = _hybridd("export", replayed, "--bag", tmp_path / "b", "--truth", truth)
    assert run.returncode == 0, run.stderr
    assert "30 truth samples of 1 bodies" in run.stdout and "host monotonic" in run.stdout
    msgs = _messages(tmp_path / "b")
    got = [(t, m) for topic, _, t, m in msgs if topic == "/truth/left_hand/pose"]
    assert [t for t, _ in got] == [d["t_ns"] for d in lines]
    assert [m.pose.position.z for _, m in got] == [d["left_hand"][2] for d in lines]
    assert not any(topic.startswith("/hybridd/laser") for topic, *_ in msgs)
    children = {t.child_frame_id for topic, _, _, m in msgs if topic == "/tf" for t in m.transforms}
    assert "truth/left_hand" in children


def test_export_refuses_to_overwrite_and_names_a_bad_input(capture, tmp_path):
    path, _ = capture
    (tmp_path / "exists").mkdir()
    run = _hybridd("export", path, "--bag", tmp_path / "exists")
    assert run.returncode == 2 and "exists already" in run.stderr
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"type": "pose", "object": "w"}\n')
    run = _hybridd("export", bad, "--bag", tmp_path / "new")
    assert run.returncode == 2 and "bad.jsonl:1" in run.stderr and not (tmp_path / "new").exists()
