"""ROS 2 PoseStamped output: CDR bytes and type hash against rosbags, attachment, keys, Zenoh.

rosbags (a test dependency only) is the reference: its CDR serializer must
produce the very bytes hybridd writes by hand, its deserializer must read
what arrives over a real Zenoh session, and its RIHS01 hash must be the
constant in hybridd.output.ros2. The attachment layout is checked against
zenoh-ext's own serializer, which rmw_zenoh uses to write and read it.
"""

from __future__ import annotations

import asyncio
import math
import queue
import threading
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
import zenoh
import zenoh.ext as zext
from e2e_helpers import free_tcp_port, loopback_session
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation

from hybridd.config.checks import check
from hybridd.config.model import HybriddConfig, Ros2, Zenoh
from hybridd.daemon.pipeline import ComponentState
from hybridd.daemon.publisher import PosePublisher
from hybridd.fusion.observations import PoseEstimate
from hybridd.output.keys import Keys
from hybridd.output.payload import quat_wxyz_from_matrix
from hybridd.output.publisher import ZenohOutput
from hybridd.output.ros2 import (
    ATTACHMENT,
    DDS_TYPE_NAME,
    TF_DDS_TYPE_NAME,
    TF_TYPE_HASH,
    TF_TYPE_NAME,
    TYPE_HASH,
    TYPE_NAME,
    Ros2Keys,
    attachment,
    bridge_key,
    gid_of,
    graph_tokens,
    name_token_problem,
    parse_attachment,
    pose_stamped_cdr,
    rmw_zenoh_key,
    stamp_of,
    tf_message_cdr,
    topic_name,
)
from hybridd.output.utc import UtcClock
from hybridd.output.zenoh_config import zenoh_config

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "config" / "hybridd.example.toml"
TS = get_typestore(Stores.ROS2_JAZZY)
UTC_OFFSET_NS = 1_765_000_000 * 10**9


def rosbags_cdr(sec, nanosec, frame_id, pos, quat_xyzw) -> bytes:
    """The reference: rosbags' CDR (little-endian) of the same PoseStamped."""
    M = TS.types
    msg = M[TYPE_NAME](
        header=M["std_msgs/msg/Header"](
            stamp=M["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame_id
        ),
        pose=M["geometry_msgs/msg/Pose"](
            position=M["geometry_msgs/msg/Point"](x=pos[0], y=pos[1], z=pos[2]),
            orientation=M["geometry_msgs/msg/Quaternion"](
                x=quat_xyzw[0], y=quat_xyzw[1], z=quat_xyzw[2], w=quat_xyzw[3]
            ),
        ),
    )
    return bytes(TS.serialize_cdr(msg, TYPE_NAME, little_endian=True))


def estimate(rng: np.random.Generator, obj: str = "worker1", comp: str = "left_hand"):
    return PoseEstimate(
        object=obj,
        component=comp,
        t_ns=123_456_789_012_345,
        R_world=Rotation.random(random_state=rng.integers(1 << 31)).as_matrix(),
        p_world_m=rng.normal(size=3) * 30,
        v_world_m_s=rng.normal(size=3),
        w_world_rad_s=rng.normal(size=3),
        cov=np.eye(6) * 1e-6,
        source="laser",
        bridged_ms=0.0,
        accuracy_ok=True,
    )


# ---------------------------------------------------------------- type hash, CDR


@pytest.mark.parametrize("store", [Stores.ROS2_JAZZY, Stores.LATEST])
def test_type_hash_is_rosbags_rihs01(store):
    assert get_typestore(store).hash_rihs01(TYPE_NAME) == TYPE_HASH


def test_dds_type_name_is_the_ros_type_name_in_dds_form():
    pkg, kind, name = TYPE_NAME.split("/")
    assert f"{pkg}::{kind}::dds_::{name}_" == DDS_TYPE_NAME


@pytest.mark.parametrize("frame_id", ["", "w", "map", "world", "odom_1", "a" * 9, "ü-frame"])
def test_cdr_is_rosbags_byte_for_byte_for_every_string_padding(frame_id):
    args = (1_765_432_100, 999_999_999, frame_id, (1.5, -2.25, 3e3), (0.1, -0.2, 0.3, 0.9))
    ours = pose_stamped_cdr(*args)
    assert ours == rosbags_cdr(*args)
    assert ours[:4] == b"\x00\x01\x00\x00"
    # position 8-byte aligned after the 4-byte encapsulation header, 7 doubles to the end
    assert (len(ours) - 4) % 8 == 0 and len(ours) - 4 - 56 >= 12 + len(frame_id.encode()) + 1


def test_cdr_layout_of_a_known_message():
    b = pose_stamped_cdr(5, 7, "world", (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0))
    assert b.hex() == (
        "00010000" "05000000" "07000000" "06000000" "776f726c6400" "000000000000"
        + "000000000000f03f" "0000000000000040" "0000000000000840"
        + "0000000000000000" * 3 + "000000000000f03f"
    )  # fmt: skip


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=300, deadline=None)
@given(
    sec=st.integers(-(2**31), 2**31 - 1),
    nanosec=st.integers(0, 10**9 - 1),
    frame_id=st.text(st.characters(min_codepoint=1, max_codepoint=0x2FFF), max_size=40),
    pos=st.tuples(finite, finite, finite),
    quat=st.tuples(finite, finite, finite, finite),
)
def test_cdr_is_rosbags_byte_for_byte_property(sec, nanosec, frame_id, pos, quat):
    assert pose_stamped_cdr(sec, nanosec, frame_id, pos, quat) == rosbags_cdr(
        sec, nanosec, frame_id, pos, quat
    )


