"""The camera as a tracked component: the rigid mount's maths, the pose history, pose_at answers.

The mount is checked against its definition (pose composition), against
finite differences (velocity, the covariance Jacobians) and against a
Monte-Carlo of the fixture's and the calibration's errors (covariance).
The tracker hook on an emulated session (virtual time, the real decoders):
every head pose is followed by the camera's, the same bits on a second run.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import zenoh
from scipy.spatial.transform import Rotation

from hybridd.camera import calfile
from hybridd.camera.pinhole import Pinhole
from hybridd.camera.synthetic import default_T_fixture_camera
from hybridd.config.camera import CameraFileError, load_camera_mount
from hybridd.config.emulated import write_camera_calibration
from hybridd.config.specs import CameraSpec
from hybridd.daemon.pose_at import PoseAt, histories_for, instant_of, targets_for
from hybridd.emulator.scenario import Scenario
from hybridd.evaluation.replay import emulated_session, estimator_config_for_truth, replay
from hybridd.fusion.estimator import AccuracyLimit
from hybridd.fusion.observations import PoseEstimate
from hybridd.fusion.pose_history import OutsideHistoryError, PoseHistory
from hybridd.fusion.rigid_mount import RigidMount, mount_jacobian
from hybridd.fusion.tracker import LaserSpec, ObjectSpec, Tracker
from hybridd.geometry.interpolation import interpolate
from hybridd.geometry.metrics import pose_error
from hybridd.geometry.se3 import T_from_rotvec, se3_exp, skew
from hybridd.output.keys import Keys
from hybridd.output.payload import decode, encode_pose
from hybridd.output.utc import UtcClock

ROOT = Path(__file__).resolve().parents[1]
RECEIVER_CALIBRATION = ROOT / "config" / "calibration" / "worker1.toml"


def write_camera_file(path: Path, T_fixture_camera: np.ndarray, cov: np.ndarray | None = None):
    """A camera calibration file as `hybridd calibrate-camera` writes it, for a known mounting."""
    c = calfile.of_known_mounting(Pinhole.default(), T_fixture_camera, cov)
    calfile.write(path, c)
    return path


def _random_cov(rng: np.random.Generator, rot_rad: float, pos_m: float) -> np.ndarray:
    A = rng.normal(size=(6, 6)) * np.r_[[rot_rad] * 3, [pos_m] * 3][:, None]
    return A @ A.T / 6


def _pose(rng: np.random.Generator, t_ns: int = 1_000_000_000, **kw) -> PoseEstimate:
    d = {
        "object": "w",
        "component": "head",
        "t_ns": t_ns,
        "R_world": Rotation.random(random_state=rng.integers(1 << 30)).as_matrix(),
        "p_world_m": rng.normal(size=3),
        "v_world_m_s": rng.normal(size=3) * 0.5,
        "w_world_rad_s": rng.normal(size=3),
        "cov": _random_cov(rng, 0.01, 0.002),
        "source": "bridged",
        "bridged_ms": 12.5,
        "accuracy_ok": True,
    }
    d.update(kw)
    return PoseEstimate(**d)


def _mount(rng: np.random.Generator, cov: np.ndarray | None = None, **kw) -> RigidMount:
    T = T_from_rotvec(rng.normal(size=3) * 0.1, rng.normal(size=3))
    return RigidMount("cam", "head", T, np.zeros((6, 6)) if cov is None else cov, **kw)


# ---------------------------------------------------------------- the mount's maths


def test_the_camera_pose_is_the_fixture_pose_composed_with_the_mount():
    rng = np.random.default_rng(1)
    head, m = _pose(rng), _mount(rng)
    cam = m.apply(head)
    assert np.allclose(cam.T_world(), head.T_world() @ m.T_parent_child, atol=1e-12)
    assert (cam.object, cam.component, cam.t_ns) == ("w", "cam", head.t_ns)
    assert (cam.source, cam.bridged_ms) == (head.source, head.bridged_ms)
    assert np.array_equal(cam.w_world_rad_s, head.w_world_rad_s)
    # the input is left alone
    assert head.component == "head" and head.cov.shape == (6, 6)


def test_the_camera_velocity_is_the_derivative_of_its_position():
    rng = np.random.default_rng(2)
    head, m = _pose(rng), _mount(rng)
    X = m.T_parent_child

    def p_camera(t_s: float) -> np.ndarray:
        R = Rotation.from_rotvec(head.w_world_rad_s * t_s).as_matrix() @ head.R_world
        return head.p_world_m + head.v_world_m_s * t_s + R @ X[:3, 3]

    h = 1e-6
    v_numeric = (p_camera(h) - p_camera(-h)) / (2 * h)
    assert np.allclose(m.apply(head).v_world_m_s, v_numeric, atol=1e-8)


def _camera_error(head: PoseEstimate, X: np.ndarray, e_head: np.ndarray, xi: np.ndarray):
    """The camera's [rot, pos] error (COV_LAYOUT) for head errors e_head (N, 6), mount xi (N, 6)."""
    R_head = Rotation.from_rotvec(e_head[:, :3]) * Rotation.from_matrix(head.R_world)
    p_head = head.p_world_m + e_head[:, 3:]
    X_true = X @ se3_exp(xi)
    R_cam = R_head * Rotation.from_matrix(X_true[:, :3, :3])
    p_cam = p_head + R_head.apply(X_true[:, :3, 3])
    R_est = Rotation.from_matrix(head.R_world @ X[:3, :3])
    p_est = head.p_world_m + head.R_world @ X[:3, 3]
    return np.hstack([(R_cam * R_est.inv()).as_rotvec(), p_cam - p_est])


