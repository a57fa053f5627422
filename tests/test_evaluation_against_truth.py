"""`hybridd evaluate`: truth files, poses files, errors, alignment, the command."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hybridd.cli import main
from hybridd.emulator.crew import Worker
from hybridd.emulator.scenario import Scenario
from hybridd.emulator.shopfloor import pose_events
from hybridd.evaluation.against_truth import (
    Alignment,
    errors_of,
    fit_alignment,
    group_labels,
    groups_of,
    summarise,
)
from hybridd.evaluation.poses_file import PoseFileError, read_poses_file
from hybridd.evaluation.truth_file import TruthFileError, read_truth_file
from hybridd.fusion.estimator import AccuracyLimit
from hybridd.fusion.observations import PoseEstimate
from hybridd.output.payload import encode, message_of
from hybridd.recording.capture import pose_json

T0_NS = 10**15
SECONDS = 20.0


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return Scenario("default", seconds=SECONDS, seed=2)


def write_truth(path, scenario, rate_hz=100.0, T_truth_world=None, offset_ns=0, drop=()):
    """The scenario's truth as a truth file: in another frame (`T_truth_world`), on
    another clock (its stamps `offset_ns` ahead), with bodies missing in `drop` spans."""
    t_s = np.arange(0.0, SECONDS, 1.0 / rate_hz)
    events = pose_events([Worker(1, scenario)], T0_NS, t_s)
    A = np.eye(4) if T_truth_world is None else T_truth_world
    with open(path, "w") as fh:
        fh.write(json.dumps({"type": "header", "receivers": {"2": "left_hand"}}) + "\n")
        for ev, t in zip(events, t_s, strict=True):
            ev = {"type": "pose", "t_ns": ev["t_ns"] + offset_ns, "fixture": ev["fixture"],
                  "rx2": ev["rx2"]}  # fmt: skip
            for body in ("fixture", "rx2"):
                T = np.eye(4)
                T[:3, :3] = Rotation.from_quat(ev[body][3:], scalar_first=True).as_matrix()
                T[:3, 3] = ev[body][:3]
                T = A @ T
                q = Rotation.from_matrix(T[:3, :3]).as_quat(scalar_first=True)
                ev[body] = [*T[:3, 3].tolist(), *q.tolist()]
            if any(a <= t < b for a, b in drop):
                del ev["rx2"]
            fh.write(json.dumps(ev) + "\n")


def estimates(scenario, component, body, t_s, err_rot_rad, err_pos_m, cov, source="laser",
              bridged_ms=0.0):  # fmt: skip
    """Poses of `body` with known errors: R_est = Exp(-e_rot) R_true, p_est = p_true - e_pos
    (so that the error `[Log(R_true R_est^T), p_true - p_est]` is exactly (e_rot, e_pos))."""
    T = scenario.body(t_s)[body]
    out = []
    for k, t in enumerate(t_s):
        R = Rotation.from_rotvec(-err_rot_rad[k]).as_matrix() @ T[k, :3, :3]
        p = T[k, :3, 3] - err_pos_m[k]
        ok = bool(np.trace(cov[3:, 3:]) <= 0.01**2)
        out.append(PoseEstimate("w", component, T0_NS + round(t * 1e9), R, p, np.zeros(3),
                                np.zeros(3), cov, source, bridged_ms, ok))  # fmt: skip
    return out


HEAD_COV = np.diag([1e-6] * 3 + [0.0005**2] * 3)


def noisy_heads(scenario, t_s, seed: int, rot_sd_rad: float, pos_sd_m: float) -> list:
    """Head poses at `t_s` with seeded white errors of these sizes and `HEAD_COV`."""
    rng = np.random.default_rng(seed)
    return estimates(scenario, "head", "fixture", t_s, rng.normal(0, rot_sd_rad, (len(t_s), 3)),
                     rng.normal(0, pos_sd_m, (len(t_s), 3)), HEAD_COV)  # fmt: skip


def write_echo(path, poses):
    """As `hybridd echo` prints them (the Zenoh payload's JSON), with a status line."""
    with open(path, "w") as fh:
        fh.write(json.dumps({"key": "hybridd/site/status", "v": 1, "ports": {}}) + "\n")
        for k, p in enumerate(poses):
            doc = json.loads(encode(message_of(p, "site", k, 0), "json"))
            fh.write(json.dumps({"key": f"hybridd/site/w/{p.component}/pose", **doc}) + "\n")


# ------------------------------------------------------------ truth files


def test_truth_is_interpolated_to_within_micrometres_of_the_analytic_truth(tmp_path, scenario):
    write_truth(tmp_path / "truth.jsonl", scenario)
    truth = read_truth_file(tmp_path / "truth.jsonl")
    assert set(truth.tracks) == {"fixture", "rx2"} and truth.receivers == {2: "left_hand"}
    t_s = np.sort(np.random.default_rng(3).uniform(0.01, SECONDS - 0.02, 4000))
    T, known = truth.tracks["fixture"].at(T0_NS + np.round(t_s * 1e9).astype(np.int64), 50_000_000)
    assert known.all()
    true = scenario.body(t_s)["fixture"]
    d_mm = 1e3 * np.linalg.norm(T[:, :3, 3] - true[:, :3, 3], axis=1)
    d_deg = np.degrees(
        Rotation.from_matrix(T[:, :3, :3] @ np.transpose(true[:, :3, :3], (0, 2, 1))).magnitude()
    )
    assert np.sqrt(np.mean(d_mm**2)) < 0.005 and d_mm.max() < 0.1
    assert np.sqrt(np.mean(d_deg**2)) < 0.001 and d_deg.max() < 0.02
    # linear interpolation, for scale, is an order of magnitude off
    lin = np.interp(t_s, np.arange(0, SECONDS, 0.01), scenario.body(np.arange(0, SECONDS, 0.01))[
        "fixture"][:, 0, 3])  # fmt: skip
    assert np.sqrt(np.mean((1e3 * (lin - true[:, 0, 3])) ** 2)) > 5 * np.sqrt(np.mean(d_mm**2))


def test_truth_is_refused_in_gaps_and_outside_its_span(tmp_path, scenario):
    write_truth(tmp_path / "truth.jsonl", scenario, drop=[(5.0, 6.0)])
    track = read_truth_file(tmp_path / "truth.jsonl").tracks["rx2"]
    t_ns = T0_NS + np.array([-1, 0, 4.99e9, 5.5e9, 6.0e9, 6.005e9, SECONDS * 1e9], dtype=np.int64)
    _, known = track.at(t_ns, 50_000_000)
    assert known.tolist() == [False, True, True, False, True, True, False]
    _, known = track.at(t_ns, 2_000_000_000)  # a gap shorter than the limit is bridged
    assert known.tolist() == [False, True, True, True, True, True, False]


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("not json", ":2: not a JSON line"),
        ('{"type": "pose", "t_ns": 1.5, "a": [0, 0, 0, 1, 0, 0, 0]}', ":2: a pose line needs"),
        ('{"type": "pose", "t_ns": 5, "a": [0, 0, 0, 1, 0, 0]}', ":2: a is not [x, y, z"),
        ('{"type": "pose", "t_ns": 5, "a": [0, 0, 0, 2, 0, 0, 0]}', ":2: a's quaternion"),
    ],
)
def test_a_bad_truth_line_is_named(tmp_path, line, message):
    path = tmp_path / "truth.jsonl"
    path.write_text('{"type": "pose", "t_ns": 1, "a": [0, 0, 0, 1, 0, 0, 0]}\n' + line + "\n")
    with pytest.raises(TruthFileError, match=message.replace("[", r"\[")) as exc:
        read_truth_file(path)
    assert str(path) in str(exc.value)