def test_cdr_refuses_stamps_outside_builtin_time():
    with pytest.raises(ValueError):
        pose_stamped_cdr(2**31, 0, "w", (0, 0, 0), (0, 0, 0, 1))
    with pytest.raises(ValueError):
        pose_stamped_cdr(0, 10**9, "w", (0, 0, 0), (0, 0, 0, 1))


def test_stamp_of_splits_utc_ns():
    assert stamp_of(1_765_000_000_123_456_789) == (1_765_000_000, 123_456_789)
    assert stamp_of(0) == (0, 0)


# ---------------------------------------------------------------- attachment, keys


def test_attachment_is_rmw_zenohs_33_bytes_as_zenoh_ext_serializes_them():
    gid = bytes(range(100, 116))
    att = attachment(42, 1_765_000_000_123_456_789, gid)
    assert len(att) == ATTACHMENT.size == 33
    # rmw_zenoh writes (int64 seq, int64 source_timestamp, std::array<uint8_t, 16> gid)
    # with zenoh::ext::Serializer: the array as a LEB128 length, then its bytes
    ref = zext.z_serialize((zext.Int64(42), zext.Int64(1_765_000_000_123_456_789), gid))
    assert att == ref.to_bytes()
    assert att[:8] == (42).to_bytes(8, "little")
    assert att[8:16] == (1_765_000_000_123_456_789).to_bytes(8, "little")
    assert att[16] == 16 and att[17:] == gid
    assert parse_attachment(att) == (42, 1_765_000_000_123_456_789, gid)
    assert zext.z_deserialize(tuple[zext.Int64, zext.Int64, bytes], ref) == (
        42,
        1_765_000_000_123_456_789,
        gid,
    )


def test_attachment_refuses_a_gid_that_is_not_16_bytes():
    with pytest.raises(ValueError):
        attachment(1, 0, bytes(24))
    with pytest.raises(ValueError):
        parse_attachment(bytes(32))