def test_the_covariance_jacobians_match_finite_differences():
    rng = np.random.default_rng(3)
    head, m = _pose(rng), _mount(rng)
    X = m.T_parent_child
    h = 1e-7
    E = np.eye(6) * h
    Z = np.zeros((6, 6))
    J_head = (_camera_error(head, X, E, Z) - _camera_error(head, X, -E, Z)).T / (2 * h)
    J_mount = (_camera_error(head, X, Z, E) - _camera_error(head, X, Z, -E)).T / (2 * h)
    lever = head.R_world @ X[:3, 3]
    assert np.allclose(J_head, mount_jacobian(lever), atol=1e-6)
    assert np.allclose(J_head[3:, :3], -skew(lever), atol=1e-6)
    R_cam = head.R_world @ X[:3, :3]
    assert np.allclose(J_mount[:3, :3], R_cam, atol=1e-6)
    assert np.allclose(J_mount[3:, 3:], R_cam, atol=1e-6)
    assert np.allclose(J_mount[:3, 3:], 0, atol=1e-6) and np.allclose(J_mount[3:, :3], 0, atol=1e-6)


def test_the_covariance_matches_a_monte_carlo_of_fixture_and_calibration_errors():
    rng = np.random.default_rng(4)
    cov_mount = _random_cov(rng, 0.004, 0.001)
    head = _pose(rng, cov=_random_cov(rng, 0.01, 0.002))
    m = _mount(rng, cov_mount)
    n = 200_000
    e_head = rng.multivariate_normal(np.zeros(6), head.cov, size=n)
    xi = rng.multivariate_normal(np.zeros(6), cov_mount, size=n)
    err = _camera_error(head, m.T_parent_child, e_head, xi)
    cov_mc = np.cov(err.T)
    cov = m.apply(head).cov
    scale = np.sqrt(np.outer(np.diag(cov), np.diag(cov)))
    assert np.abs(cov_mc - cov).max() / scale.max() < 0.02
    assert np.all(np.abs(cov_mc - cov) <= 0.03 * scale)
    # without the calibration's term the prediction would be short of the sampled spread
    cov_no_cal = RigidMount("cam", "head", m.T_parent_child).apply(head).cov
    assert np.trace(cov_mc) > 1.05 * np.trace(cov_no_cal)


def test_the_accuracy_flag_uses_the_cameras_own_limits():
    rng = np.random.default_rng(5)
    head = _pose(rng, cov=np.diag([1e-6] * 3 + [4e-6] * 3), accuracy_ok=False)
    X = T_from_rotvec([0, 0, 0], [0.0, 0.0, 0.0])
    loose = RigidMount("cam", "head", X, limit=AccuracyLimit(0.01, np.radians(1.0)))
    tight = RigidMount("cam", "head", X, limit=AccuracyLimit(0.003, np.radians(1.0)))
    assert loose.apply(head).accuracy_ok  # sqrt(3 * 4e-6) = 3.5 mm <= 10 mm
    assert not tight.apply(head).accuracy_ok


