"""`hybridd export`: a capture (or a replay's poses) and its truth as a ROS 2 bag, MCAP.

The bag is read back with Foxglove's own MCAP reader and ROS 2 decoder (the
`mcap` and `mcap-ros2-support` packages, not the rosbags that wrote it), and
its folder with rosbags' reader as `ros2 bag` would see it: topics, message
types, QoS, stamps (UTC from the capture's last offset for the whole
session, forward or backward steps of the wall clock alike), the covariance
in ROS's order, the quality fields, the frames and the transforms on /tf,
the laser's fixes at their epochs; and what is refused.
"""

from __future__ import annotations

import dataclasses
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
from ruamel.yaml import YAML
from scipy.spatial.transform import Rotation

from hybridd.config.emulated import emulated_config
from hybridd.config.toml_out import dumps
from hybridd.fusion.observations import PoseEstimate
from hybridd.output.payload import message_of
from hybridd.protocols.serial_line import byte_ns
from hybridd.recording.bag import token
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


def _write_capture(path: Path, step_ns: int, objects=("worker1",)) -> list[PoseEstimate]:
    """A capture as the daemon writes one: a laser cycle every 20 ms (the PTs seen change),
    a head and a hand pose every 10 ms, and a step of the wall clock half-way; the world
    frame named "plant" in its configuration."""
    doc = emulated_config({"laser": "/dev/null", "magnetic": "/dev/null"})
    doc.setdefault("output", {}).setdefault("ros2", {})["frame_id"] = "plant"
    writer = CaptureWriter(path, dumps(doc), path.parent, utc_offset_ns=START_UTC_NS)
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
            writer.utc(T_STEP_NS, START_UTC_NS + step_ns)
        head = ("head", "laser", 0.0, True)
        hand = ("left_hand", "bridged", 120.0 + k if k else math.inf, k % 5 != 0)
        for obj in objects:
            for comp, src, bridged, ok in (head, hand):
                p = dataclasses.replace(_pose(k, comp, src, bridged, ok), object=obj)
                writer.poses([p])
                poses.append(p)
    writer.close()
    return poses


@pytest.fixture(scope="module")
def capture(tmp_path_factory) -> tuple[Path, list[PoseEstimate]]:
    path = tmp_path_factory.mktemp("export") / "session.jsonl"
    return path, _write_capture(path, STEP_NS)


@pytest.fixture(scope="module")
def bag(capture, tmp_path_factory) -> tuple[Path, str]:
    path, _ = capture
    out = tmp_path_factory.mktemp("bag") / "session"
    run = _hybridd("export", path, "--bag", out)
    assert run.returncode == 0, run.stderr
    return out, run.stdout


