"""Pose payloads: both encodings round-trip, are told apart, and refuse what they are not."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from hybridd.daemon.pipeline import ComponentState
from hybridd.fusion.observations import PoseEstimate
from hybridd.output.keys import Keys, split_pose_key
from hybridd.output.payload import (
    BINARY,
    PayloadError,
    decode,
    encode,
    encode_pose,
    message_of,
    quat_wxyz_from_matrix,
)

KEY = "hybridd/shopfloor/worker1/left_hand/pose"


def estimate(rng: np.random.Generator, source: str = "bridged", bridged_ms: float = 812.5):
    A = rng.normal(size=(6, 6)) * 1e-3
    return PoseEstimate(
        object="worker1",
        component="left_hand",
        t_ns=123_456_789_012_345,
        R_world=Rotation.random(random_state=rng.integers(1 << 31)).as_matrix(),
        p_world_m=rng.normal(size=3) * 30,
        v_world_m_s=rng.normal(size=3),
        w_world_rad_s=rng.normal(size=3),
        cov=A @ A.T,
        source=source,  # type: ignore[arg-type]
        bridged_ms=bridged_ms,
        accuracy_ok=False,
    )


def test_json_round_trips_exactly():
    m = message_of(estimate(np.random.default_rng(1)), "shopfloor", 41, 1_700_000_000 * 10**9)
    payload = encode(m, "json")
    assert payload.startswith(b'{"v":1,')
    back = decode(payload, KEY)
    assert back == m
    assert back.t_utc_ns - back.t_mono_ns == 1_700_000_000 * 10**9


def test_binary_round_trips_within_float32_and_is_196_bytes():
    m = message_of(estimate(np.random.default_rng(2)), "shopfloor", 2**40, 5)
    payload = encode(m, "binary")
    assert len(payload) == BINARY.size == 196 and payload[0] == 1
    back = decode(payload, KEY)
    assert (back.site, back.object, back.component) == ("shopfloor", "worker1", "left_hand")
    assert (back.seq, back.t_mono_ns, back.t_utc_ns) == (m.seq, m.t_mono_ns, m.t_utc_ns)
    assert back.pos_m == m.pos_m and back.quat_wxyz == m.quat_wxyz  # f64
    assert (back.source, back.accuracy_ok) == ("bridged", False)
    np.testing.assert_allclose(back.vel_m_s, m.vel_m_s, rtol=1e-6)
    np.testing.assert_allclose(back.cov, m.cov, rtol=1e-6, atol=1e-12)
    cov = np.array(back.cov).reshape(6, 6)
    np.testing.assert_array_equal(cov, cov.T)
    assert back.bridged_ms == pytest.approx(812.5)


@pytest.mark.parametrize("encoding", ["json", "binary"])
def test_never_seen_by_the_laser_is_null(encoding):
    m = message_of(estimate(np.random.default_rng(3), "magnetic-only", math.inf), "s", 0, 0)
    assert m.bridged_ms is None
    back = decode(encode(m, encoding), KEY)
    assert back.bridged_ms is None and back.source == "magnetic-only"


def _odd_estimates() -> list[PoseEstimate]:
    """Every source, the laser never seen, numbers not finite, each quaternion branch."""
    rng = np.random.default_rng(8)
    out = [estimate(rng, s, b) for s in ("laser", "bridged", "magnetic-only", "stale")
           for b in (0.0, 812.5, math.inf)]  # fmt: skip
    for R in (np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])):
        out.append(dataclasses.replace(out[0], R_world=R, accuracy_ok=True))
    cov = out[1].cov.copy()
    cov[2, 3], cov[4, 4] = math.nan, math.inf
    out.append(dataclasses.replace(out[1], cov=cov, p_world_m=np.array([math.nan, 1e-300, -0.0])))
    out.append(dataclasses.replace(out[2], v_world_m_s=np.array([0.0, -math.inf, 1.0])))
    return out


@pytest.mark.parametrize("encoding", ["json", "binary"])
def test_the_publishers_encoding_is_the_messages_byte_for_byte(encoding):
    for k, p in enumerate(_odd_estimates()):
        seq, off = k * 2**33 + 7, 1_700_000_000_123_456_789
        want = encode(message_of(p, "shopfloor", seq, off), encoding)
        assert encode_pose(p, "shopfloor", seq, off, encoding) == want


def test_the_latest_pose_becomes_a_message_when_asked_for():
    cs = ComponentState()
    assert cs.last is None
    p, q = _odd_estimates()[:2]
    cs.published(p, "shopfloor", 5, b"one")
    cs.published(q, "shopfloor", 5, b"two")
    assert (cs.seq, cs.last_payload) == (2, b"two")
    assert cs.last == message_of(q, "shopfloor", 1, 5)
    assert cs.last is cs.last  # built once


@pytest.mark.parametrize(
    ("payload", "words"),
    [
        (b"", "empty"),
        (b"{not json", "not JSON"),
        (b'{"v": 2}', "version 1"),
        (b'{"v": 1, "x": 3}', "not a pose"),
        (bytes([2]) + bytes(195), "version 2"),
        (bytes([1]) + bytes(10), "expected 196"),
        (bytes([1, 9]) + bytes(194), "source code 9"),
    ],
)
def test_what_is_not_a_pose_is_refused(payload, words):
    with pytest.raises(PayloadError, match=words):
        decode(payload, KEY)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_quaternion_of_a_matrix_matches_scipy(seed):
    R = Rotation.random(random_state=seed)
    q = quat_wxyz_from_matrix(R.as_matrix())
    ref = R.as_quat(canonical=False, scalar_first=True)
    ref = ref if ref[0] >= 0 else -ref
    np.testing.assert_allclose(q, ref, atol=1e-12)
    assert q[0] >= 0


def test_keys():
    k = Keys("hybridd", "shopfloor")
    assert k.pose("worker1", "head") == "hybridd/shopfloor/worker1/head/pose"
    assert k.alive("worker1", "head") == "hybridd/shopfloor/@alive/worker1/head"
    assert k.status == "hybridd/shopfloor/status" and k.state == "hybridd/shopfloor/state"
    assert split_pose_key("a/b/site/obj/comp/pose") == ("site", "obj", "comp")
    assert split_pose_key("hybridd/shopfloor/status") is None