def test_a_mount_refuses_what_is_not_a_transform_or_a_covariance():
    with pytest.raises(ValueError, match="4x4"):
        RigidMount("cam", "head", np.eye(3))
    with pytest.raises(ValueError, match="6x6"):
        RigidMount("cam", "head", np.eye(4), np.eye(5))


# ---------------------------------------------------------------- the tracker hook


def _tracker_with_camera(header: dict, X: np.ndarray) -> Tracker:
    laser = LaserSpec("laser", np.array(header["T_world_beacon"]), header["laser"]["latency_ns"])
    obj = ObjectSpec(
        name="worker",
        magnetic_port="magnetic",
        addresses=tuple(int(a) for a in header["receivers"]),
        estimator=estimator_config_for_truth(header),
        pt_ids=tuple(header["pt_ids"]),
        slot_ns=int(header["magnetic"]["slot_ns"]),
        latency_ns=int(header["magnetic"]["measure_to_slot_end_ns"]),
        mounts=(RigidMount("camera", "head", X, np.eye(6) * 1e-8),),
    )
    return Tracker([laser], [obj])


def test_every_head_pose_is_followed_by_the_cameras_the_same_on_a_replay():
    session = emulated_session(seconds=3.0, seed=2)
    X = default_T_fixture_camera()
    poses = replay(session, _tracker_with_camera(session.header, X))
    heads = [i for i, p in enumerate(poses) if p.component == "head"]
    cams = [i for i, p in enumerate(poses) if p.component == "camera"]
    assert len(heads) > 150 and len(cams) == len(heads)
    assert [i + 1 for i in heads] == cams  # right after its fixture pose
    for i in heads:
        head, cam = poses[i], poses[i + 1]
        assert cam.t_ns == head.t_ns and cam.source == head.source
        assert np.allclose(cam.T_world(), head.T_world() @ X, atol=1e-12)
    again = replay(session, _tracker_with_camera(session.header, X))
    assert len(again) == len(poses)
    assert all(
        np.array_equal(a.cov, b.cov) and np.array_equal(a.p_world_m, b.p_world_m)
        for a, b in zip(poses, again, strict=True)
    )


# ---------------------------------------------------------------- the pose history


def _walk(seconds: float = 3.0, period_ms: float = 10.0) -> tuple[Scenario, list[PoseEstimate]]:
    sc = Scenario("default", seconds=seconds + 1, seed=1)
    t_s = np.arange(0.0, seconds, period_ms / 1e3)
    T = sc.body(t_s)["fixture"]
    still = {"v_world_m_s": np.zeros(3), "w_world_rad_s": np.zeros(3), "cov": np.eye(6) * 1e-6}
    poses = [
        PoseEstimate(
            object="w",
            component="head",
            t_ns=round(float(t) * 1e9),
            R_world=Ti[:3, :3],
            p_world_m=Ti[:3, 3],
            **still,
            source="laser",
            bridged_ms=0.0,
            accuracy_ok=True,
        )
        for t, Ti in zip(t_s, T, strict=True)
    ]
    return sc, poses


def test_the_history_interpolates_the_walk_between_its_poses():
    sc, poses = _walk()
    h = PoseHistory(10_000_000_000)
    for p in poses:
        h.add(p)
    rng = np.random.default_rng(6)
    t_s = np.sort(rng.uniform(0.1, 2.9, size=40))
    got = np.array([h.at(round(float(t) * 1e9), 50_000_000).T_world() for t in t_s])
    rot, trans = pose_error(got, sc.body(t_s)["fixture"])
    # the same bound as the offline camera poses (10 ms samples of a walking head)
    assert rot.max() < 0.02 and trans.max() < 0.3
    # a kept instant gives the kept pose itself; between two it is the interpolation's blend
    assert h.at(poses[7].t_ns, 50_000_000) is poses[7]
    t_mid = (poses[7].t_ns + poses[8].t_ns) // 2
    f = (t_mid - poses[7].t_ns) / (poses[8].t_ns - poses[7].t_ns)
    want = interpolate(poses[7].T_world(), poses[8].T_world(), f)
    assert np.allclose(h.at(t_mid, 50_000_000).T_world(), want, atol=1e-12)