def test_gid_is_16_bytes_stable_and_distinct():
    a = gid_of("zid1", "0/hybridd/w/head/pose")
    assert len(a) == 16 and a == gid_of("zid1", "0/hybridd/w/head/pose")
    assert a != gid_of("zid2", "0/hybridd/w/head/pose")
    assert a != gid_of("zid1", "0/hybridd/w/left_hand/pose")


def test_rmw_zenoh_key_format():
    topic = topic_name("hybridd", "worker1", "head")
    assert topic == "/hybridd/worker1/head/pose"
    key = rmw_zenoh_key(7, topic)
    assert key == (
        "7/hybridd/worker1/head/pose/geometry_msgs::msg::dds_::PoseStamped_/"
        "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
    )
    assert str(zenoh.KeyExpr(key)) == key  # a valid, canonical key expression
    # what an rmw_zenoh subscriber of any type on domain 7 would subscribe to
    assert zenoh.KeyExpr("7/hybridd/worker1/head/pose/*/*").intersects(key)


def test_bridge_key_is_the_topic_without_its_slash():
    assert bridge_key("/hybridd/worker1/head/pose") == "hybridd/worker1/head/pose"
    keys = Ros2Keys("bridge", 3, "plant/hybridd")
    assert keys.key("w", "head") == "plant/hybridd/w/head/pose"
    assert not keys.with_attachment
    assert (
        Ros2Keys("rmw_zenoh", 3, "plant/hybridd")
        .key("w", "head")
        .startswith("3/plant/hybridd/w/head/pose/geometry_msgs::msg::dds_::PoseStamped_/RIHS01_")
    )


def _parse_graph_token(key: str) -> dict[str, str]:
    """A liveliness key read back as rmw_zenoh's Entity::make(keyexpr) reads it."""
    parts = key.split("/")
    assert len(parts) in (9, 13) and all(parts), key
    names = ["admin", "domain", "zid", "nid", "id", "entity", "enclave", "ns", "node"]
    names += ["topic", "type", "hash", "qos"]
    d = dict(zip(names, parts, strict=False))
    assert d["admin"] == "@ros2_lv" and d["entity"] in ("NN", "MP")
    for k in ("enclave", "ns", "node", "topic", "type", "hash"):
        if k in d:
            d[k] = d[k].replace("%", "/")
    if "qos" in d:  # keyexpr_to_qos: 6 ':' parts; history 2, deadline 2, lifespan 2, liveliness 3
        q = d["qos"].split(":")
        assert len(q) == 6 and [len(x.split(",")) for x in q[2:]] == [2, 2, 2, 3], d["qos"]
        assert all(x == "" for part in q for x in part.split(",")), "not the default profile"
    return d


def test_graph_tokens_read_back_as_rmw_zenoh_reads_them():
    topics = ["/hybridd/w/head/pose", "/hybridd/w/left_hand/pose"]
    node, *pubs = graph_tokens(3, "abcdef0123", "hybridd", topics)
    n = _parse_graph_token(node)
    assert [n[k] for k in ("domain", "zid", "nid", "id", "entity")] == [
        "3",
        "abcdef0123",
        "0",
        "0",
        "NN",
    ]
    assert (n["enclave"], n["ns"], n["node"]) == ("/", "/", "hybridd")
    for i, (key, topic) in enumerate(zip(pubs, topics, strict=True), start=1):
        d = _parse_graph_token(key)
        assert (d["entity"], d["nid"], d["id"], d["node"]) == ("MP", "0", str(i), "hybridd")
        assert (d["topic"], d["type"], d["hash"]) == (topic, DDS_TYPE_NAME, TYPE_HASH)
        assert str(zenoh.KeyExpr(key)) == key
    assert str(zenoh.KeyExpr(node)) == node


@pytest.mark.parametrize(
    ("token", "ok"),
    [("worker1", True), ("left_hand", True), ("_x", True), ("1st", False), ("a-b", False),
     ("a.b", False), ("a__b", False), ("", False)],
)  # fmt: skip
def test_name_tokens(token, ok):
    assert (name_token_problem(token) is None) == ok