def _messages(bag_dir: Path, in_time_order: bool = True) -> list[tuple[str, str, int, object]]:
    """(topic, schema name, log time, decoded message) of every message, by Foxglove's reader,
    in log-time order or as the file holds them."""
    (mcap_file,) = bag_dir.glob("*.mcap")
    with open(mcap_file, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        return [
            (ch.topic, sc.name, m.log_time, msg)
            for sc, ch, m, msg in reader.iter_decoded_messages(log_time_order=in_time_order)
        ]


def _utc(t_ns: int) -> int:
    """The bag's stamp: the offset after the step, for the whole session."""
    return t_ns + START_UTC_NS + STEP_NS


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
        assert t == _stamp_ns(msg.header) == _utc(p.t_ns) and msg.header.frame_id == "plant"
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
    assert beacon.header.frame_id == "plant" and beacon.child_frame_id == "laser/laser"
    # every pose's transform on /tf: the component's pose in the world frame
    tf = [m.transforms for topic, _, _, m in msgs if topic == "/tf"]
    pose_msgs = [(topic, m) for topic, _, _, m in msgs if topic.endswith("/pose")]
    assert len(tf) == len(pose_msgs) == 200
    for (t,), (topic, m) in zip(tf, pose_msgs, strict=True):
        assert topic == f"/hybridd/{t.child_frame_id}/pose"
        assert _stamp_ns(t.header) == _stamp_ns(m.header) and t.header.frame_id == "plant"
        tr, q, o = t.transform.translation, t.transform.rotation, m.pose.pose.orientation
        assert [tr.x, tr.y, tr.z] == [m.pose.pose.position.x, m.pose.pose.position.y,
                                      m.pose.pose.position.z]  # fmt: skip
        assert [q.x, q.y, q.z, q.w] == [o.x, o.y, o.z, o.w]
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
    # UTC throughout, written in time order: the file's own order is the stamps'
    times = [t for _, _, t, _ in _messages(bag[0], in_time_order=False)]
    assert times == sorted(times) and times[0] >= START_UTC_NS
    assert "stamps UTC" in bag[1] and "200 poses of 2 components" in bag[1]
    assert "it stepped by +37.000 s while recording" in bag[1]


def test_a_backward_step_of_the_wall_clock_does_not_run_the_bag_back(tmp_path):
    """Set back 0.3 s half-way: the last offset for every pose, so no stretch repeats."""
    poses = _write_capture(tmp_path / "s.jsonl", -300_000_000)
    run = _hybridd("export", tmp_path / "s.jsonl", "--bag", tmp_path / "b", "--no-laser")
    assert run.returncode == 0, run.stderr
    assert "it stepped by -0.300 s" in run.stdout
    msgs = _messages(tmp_path / "b", in_time_order=False)
    head = [t for topic, _, t, _ in msgs if topic == "/hybridd/worker1/head/pose"]
    want = [p.t_ns + START_UTC_NS - 300_000_000 for p in poses if p.component == "head"]
    assert head == want  # one offset: spaced as the monotonic stamps, never back
    assert not any(topic.startswith("/hybridd/laser") for topic, *_ in msgs)


def test_rosbags_reads_the_folder_as_ros2_bag_would(bag):
    with AnyReader([bag[0]]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics["/hybridd/worker1/head/pose"] == "geometry_msgs/msg/PoseWithCovarianceStamped"
        assert topics["/hybridd/worker1/head/quality"] == "hybridd_msgs/msg/PoseQuality"
        assert topics["/tf"] == "tf2_msgs/msg/TFMessage"
        n = sum(1 for _ in reader.messages())
    meta = YAML(typ="safe").load((bag[0] / "metadata.yaml").read_text())[
        "rosbag2_bagfile_information"
    ]
    assert meta["storage_identifier"] == "mcap" and meta["message_count"] == n
    qos = {t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"]
           for t in meta["topics_with_message_count"]}  # fmt: skip
    # what ros2 bag play offers: tf2's static listener asks for transient local
    (static,) = qos["/tf_static"]
    assert static["durability"] == "transient_local" and static["reliability"] == "reliable"
    assert qos["/tf"][0]["durability"] == "volatile" and qos["/tf"][0]["depth"] == 100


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


def test_echo_output_keeps_its_utc_time(capture, tmp_path):
    """`hybridd echo` lines carry t_utc_ns: the bag is stamped in UTC by them."""
    _, poses = capture
    echo = tmp_path / "echo.jsonl"
    lines = [message_of(p, "site", k, START_UTC_NS).to_dict() for k, p in enumerate(poses)]
    echo.write_text("".join(json.dumps(d) + "\n" for d in lines))
    run = _hybridd("export", echo, "--bag", tmp_path / "b")
    assert run.returncode == 0, run.stderr
    assert "stamps UTC" in run.stdout
    msgs = _messages(tmp_path / "b")
    head = [t for topic, _, t, _ in msgs if topic == "/hybridd/worker1/head/pose"]
    assert head == [p.t_ns + START_UTC_NS for p in poses if p.component == "head"]
    frames = {t.header.frame_id for topic, _, _, m in msgs if topic == "/tf" for t in m.transforms}
    assert frames == {"world"}  # not a capture: the default world frame


def test_names_that_would_share_a_topic_are_refused_and_nothing_is_left(tmp_path):
    _write_capture(tmp_path / "s.jsonl", 0, objects=("cell.1", "cell-1"))
    run = _hybridd("export", tmp_path / "s.jsonl", "--bag", tmp_path / "b")
    assert run.returncode == 2
    assert "'cell.1/head' and 'cell-1/head' would both be /hybridd/cell_1/head" in run.stderr
    assert sorted(x.name for x in tmp_path.iterdir()) == ["s.jsonl"]  # no bag, no staging


def test_topic_tokens_are_ros_names():
    assert token("cell.1") == "cell_1" and token("x---y") == "x_y" and token("9lives") == "n9lives"
    assert token("ü-frame") == "_frame" and token("left_hand") == "left_hand"