def test_the_history_refuses_instants_outside_it_or_in_a_gap():
    _, poses = _walk(seconds=1.0)
    h = PoseHistory(10_000_000_000)
    for p in poses[:40] + poses[60:]:  # 200 ms without the fixture
        h.add(p)
    with pytest.raises(OutsideHistoryError, match="outside the pose history"):
        h.at(poses[0].t_ns - 1, 50_000_000)
    with pytest.raises(OutsideHistoryError, match="outside the pose history"):
        h.at(poses[-1].t_ns + 1, 50_000_000)
    with pytest.raises(OutsideHistoryError, match=r"tracking gap of 210\.0 ms"):
        h.at(poses[50].t_ns, 50_000_000)
    assert h.at(poses[50].t_ns, 250_000_000).t_ns == poses[50].t_ns
    with pytest.raises(OutsideHistoryError, match="empty"):
        PoseHistory(1).at(0, 1)


def test_the_history_is_bounded_sorted_and_keeps_the_latest_of_an_instant():
    _, poses = _walk(seconds=5.0)
    h = PoseHistory(2_000_000_000)
    for p in poses:
        h.add(p)
    assert h.last_ns == poses[-1].t_ns
    assert h.first_ns == h.last_ns - 2_000_000_000 and len(h) == 201
    late, again = poses[-5], poses[-3]
    h2 = PoseHistory(2_000_000_000)
    for p in poses[-10:]:
        if p is not late:
            h2.add(p)
    h2.add(late)  # arrives after its successors: sorted in
    assert h2.at(late.t_ns, 1) is late and len(h2) == 10
    newer = dataclasses.replace(again, source="stale")
    h2.add(newer)  # the same instant again: replaces
    assert h2.at(again.t_ns, 1) is newer and len(h2) == 10
    h2.add(poses[0])  # older than the span: ignored
    assert h2.first_ns == poses[-10].t_ns


def test_a_blend_takes_the_worse_source_and_blends_the_rest_linearly():
    rng = np.random.default_rng(7)
    p0 = _pose(rng, t_ns=1_000, source="laser", bridged_ms=0.0)
    p1 = _pose(rng, t_ns=3_000, source="bridged", bridged_ms=8.0, accuracy_ok=False)
    h = PoseHistory(10_000)
    h.add(p0)
    h.add(p1)
    b = h.at(1_500, 10_000)
    assert b.source == "bridged" and b.bridged_ms == pytest.approx(2.0) and not b.accuracy_ok
    assert np.allclose(b.v_world_m_s, 0.75 * p0.v_world_m_s + 0.25 * p1.v_world_m_s)
    assert np.allclose(b.cov, 0.75 * p0.cov + 0.25 * p1.cov)
    never = _pose(rng, t_ns=5_000, source="magnetic-only", bridged_ms=float("inf"))
    h.add(never)
    assert h.at(4_000, 10_000).bridged_ms == float("inf")


# ---------------------------------------------------------------- pose_at answers


@pytest.fixture
def service():
    rng = np.random.default_rng(8)
    X = default_T_fixture_camera()
    mount = RigidMount("cam", "head", X, np.eye(6) * 1e-8, AccuracyLimit())
    cameras = [CameraSpec("w", mount, 10_000_000_000, 50_000_000)]
    histories = histories_for(cameras)
    t0 = 5_000_000_000
    for k in range(20):
        histories[("w", "head")].add(_pose(rng, t_ns=t0 + k * 10_000_000))
    keys = Keys("hybridd", "site")
    utc = UtcClock.fixed(1_700_000_000_000_000_000)
    return PoseAt(keys, targets_for(cameras), histories, "json", utc), mount, histories


def _matcher(query_key: str):
    return zenoh.KeyExpr(query_key).intersects