def test_a_truth_file_without_poses_or_with_repeated_instants(tmp_path):
    path = tmp_path / "truth.jsonl"
    path.write_text('{"type": "header"}\n')
    with pytest.raises(TruthFileError, match="no pose lines"):
        read_truth_file(path)
    one = '{"type": "pose", "t_ns": %d, "a": [%d, 0, 0, 1, 0, 0, 0]}\n'
    path.write_text(one % (2, 2) + one % (1, 1) + one % (2, 3))
    truth = read_truth_file(path)
    assert truth.duplicates == 1
    assert truth.tracks["a"].t_ns.tolist() == [1, 2]  # sorted, the first of t = 2 kept
    assert truth.tracks["a"].pos_m[:, 0].tolist() == [1.0, 2.0]


# ------------------------------------------------------------ errors


def test_errors_and_nees_are_those_put_in(tmp_path, scenario):
    write_truth(tmp_path / "truth.jsonl", scenario)
    truth = read_truth_file(tmp_path / "truth.jsonl")
    t_s = np.arange(1.0, 3.0, 0.005) + 0.0025  # between truth samples
    rng = np.random.default_rng(5)
    e_rot = rng.normal(0, 0.002, (len(t_s), 3))
    e_pos = rng.normal(0, 0.001, (len(t_s), 3))
    cov = np.diag([0.002**2] * 3 + [0.001**2] * 3)
    write_echo(tmp_path / "poses.jsonl", estimates(scenario, "head", "fixture", t_s, e_rot,
                                                    e_pos, cov))  # fmt: skip
    poses = read_poses_file(tmp_path / "poses.jsonl")
    assert list(poses.tracks) == [("w", "head")]  # the status line skipped
    e = errors_of(poses.tracks[("w", "head")], truth.tracks["fixture"], Alignment(), 50_000_000)
    assert e.without_truth == 0
    # the payload's float32-free JSON and the interpolation: within 1e-5 mm / 1e-6 rad
    np.testing.assert_allclose(e.series.err_pos_m, e_pos, atol=1e-5)
    np.testing.assert_allclose(e.series.err_rot_rad, e_rot, atol=1e-6)
    expected_nees = np.sum(e_rot**2, axis=1) / 0.002**2 + np.sum(e_pos**2, axis=1) / 0.001**2
    np.testing.assert_allclose(e.nees(), expected_nees, rtol=0.02)
    (s,) = [g for g in summarise(e, AccuracyLimit()) if g.group == "all"]
    assert s.n == len(t_s) and 0.85 < s.nees_in_band <= 1.0  # chi-square(6) by construction
    assert abs(s.predicted_pos_rms_mm - math.sqrt(3)) < 1e-9