# ---------------------------------------------------------------- configuration


def example_cfg(**ros2: object) -> dict:
    doc = tomllib.loads(EXAMPLE.read_text())
    doc["output"]["ros2"] |= ros2
    return doc


def test_the_example_documents_every_ros2_key_with_its_default():
    doc = tomllib.loads(EXAMPLE.read_text())
    assert doc["output"]["ros2"] == Ros2().model_dump()


def test_ros2_names_that_are_not_ros_tokens_are_problems_naming_the_key():
    doc = example_cfg(enabled=True)
    doc["object"][0]["name"] = "worker-1"
    doc["object"][0]["component"][1]["name"] = "2nd_hand"
    cfg = HybriddConfig.model_validate(doc)
    problems = check(cfg, EXAMPLE.parent, ports_must_exist=False)
    keys = {p.key for p in problems if "output.ros2" in p.message}
    assert keys == {"object[0].name", "object[0].component[1].name"}, problems
    # the same names are fine while the ROS 2 output is off
    doc["output"]["ros2"]["enabled"] = False
    problems = check(HybriddConfig.model_validate(doc), EXAMPLE.parent, ports_must_exist=False)
    assert not [p for p in problems if "ros2" in p.message]


@pytest.mark.parametrize(
    ("key", "value"),
    [("style", "dds"), ("domain_id", 233), ("topic_prefix", "/abs"), ("topic_prefix", "a-b"),
     ("frame_id", ""), ("enable", True)],
)  # fmt: skip
def test_bad_ros2_values_are_refused(key, value):
    with pytest.raises(ValueError):
        HybriddConfig.model_validate(example_cfg(**{key: value}))


# ---------------------------------------------------------------- the daemon-side publisher


class _RecordingOutput:
    """Stands in for ZenohOutput where only the calls matter (no session)."""

    def __init__(self, ros2: Ros2 | None) -> None:
        self.ros2 = ros2
        self.poses: list[tuple[str, str, bytes]] = []
        self.ros2_puts: list[tuple[str, str, bytes, int]] = []
        self.tf_puts: list[bytes] = []

    def put_pose(self, obj: str, comp: str, payload: bytes) -> None:
        self.poses.append((obj, comp, payload))

    def put_ros2(self, obj: str, comp: str, cdr: bytes, seq: int) -> None:
        self.ros2_puts.append((obj, comp, cdr, seq))

    def put_tf(self, cdr: bytes) -> None:
        self.tf_puts.append(cdr)


def _publisher(output: object, comps=(("worker1", "left_hand"),)) -> PosePublisher:
    return PosePublisher(
        None,  # type: ignore[arg-type]  # publish_one does not touch the pipeline
        output,  # type: ignore[arg-type]
        {c: ComponentState() for c in comps},
        "shopfloor",
        "json",
        UtcClock.fixed(UTC_OFFSET_NS),
    )


def test_pose_publisher_puts_a_pose_stamped_per_pose_in_ros_order():
    out = _RecordingOutput(Ros2(enabled=True, frame_id="plant"))
    pub = _publisher(out)
    rng = np.random.default_rng(3)
    estimates = [estimate(rng) for _ in range(3)]
    for p in estimates:
        pub.publish_one(p)
    assert len(out.poses) == 3 and [s for *_, s in out.ros2_puts] == [1, 2, 3]
    obj, comp, cdr, _ = out.ros2_puts[-1]
    assert (obj, comp) == ("worker1", "left_hand")
    m = TS.deserialize_cdr(cdr, TYPE_NAME)
    p = estimates[-1]
    t_utc = p.t_ns + UTC_OFFSET_NS
    assert (m.header.stamp.sec, m.header.stamp.nanosec) == divmod(t_utc, 10**9)
    assert m.header.frame_id == "plant"
    pos = m.pose.position
    assert [pos.x, pos.y, pos.z] == p.p_world_m.tolist()
    q = m.pose.orientation
    w, x, y, z = quat_wxyz_from_matrix(p.R_world)
    assert [q.x, q.y, q.z, q.w] == [x, y, z, w]
    # the same rotation: scipy takes x y z w as ROS does
    R = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    assert np.allclose(R, p.R_world, atol=1e-12)