def test_pose_at_answers_the_interpolated_camera_pose(service):
    pose_at, mount, histories = service
    key = "hybridd/site/w/cam/pose_at"
    t = 5_000_000_000 + 45_000_000
    (reply,) = pose_at.answer(_matcher(key), {"t_ns": str(t)})
    assert reply.ok and reply.key == key
    m = decode(reply.payload, key)
    want = mount.apply(histories[("w", "head")].at(t, 50_000_000))
    assert (m.component, m.t_mono_ns, m.seq) == ("cam", t, 0)
    assert m.t_utc_ns == t + 1_700_000_000_000_000_000
    assert np.allclose(m.pos_m, want.p_world_m, atol=1e-15)
    assert np.allclose(m.cov, want.cov.ravel(), atol=1e-18)
    # the same instant in UTC; a wildcard key matches the camera too
    (utc,) = pose_at.answer(_matcher("hybridd/site/w/*/pose_at"), {"utc_ns": str(m.t_utc_ns)})
    assert utc.ok and utc.payload == reply.payload
    assert pose_at.stats[("w", "cam")].answered == 2


def test_pose_at_in_binary_names_the_camera_from_its_key(service):
    pose_at, _, _ = service
    pose_at.encoding = "binary"
    key = "hybridd/site/w/cam/pose_at"
    (reply,) = pose_at.answer(_matcher(key), {"t_ns": "5000000000"})
    m = decode(reply.payload, key)
    assert (m.site, m.object, m.component) == ("site", "w", "cam")


@pytest.mark.parametrize(
    ("params", "words"),
    [
        ({"t_ns": "1"}, "outside the pose history"),
        ({"t_ns": "soon"}, "not an integer"),
        ({}, "exactly one of"),
        ({"t_ns": "1", "utc_ns": "2"}, "exactly one of"),
    ],
)
def test_pose_at_refuses_with_an_error_reply_saying_why(service, params, words):
    pose_at, _, _ = service
    key = "hybridd/site/w/cam/pose_at"
    (reply,) = pose_at.answer(_matcher(key), params)
    doc = json.loads(reply.payload)
    assert not reply.ok and words in doc["error"] and doc["key"] == key
    if params == {"t_ns": "1"}:  # an instant: the error says what the history holds
        assert doc["history_ns"] == [5_000_000_000, 5_190_000_000]
    assert pose_at.stats[("w", "cam")].refused == 1


def test_pose_at_on_a_key_that_names_no_camera(service):
    pose_at, _, _ = service
    (reply,) = pose_at.answer(_matcher("hybridd/site/w/head/pose_at"), {"t_ns": "5000000000"})
    error = json.loads(reply.payload)["error"]
    assert not reply.ok and "names nothing that answers pose_at (these do: w/cam)" in error


def test_every_component_answers_its_own_pose_at_when_its_poses_are_kept():
    """`[output] pose_at_history_s`: a hand's pose at any instant of its last seconds, the
    published pose itself at a published instant; the camera keeps its own answer."""
    rng = np.random.default_rng(9)
    mount = RigidMount("cam", "head", default_T_fixture_camera(), np.eye(6) * 1e-8)
    cameras = [CameraSpec("w", mount, 10_000_000_000, 50_000_000)]
    comps = [("w", "head"), ("w", "left_hand"), ("w", "cam")]  # a camera named as one
    targets = targets_for(cameras, comps, 40_000_000)
    assert [(t.name, t.parent, t.mount is None) for t in targets] == [
        ("cam", "head", False),
        ("head", "head", True),
        ("left_hand", "left_hand", True),
    ]
    histories = histories_for(cameras, comps, 2_000_000_000)
    assert histories[("w", "head")].span_ns == 10_000_000_000  # the camera's, the longer
    assert histories[("w", "left_hand")].span_ns == 2_000_000_000
    t0 = 5_000_000_000
    hands = [_pose(rng, t_ns=t0 + k * 30_000_000, component="left_hand") for k in range(10)]
    hands.append(_pose(rng, t_ns=t0 + 400_000_000, component="left_hand"))  # a 130 ms gap
    for p in hands:
        histories[("w", "left_hand")].add(p)
    pose_at = PoseAt(Keys("hybridd", "site"), targets, histories, "json", UtcClock.fixed(7))
    key = "hybridd/site/w/left_hand/pose_at"
    (at,) = pose_at.answer(_matcher(key), {"t_ns": str(hands[3].t_ns)})
    assert at.ok and at.payload == encode_pose(hands[3], "site", 0, 7, "json")
    mid = t0 + 3 * 30_000_000 + 10_000_000
    (between,) = pose_at.answer(_matcher(key), {"t_ns": str(mid)})
    m = decode(between.payload, key)
    f = 10 / 30  # of the way from the fourth pose to the fifth
    want_p = (1 - f) * hands[3].p_world_m + f * hands[4].p_world_m
    assert m.component == "left_hand" and np.allclose(m.pos_m, want_p, atol=1e-12)
    (gap,) = pose_at.answer(_matcher(key), {"t_ns": str(t0 + 350_000_000)})
    assert not gap.ok and "gap" in json.loads(gap.payload)["error"]
    assert pose_at.stats[("w", "left_hand")].answered == 2
    assert pose_at.stats[("w", "left_hand")].refused == 1
    # a wildcard on the object: the camera, the head and the hand each answer (or say why)
    replies = pose_at.answer(_matcher("hybridd/site/w/*/pose_at"), {"t_ns": str(mid)})
    assert sorted(r.key.split("/")[3] for r in replies) == ["cam", "head", "left_hand"]