def test_groups_split_bridged_poses_by_outage_length():
    src = np.array(["laser", "bridged", "bridged", "bridged", "bridged", "magnetic-only"])
    bridged = np.array([0.0, 60.0, 500.0, 4000.0, 12000.0, 40000.0])
    assert groups_of(src, bridged).tolist() == [
        "laser", "bridged 0-0.5 s", "bridged 0-0.5 s", "bridged 2-5 s", "bridged > 10 s",
        "magnetic-only",
    ]  # fmt: skip
    assert set(groups_of(src, bridged)) <= set(group_labels())


def test_missed_and_false_flags_are_counted_against_the_limit(tmp_path, scenario):
    write_truth(tmp_path / "truth.jsonl", scenario)
    truth = read_truth_file(tmp_path / "truth.jsonl")
    t_s = np.array([1.0, 1.1, 1.2, 1.3])
    e_pos = np.array([[0.02, 0, 0], [0.02, 0, 0], [0.001, 0, 0], [0.001, 0, 0]])
    poses = []
    for k, ok in enumerate([True, False, True, False]):  # over: missed, hit; under: ok, false
        (p,) = estimates(scenario, "head", "fixture", t_s[k : k + 1], np.zeros((1, 3)),
                         e_pos[k : k + 1], np.eye(6) * 1e-6, "bridged", 800.0)  # fmt: skip
        p.accuracy_ok = ok
        poses.append(p)
    write_echo(tmp_path / "poses.jsonl", poses)
    track = read_poses_file(tmp_path / "poses.jsonl").tracks[("w", "head")]
    e = errors_of(track, truth.tracks["fixture"], Alignment(), 50_000_000)
    stats = {g.group: g for g in summarise(e, AccuracyLimit(pos_m=0.010))}
    assert set(stats) == {"all", "bridged 0.5-1 s"}
    s = stats["bridged 0.5-1 s"]
    assert (s.n, s.over_limit, s.missed_flags, s.false_flags) == (4, 2, 1, 1)
    assert s.pos_max_mm == pytest.approx(20.0, abs=1e-4)