def test_pose_publisher_puts_no_pose_stamped_when_off():
    out = _RecordingOutput(None)
    pub = _publisher(out)
    pub.publish_one(estimate(np.random.default_rng(4)))
    assert len(out.poses) == 1 and out.ros2_puts == []


# ---------------------------------------------------------------- over a real Zenoh session


def _wait_matched(pub: zenoh.Publisher, timeout_s: float) -> None:
    """Block until the publisher has a matching subscriber (event-driven), or fail."""
    matched = threading.Event()
    listener = pub.declare_matching_listener(lambda s: matched.set() if s.matching else None)
    try:
        if not pub.matching_status.matching and not matched.wait(timeout_s):
            raise AssertionError(f"no subscriber matched {pub.key_expr} within {timeout_s} s")
    finally:
        listener.undeclare()


ZIDS: list[str] = []  # the daemon sessions' of `_publish_over_zenoh`, the latest last


def _publish_over_zenoh(
    style: str, sub_key: str, tf: bool = False
) -> tuple[zenoh.Sample, PoseEstimate, list[str]]:
    """A ZenohOutput with the ROS 2 output on (the daemon's), one pose through the
    daemon's PosePublisher, received by a subscriber in another session; also the
    rmw_zenoh graph tokens that session sees."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    ros2 = Ros2(
        enabled=True, style=style, domain_id=5, topic_prefix="hybridd", frame_id="world", tf=tf
    )  # type: ignore[arg-type]
    conf = zenoh_config(Zenoh(listen=[endpoint], scouting=False), ROOT)
    comps = [("worker1", "head"), ("worker1", "left_hand")]
    output = ZenohOutput(Keys("hybridd", "shopfloor"), comps, "json", True, conf, ros2=ros2)
    p = estimate(np.random.default_rng(5))
    received: queue.Queue[zenoh.Sample] = queue.Queue()
    tokens: list[str] = []

    async def main() -> None:
        await output.open()
        session = None
        try:
            assert output._d is not None
            ZIDS.append(str(output._d.session.info.zid()))
            session = loopback_session(endpoint)
            session.declare_subscriber(sub_key, received.put)
            assert output._d is not None
            pub, _ = output._d.tf if tf else output._d.ros2[("worker1", "left_hand")]  # type: ignore[misc]
            await asyncio.to_thread(_wait_matched, pub, 10.0)
            _publisher(output, comps).publish_one(p)
            assert output.stats.ros2_published == 1 and output.stats.published == 1
            # wait for the sample in a thread, so Zenoh's callback thread is never blocked
            sample = await asyncio.to_thread(received.get, True, 10.0)
            received.put(sample)
            # the graph tokens, as a ROS 2 node's graph cache queries them at start
            replies = session.liveliness().get("@ros2_lv/5/**", timeout=5.0)
            for reply in await asyncio.to_thread(list, replies):
                tokens.append(str(reply.ok.key_expr))
        finally:
            if session is not None:
                session.close()
            assert await output.close(2.0)

    asyncio.run(main())
    return received.get_nowait(), p, sorted(tokens)


def test_rmw_zenoh_style_over_zenoh_key_payload_and_attachment():
    t_before = time.time_ns()
    sample, p, tokens = _publish_over_zenoh("rmw_zenoh", "5/**")
    t_after = time.time_ns()
    assert str(sample.key_expr) == (
        f"5/hybridd/worker1/left_hand/pose/geometry_msgs::msg::dds_::PoseStamped_/{TYPE_HASH}"
    )
    m = TS.deserialize_cdr(sample.payload.to_bytes(), TYPE_NAME)
    assert m.header.frame_id == "world"
    assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == p.t_ns + UTC_OFFSET_NS
    assert [m.pose.position.x, m.pose.position.y, m.pose.position.z] == p.p_world_m.tolist()
    q = m.pose.orientation
    assert math.isclose(q.x**2 + q.y**2 + q.z**2 + q.w**2, 1.0, rel_tol=1e-12)
    assert sample.attachment is not None
    att = sample.attachment.to_bytes()
    assert len(att) == 33
    seq, ts, gid = zext.z_deserialize(tuple[zext.Int64, zext.Int64, bytes], sample.attachment)
    assert seq == 1 and t_before <= ts <= t_after and len(gid) == 16
    # the ROS 2 graph: one node, a publisher per component topic
    parsed = [_parse_graph_token(k) for k in tokens]
    assert [d["entity"] for d in parsed].count("NN") == 1
    assert sorted(d["topic"] for d in parsed if d["entity"] == "MP") == [
        "/hybridd/worker1/head/pose",
        "/hybridd/worker1/left_hand/pose",
    ]


def test_bridge_style_over_zenoh_plain_cdr_on_the_topic_without_attachment():
    sample, p, tokens = _publish_over_zenoh("bridge", "hybridd/*/*/pose")
    assert str(sample.key_expr) == "hybridd/worker1/left_hand/pose"
    m = TS.deserialize_cdr(sample.payload.to_bytes(), TYPE_NAME)
    assert [m.pose.position.x, m.pose.position.y, m.pose.position.z] == p.p_world_m.tolist()
    assert sample.attachment is None
    assert tokens == []  # the bridge speaks for the ROS 2 graph


def test_hybridd_echo_skips_a_bridge_style_sample_under_its_prefix():
    from hybridd.cli.echo import line_of

    cdr = pose_stamped_cdr(1, 2, "world", (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0))
    assert line_of("hybridd/worker1/head/pose", cdr) is None


# ---------------------------------------------------------------- /tf


def rosbags_tf_cdr(sec, nanosec, frame_id, child, pos, quat_xyzw) -> bytes:
    """The reference: rosbags' CDR of a TFMessage holding the one transform."""
    M = TS.types
    tf = M["geometry_msgs/msg/TransformStamped"](
        header=M["std_msgs/msg/Header"](
            stamp=M["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame_id
        ),
        child_frame_id=child,
        transform=M["geometry_msgs/msg/Transform"](
            translation=M["geometry_msgs/msg/Vector3"](x=pos[0], y=pos[1], z=pos[2]),
            rotation=M["geometry_msgs/msg/Quaternion"](
                x=quat_xyzw[0], y=quat_xyzw[1], z=quat_xyzw[2], w=quat_xyzw[3]
            ),
        ),
    )
    msg = M[TF_TYPE_NAME](transforms=[tf])
    return bytes(TS.serialize_cdr(msg, TF_TYPE_NAME, little_endian=True))


@pytest.mark.parametrize("store", [Stores.ROS2_HUMBLE, Stores.ROS2_JAZZY, Stores.LATEST])
def test_tf_type_hash_is_rosbags_rihs01(store):
    assert get_typestore(store).hash_rihs01(TF_TYPE_NAME) == TF_TYPE_HASH
    pkg, kind, name = TF_TYPE_NAME.split("/")
    assert f"{pkg}::{kind}::dds_::{name}_" == TF_DDS_TYPE_NAME


@settings(max_examples=300, deadline=None)
@given(
    sec=st.integers(-(2**31), 2**31 - 1),
    nanosec=st.integers(0, 10**9 - 1),
    frame_id=st.text(st.characters(min_codepoint=1, max_codepoint=0x2FFF), max_size=20),
    child=st.text(st.characters(min_codepoint=1, max_codepoint=0x2FFF), max_size=40),
    pos=st.tuples(finite, finite, finite),
    quat=st.tuples(finite, finite, finite, finite),
)
def test_tf_cdr_is_rosbags_byte_for_byte_property(sec, nanosec, frame_id, child, pos, quat):
    assert tf_message_cdr(sec, nanosec, frame_id, child, pos, quat) == rosbags_tf_cdr(
        sec, nanosec, frame_id, child, pos, quat
    )


def test_tf_keys_and_graph_token():
    assert Ros2Keys("rmw_zenoh", 4, "hybridd").tf_key == f"4/tf/{TF_DDS_TYPE_NAME}/{TF_TYPE_HASH}"
    assert Ros2Keys("bridge", 4, "hybridd").tf_key == "tf"
    topics = ["/hybridd/w/head/pose"]
    assert len(graph_tokens(3, "abc", "hybridd", topics)) == 2  # node, one publisher
    *_, tf = graph_tokens(3, "abc", "hybridd", topics, tf=True)
    d = _parse_graph_token(tf)
    assert (d["entity"], d["id"], d["topic"]) == ("MP", "2", "/tf")
    assert (d["type"], d["hash"]) == (TF_DDS_TYPE_NAME, TF_TYPE_HASH)


def test_pose_publisher_puts_each_pose_on_tf_too_when_asked():
    out = _RecordingOutput(Ros2(enabled=True, frame_id="plant", tf=True))
    comps = (("worker1", "left_hand"), ("worker1", "head"))
    pub = _publisher(out, comps)
    rng = np.random.default_rng(6)
    estimates = [estimate(rng, comp=c) for c in ("left_hand", "head", "left_hand")]
    for p in estimates:
        pub.publish_one(p)
    assert len(out.tf_puts) == 3
    for p, cdr, (*_, pose_cdr, _) in zip(estimates, out.tf_puts, out.ros2_puts, strict=True):
        (t,) = TS.deserialize_cdr(cdr, TF_TYPE_NAME).transforms
        pose = TS.deserialize_cdr(pose_cdr, TYPE_NAME)
        assert t.header == pose.header and t.header.frame_id == "plant"
        assert t.child_frame_id == f"worker1/{p.component}"
        tr, q = t.transform.translation, t.transform.rotation
        assert [tr.x, tr.y, tr.z] == p.p_world_m.tolist()
        o = pose.pose.orientation
        assert [q.x, q.y, q.z, q.w] == [o.x, o.y, o.z, o.w]
    off = _RecordingOutput(Ros2(enabled=True))
    _publisher(off).publish_one(estimates[0])
    assert off.tf_puts == [] and len(off.ros2_puts) == 1


def test_tf_over_zenoh_in_the_rmw_zenoh_style():
    sample, p, tokens = _publish_over_zenoh("rmw_zenoh", "5/tf/**", tf=True)
    assert str(sample.key_expr) == f"5/tf/{TF_DDS_TYPE_NAME}/{TF_TYPE_HASH}"
    (t,) = TS.deserialize_cdr(sample.payload.to_bytes(), TF_TYPE_NAME).transforms
    assert t.child_frame_id == "worker1/left_hand" and t.header.frame_id == "world"
    assert t.header.stamp.sec * 10**9 + t.header.stamp.nanosec == p.t_ns + UTC_OFFSET_NS
    seq, _, gid = zext.z_deserialize(tuple[zext.Int64, zext.Int64, bytes], sample.attachment)
    assert seq == 1 and len(gid) == 16
    assert "/tf" in [d["topic"] for d in map(_parse_graph_token, tokens) if d["entity"] == "MP"]
    # exactly the node's and its publishers' tokens, numbered as `graph_tokens` numbers them
    topics = ["/hybridd/worker1/head/pose", "/hybridd/worker1/left_hand/pose"]
    assert tokens == sorted(graph_tokens(5, ZIDS[-1], "hybridd", topics, tf=True))