def test_the_instant_parameter():
    assert instant_of({"t_ns": " 12 "}, 100) == 12
    assert instant_of({"utc_ns": "112"}, 100) == 12


# ---------------------------------------------------------------- reading the calibration file


def test_the_mount_reads_back_from_the_calibration_tools_file(tmp_path):
    X = default_T_fixture_camera()
    cov = np.diag([1e-6, 2e-6, 3e-6, 1e-8, 2e-8, 3e-8])
    m = load_camera_mount(write_camera_file(tmp_path / "camera.toml", X, cov))
    assert np.allclose(m.T_fixture_camera, X, atol=1e-12)
    assert np.array_equal(m.cov, cov)
    # the emulated camera's file (the mounting only) reads back the same way, no covariance
    e = load_camera_mount(write_camera_calibration(tmp_path / "emulated.toml"))
    assert np.allclose(e.T_fixture_camera, X, atol=1e-12) and not e.cov.any()


@pytest.mark.parametrize(
    ("text", "words"),
    [
        (None, "not a camera calibration: no [camera] table (this is a receiver calibration"),
        ("[camera\n", "is not TOML"),
        ('[camera]\nframe = "fixture"\nchild = "refrx"\n', "camera.child must be 'camera'"),
        ('[camera]\nframe = "fixture"\nchild = "camera"\n', "missing table [camera.transform]"),
        (
            '[camera]\nframe = "fixture"\nchild = "camera"\n[camera.transform]\n'
            "translation_m = [0, 0]\nquaternion_wxyz = [1, 0, 0, 0]\n",
            "camera.transform.translation_m must be 3 finite numbers",
        ),
        (
            '[camera]\nframe = "fixture"\nchild = "camera"\n[camera.transform]\n'
            "translation_m = [0, 0, 0]\nquaternion_wxyz = [2, 0, 0, 0]\n",
            "norm 2, not 1",
        ),
        (
            '[camera]\nframe = "fixture"\nchild = "camera"\n[camera.transform]\n'
            "translation_m = [0, 0, 0]\nquaternion_wxyz = [1, 0, 0, 0]\n"
            "[camera.covariance]\nmatrix = [[1, 2]]\n",
            "camera.covariance.matrix must be 6x6",
        ),
    ],
)
def test_a_file_that_is_no_camera_calibration_names_the_key(tmp_path, text, words):
    path = tmp_path / "camera.toml"
    path.write_text(RECEIVER_CALIBRATION.read_text() if text is None else text)
    with pytest.raises(CameraFileError) as exc:
        load_camera_mount(path)
    assert str(path) in str(exc.value) and words in str(exc.value)


def test_a_missing_or_unreadable_camera_file(tmp_path):
    with pytest.raises(CameraFileError, match="does not exist"):
        load_camera_mount(tmp_path / "nope.toml")
    with pytest.raises(CameraFileError, match="cannot read camera calibration file"):
        load_camera_mount(tmp_path)  # a directory