# ------------------------------------------------------------ alignment


def test_a_reference_on_its_own_clock_and_frame_is_aligned(tmp_path, scenario):
    A = np.eye(4)
    A[:3, :3] = Rotation.from_euler("zyx", [25.0, 3.0, -2.0], degrees=True).as_matrix()
    A[:3, 3] = [1.5, -0.7, 0.2]
    offset_ns = 7_300_000  # the reference stamps an instant 7.3 ms later than the host
    write_truth(tmp_path / "truth.jsonl", scenario, T_truth_world=A, offset_ns=offset_ns)
    truth = read_truth_file(tmp_path / "truth.jsonl")
    t_s = np.arange(1.0, 15.0, 0.02)
    poses = noisy_heads(scenario, t_s, 8, 1e-3, 5e-4)
    write_echo(tmp_path / "poses.jsonl", poses)
    track = read_poses_file(tmp_path / "poses.jsonl").tracks[("w", "head")]
    pair = [(track, truth.tracks["fixture"])]
    a = fit_alignment(pair, fit_time=True, fit_frame=True, max_gap_ns=50_000_000)
    assert abs(a.time_offset_ns - offset_ns) < 200_000  # 0.2 ms
    # rotation and translation trade off over a track metres from the origin: compare each
    d_rot = Rotation.from_matrix(a.T_truth_world[:3, :3] @ A[:3, :3].T).magnitude()
    assert math.degrees(d_rot) < 0.05
    assert np.linalg.norm(a.T_truth_world[:3, 3] - A[:3, 3]) < 0.002
    assert a.fit_rms_mm < 1.0 and a.fit_poses == len(t_s)
    e = errors_of(track, truth.tracks["fixture"], a, 50_000_000)
    assert np.sqrt(np.mean(e.pos_mm**2)) < 1.0  # the noise put in: 0.87 mm RMS
    unaligned = errors_of(track, truth.tracks["fixture"], Alignment(), 50_000_000)
    assert np.sqrt(np.mean(unaligned.pos_mm**2)) > 500.0


# ------------------------------------------------------------ poses files


def test_the_truth_moved_onto_the_host_is_the_truth_evaluate_compares_with(tmp_path, scenario):
    """`Alignment.truth_on_host` (what `export --align` writes) undoes a reference's clock
    and frame as `errors_of` reads them: the same poses as the unmoved truth's, stamped
    as the host stamped those instants."""
    A = np.eye(4)
    A[:3, :3] = Rotation.from_euler("zyx", [-40.0, 5.0, 2.0], degrees=True).as_matrix()
    A[:3, 3] = [-3.0, 12.0, 0.5]
    offset_ns = 2_500_000_000  # the reference's clock 2.5 s ahead
    write_truth(tmp_path / "ref.jsonl", scenario, T_truth_world=A, offset_ns=offset_ns)
    write_truth(tmp_path / "world.jsonl", scenario)
    moved = Alignment(offset_ns, A).truth_on_host(read_truth_file(tmp_path / "ref.jsonl"))
    world = read_truth_file(tmp_path / "world.jsonl")
    assert moved.tracks.keys() == world.tracks.keys()
    for body, tr in world.tracks.items():
        m = moved.tracks[body]
        assert np.array_equal(m.t_ns, tr.t_ns)
        assert np.abs(m.pos_m - tr.pos_m).max() < 1e-9
        d = Rotation.from_quat(m.quat_wxyz, scalar_first=True).inv() * Rotation.from_quat(
            tr.quat_wxyz, scalar_first=True
        )
        assert d.magnitude().max() < 1e-9


def test_capture_and_replay_pose_lines_are_read(tmp_path, scenario):
    t_s = np.array([1.0, 1.01])
    poses = estimates(scenario, "head", "fixture", t_s, np.zeros((2, 3)), np.zeros((2, 3)),
                      np.eye(6) * 1e-6)  # fmt: skip
    path = tmp_path / "replay.jsonl"
    path.write_text("".join(json.dumps(pose_json(p)) + "\n" for p in reversed(poses)))
    track = read_poses_file(path).tracks[("w", "head")]
    assert track.t_ns.tolist() == [p.t_ns for p in poses]  # in time order
    np.testing.assert_array_equal(track.R_world[0], poses[0].R_world)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "no poses in it"),
        ('{"type": "pose", "object": "w"}\n', ":1: not a pose"),
        ('{"image": "a.png", "t_ns": 5, "T_world_fixture": []}\n', ":1: a camera's poses file"),
        ("{\n", ":1: not a JSON line"),
    ],
)
def test_a_bad_poses_file_is_named(tmp_path, text, message):
    path = tmp_path / "poses.jsonl"
    path.write_text(text)
    with pytest.raises(PoseFileError, match=message) as exc:
        read_poses_file(path)
    assert str(path) in str(exc.value)


def test_a_pose_with_a_null_number_is_left_out_and_counted(tmp_path, scenario):
    (p,) = estimates(scenario, "head", "fixture", np.array([1.0]), np.zeros((1, 3)),
                     np.zeros((1, 3)), np.eye(6) * 1e-6)  # fmt: skip
    good = pose_json(p)
    bad = dict(good, t_ns=good["t_ns"] + 1, p_m=[None, 0.0, 0.0])  # how JSON writes a NaN
    path = tmp_path / "poses.jsonl"
    path.write_text(json.dumps(good) + "\n" + json.dumps(bad) + "\n")
    poses = read_poses_file(path)
    assert poses.not_finite == 1 and len(poses.tracks[("w", "head")].t_ns) == 1


# ------------------------------------------------------------ the command


def _evaluate(*args) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hybridd", "evaluate", *map(str, args)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip


def test_evaluate_command(tmp_path, scenario):
    offset_ns = -4_000_000
    write_truth(tmp_path / "truth.jsonl", scenario, offset_ns=offset_ns)
    t_s = np.arange(1.0, 12.0, 0.01)
    poses = noisy_heads(scenario, t_s, 9, 1e-3, 5e-4)
    cov = HEAD_COV
    # a hand 4 mm off per axis and, for 3 s, 30 mm: `laser` as its fixture is, but not what
    # the time offset is fitted on
    hand_err = np.full((len(t_s), 3), 0.004)
    hand_err[(t_s > 4.0) & (t_s < 7.0)] = 0.030
    poses += estimates(scenario, "left_hand", "rx2", t_s, np.zeros((len(t_s), 3)), hand_err,
                       cov * 100, "laser")  # fmt: skip
    poses += estimates(scenario, "tool", "rx2", t_s[:3], np.zeros((3, 3)), np.zeros((3, 3)), cov)
    write_echo(tmp_path / "poses.jsonl", poses)
    out = _evaluate(tmp_path / "poses.jsonl", "--truth", tmp_path / "truth.jsonl",
                    "--fit-time-offset", "--json", "-", "--errors", tmp_path / "errors.jsonl",
                    "--plot", tmp_path / "errors.png")  # fmt: skip
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert abs(doc["alignment"]["time_offset_ns"] - offset_ns) < 200_000
    assert doc["bodies"] == {"w/head": "fixture", "w/left_hand": "rx2"}  # by the header
    assert doc["unmatched"] == ["w/tool"] and "w/tool: no truth body" in out.stderr
    groups = {(g["component"], g["group"]): g for g in doc["groups"]}
    hand = np.linalg.norm(hand_err, axis=1) * 1e3
    assert groups[("left_hand", "laser")]["pos_rms_mm"] == pytest.approx(
        np.sqrt(np.mean(hand**2)), rel=0.02
    )  # as put in (the head's fitted offset applies to every body)
    assert groups[("head", "laser")]["pos_rms_mm"] < 1.0
    assert "w/head" in out.stderr and "NEES ok" in out.stderr  # the table, beside the JSON
    assert len((tmp_path / "errors.jsonl").read_text().splitlines()) == 2 * len(t_s)
    assert (tmp_path / "errors.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # --body holds a component against a body of another name
    out = _evaluate(tmp_path / "poses.jsonl", "--truth", tmp_path / "truth.jsonl",
                    "--time-offset-ms", "-4", "--body", "tool=rx2", "--json", "-")  # fmt: skip
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert doc["bodies"]["w/tool"] == "rx2"
    head = next(g for g in doc["groups"] if g["component"] == "head" and g["group"] == "laser")
    assert head["pos_rms_mm"] < 1.0  # the offset given, with its sign (at +4 ms: 10 mm)
    # a reader gone from the pipe: the shell's SIGPIPE status, no traceback
    proc = subprocess.Popen(
        [sys.executable, "-m", "hybridd", "evaluate", str(tmp_path / "poses.jsonl"), "--truth",
         str(tmp_path / "truth.jsonl"), "--errors", "/dev/stdout"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.readline()
    proc.stdout.close()
    assert proc.wait(120) == 141
    assert b"Traceback" not in proc.stderr.read()


def test_a_references_truth_exported_beside_the_poses_by_evaluates_alignment(tmp_path, scenario):
    """evaluate fits the reference's clock and frame; export --align writes its truth on the
    host's clock in the world frame, where the poses are: the bag's truth lies on them."""
    pytest.importorskip("rosbags")
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    A = np.eye(4)
    A[:3, :3] = Rotation.from_euler("z", 90.0, degrees=True).as_matrix()
    A[:3, 3] = [5.0, -2.0, 0.0]
    write_truth(tmp_path / "ref.jsonl", scenario, T_truth_world=A, offset_ns=6_000_000)
    poses = noisy_heads(scenario, np.arange(1.0, 12.0, 0.01), 10, 1e-4, 1e-4)
    write_echo(tmp_path / "poses.jsonl", poses)
    out = _evaluate(tmp_path / "poses.jsonl", "--truth", tmp_path / "ref.jsonl", "--fit-frame",
                    "--fit-time-offset", "--json", tmp_path / "eval.json")  # fmt: skip
    assert out.returncode == 0, out.stderr

    def export(*args):
        return subprocess.run(
            [sys.executable, "-m", "hybridd", "export", tmp_path / "poses.jsonl", *args],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip

    run = export("--bag", tmp_path / "b", "--truth", tmp_path / "ref.jsonl",
                 "--align", tmp_path / "eval.json")  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert "aligned by" in run.stdout
    (mcap_file,) = (tmp_path / "b").glob("*.mcap")
    with open(mcap_file, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        truth = {(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec): m.pose.position
                 for _, ch, _, m in reader.iter_decoded_messages()
                 if ch.topic == "/truth/fixture/pose"}  # fmt: skip
    t_ns = np.array(sorted(truth))
    xyz = np.array([[truth[t].x, truth[t].y, truth[t].z] for t in t_ns])
    at = np.array([p.t_ns for p in poses])
    assert t_ns[0] < at[0] and at[-1] < t_ns[-1]  # on the poses' clock: around them
    # the truth between its 10 ms samples (linearly: some 0.03 mm off at a walk's turns)
    on = np.column_stack([np.interp(at, t_ns, xyz[:, k]) for k in range(3)])
    off_mm = 1e3 * np.linalg.norm(on - np.array([p.p_world_m for p in poses]), axis=1)
    assert np.sqrt(np.mean(off_mm**2)) < 1.0  # the poses' own 0.17 mm noise, and the fit
    # without the truth, or with a report that is not one: refused, nothing written
    run = export("--bag", tmp_path / "c", "--align", tmp_path / "eval.json")
    assert run.returncode == 2 and "give the truth file too" in run.stderr
    run = export("--bag", tmp_path / "c", "--truth", tmp_path / "ref.jsonl", "--align",
                 tmp_path / "poses.jsonl")  # fmt: skip
    assert run.returncode == 2 and "poses.jsonl: not a `hybridd evaluate --json` report" in (
        run.stderr
    )
    assert not (tmp_path / "c").exists()
    doc = json.loads((tmp_path / "eval.json").read_text())
    doc["alignment"]["T_truth_world"][0][0] = 2.0  # scaled: no frame a fit gives
    (tmp_path / "scaled.json").write_text(json.dumps(doc))
    run = export("--bag", tmp_path / "c", "--truth", tmp_path / "ref.jsonl", "--align",
                 tmp_path / "scaled.json")  # fmt: skip
    assert run.returncode == 2 and "not a rigid transform" in run.stderr


def test_evaluate_refuses_what_it_cannot_use(tmp_path, scenario, capsys):
    write_truth(tmp_path / "truth.jsonl", scenario)
    poses = estimates(scenario, "tool", "rx2", np.array([1.0, 1.1]), np.zeros((2, 3)),
                      np.zeros((2, 3)), np.eye(6) * 1e-6)  # fmt: skip
    write_echo(tmp_path / "poses.jsonl", poses)
    truth = tmp_path / "truth.jsonl"

    def evaluate(*args) -> tuple[int, str]:  # in this process: the exit status, stderr
        rc = main(["evaluate", *map(str, args)])
        return rc, capsys.readouterr().err

    rc, err = evaluate(tmp_path / "poses.jsonl", "--truth", truth)
    assert rc == 1 and "no component of" in err and "--body" in err
    rc, err = evaluate(tmp_path / "poses.jsonl", "--truth", truth, "--body", "tool=nothing")
    assert rc == 2 and "nothing not in" in err
    rc, err = evaluate(tmp_path / "poses.jsonl", "--truth", truth, "--body", "tool")
    assert rc == 2 and "COMPONENT=BODY" in err
    rc, err = evaluate(tmp_path / "poses.jsonl", "--truth", truth, "--body", "bogus=rx2")
    assert rc == 2 and "no component bogus in" in err  # a typo is not silently left out
    rc, err = evaluate(tmp_path / "poses.jsonl", "--truth", tmp_path / "missing.jsonl")
    assert rc == 2 and "missing.jsonl" in err
    rc, err = evaluate(tmp_path / "poses.jsonl", "--truth", truth, "--max-truth-gap-ms", "0")
    assert rc == 2 and "--max-truth-gap-ms must be positive" in err
    # poses outside the truth's span
    late = estimates(scenario, "tool", "rx2", np.array([1.0]), np.zeros((1, 3)),
                     np.zeros((1, 3)), np.eye(6) * 1e-6)  # fmt: skip
    late[0].t_ns += 10**12
    write_echo(tmp_path / "late.jsonl", late)
    rc, err = evaluate(tmp_path / "late.jsonl", "--truth", truth, "--body", "tool=rx2")
    assert rc == 1 and "inside the truth's span" in err
