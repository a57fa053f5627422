"""End to end, all real: a camera on the emulated worker's fixture, published and asked for.

`hybridd simulate` and `hybridd run --record` as child processes, Zenoh on
loopback (peer, scouting off, a free tcp port), a camera calibration file
written by the camera calibration tool's writer with a known mounting. The
test's subscriber gets the camera's poses at the fixture's rate, each equal
to the head's pose of the same instant composed with T_fixture_camera
(velocity and covariance carried over as the rigid mount's rules say);
`pose_at` answers the interpolated pose between two head poses, the
published pose at a published instant, the same in UTC, `hybridd echo --at`
prints it, and an instant outside the history gets an error reply. The
status and the liveliness tokens include the camera, and the recorded
session replays bit for bit, camera included.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import os
import signal
import subprocess
import sys
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import uvloop
import zenoh
from e2e_helpers import (
    free_tcp_port,
    hybridd_run,
    loopback_session,
    replay_checked,
    start_simulator,
    until,
)
from scipy.spatial.transform import Rotation
from test_camera_live import write_camera_file

from hybridd.camera.synthetic import default_T_fixture_camera
from hybridd.config.emulated import emulated_config
from hybridd.config.toml_out import dumps
from hybridd.geometry.interpolation import interpolate
from hybridd.geometry.se3 import T_from_Rp, skew
from hybridd.output.payload import decode

pytestmark = pytest.mark.e2e

SEED = 5
BASE = "hybridd/shopfloor"
CAMERA_KEY = f"{BASE}/worker1/camera/pose_at"
COV_MOUNT = np.diag([1e-6, 1e-6, 4e-6, 1e-8, 1e-8, 2e-8])


class Probe:
    """The test's Zenoh session: every pose, and the liveliness tokens."""

    def __init__(self, endpoint: str) -> None:
        self.session = loopback_session(endpoint)
        self.lock = threading.Lock()
        self.poses: list = []
        self.alive: set[str] = set()
        self._subs = [
            self.session.declare_subscriber(f"{BASE}/*/*/pose", self._on_pose),
            self.session.liveliness().declare_subscriber(
                f"{BASE}/@alive/**", self._on_alive, history=True
            ),
        ]

    def _on_pose(self, sample: zenoh.Sample) -> None:
        m = decode(sample.payload.to_bytes(), str(sample.key_expr))
        with self.lock:
            self.poses.append(m)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        with self.lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(str(sample.key_expr))
            else:
                self.alive.discard(str(sample.key_expr))

    def of(self, component: str) -> list:
        with self.lock:
            return [m for m in self.poses if m.component == component]

    def get(self, selector: str) -> list:
        return list(self.session.get(selector, timeout=5.0))


def _T(m) -> np.ndarray:
    w, x, y, z = m.quat_wxyz
    return T_from_Rp(Rotation.from_quat([x, y, z, w]).as_matrix(), np.asarray(m.pos_m))


def _expected_camera(head, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """T_world_camera, camera velocity and covariance from a head pose, by the mount's rules."""
    T = _T(head) @ X
    lever = _T(head)[:3, :3] @ X[:3, 3]
    v = np.asarray(head.vel_m_s) + np.cross(head.angvel_rad_s, lever)
    J = np.eye(6)
    J[3:, :3] = -skew(lever)
    Rc6 = np.kron(np.eye(2), T[:3, :3])
    cov = J @ np.reshape(head.cov, (6, 6)) @ J.T + Rc6 @ COV_MOUNT @ Rc6.T
    return T, v, cov


def test_a_camera_on_the_fixture_is_published_and_answers_pose_at(tmp_path):
    X = default_T_fixture_camera()
    write_camera_file(tmp_path / "camera.toml", X, COV_MOUNT)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    capture = tmp_path / "session.jsonl"
    cfg_path = tmp_path / "hybridd.toml"

    async def main() -> dict:
        sim = await start_simulator(tmp_path / "sim", "--seconds", "180", "--seed", str(SEED))
        doc = emulated_config(sim.ports, listen=[endpoint], camera_calibration="camera.toml")
        cfg_path.write_text(dumps(doc))
        probe = Probe(endpoint)
        running = contextlib.AsyncExitStack()
        daemon = await running.enter_async_context(
            hybridd_run(
                tmp_path / "daemon.log", "--config", str(cfg_path), "--record", str(capture)
            )
        )
        out: dict = {}
        try:
            await until(
                lambda: f"{BASE}/@alive/worker1/camera" in probe.alive, 30, "the camera's token"
            )
            out["alive"] = set(probe.alive)
            # the first poses can wait for the estimator's kernels to compile (a cold cache)
            await until(lambda: len(probe.of("camera")) > 0, 90, "the first camera pose")
            await until(lambda: len(probe.of("camera")) >= 400, 30, "400 camera poses")
            heads, cams = probe.of("head"), probe.of("camera")
            out["heads"], out["cams"] = heads, cams
            # two consecutive head poses from the middle of what arrived
            h0, h1 = next(
                (a, b)
                for a, b in itertools.pairwise(heads[len(heads) // 2 :])
                if b.seq == a.seq + 1
            )
            t_mid = (h0.t_mono_ns + h1.t_mono_ns) // 2
            offset = h0.t_utc_ns - h0.t_mono_ns
            out["h0"], out["h1"], out["t_mid"] = h0, h1, t_mid
            out["mid"] = probe.get(f"{CAMERA_KEY}?t_ns={t_mid}")
            out["mid_utc"] = probe.get(f"{CAMERA_KEY}?utc_ns={t_mid + offset}")
            out["at_h0"] = probe.get(f"{CAMERA_KEY}?t_ns={h0.t_mono_ns}")
            out["wildcard"] = probe.get(f"{BASE}/worker1/*/pose_at?t_ns={t_mid}")
            out["too_old"] = probe.get(f"{CAMERA_KEY}?t_ns=1")
            echo = await asyncio.create_subprocess_exec(
                sys.executable, "-m", "hybridd", "echo", "--config", str(cfg_path),
                "--no-scouting", "--at", str(t_mid), stdout=asyncio.subprocess.PIPE,
            )  # fmt: skip
            echo_out, _ = await asyncio.wait_for(echo.communicate(), 30)
            out["echo"], out["echo_rc"] = echo_out.decode(), echo.returncode
            (state,) = [r.ok for r in probe.get(f"{BASE}/state") if r.ok]
            out["state"] = json.loads(state.payload.to_bytes())
            daemon.send_signal(signal.SIGTERM)
            out["rc"] = await asyncio.wait_for(daemon.wait(), 10)
        finally:
            await running.aclose()  # the daemon killed if the test failed before stopping it
            probe.session.close()
            await sim.stop()
        return out

    out = uvloop.run(main())
    daemon_log = (tmp_path / "daemon.log").read_text()
    assert out["rc"] == 0 and "Traceback" not in daemon_log, daemon_log
    assert {f"{BASE}/@alive/worker1/{c}" for c in ("head", "camera")} <= out["alive"]

    # one camera pose per head pose, at the same instants: the fixture's rate
    heads = {m.t_mono_ns: m for m in out["heads"]}
    cams = [m for m in out["cams"] if min(heads) <= m.t_mono_ns <= max(heads)]
    matched = [(heads[m.t_mono_ns], m) for m in cams if m.t_mono_ns in heads]
    # up to the last camera pose (the two snapshots are taken one after the other: a slow
    # host lets a few more head poses in between)
    t_last = max(m.t_mono_ns for m in cams)
    heads_in_span = [t for t in heads if t <= t_last]
    assert len(matched) >= 0.99 * len(cams) and len(cams) >= 0.99 * len(heads_in_span)
    recent = cams[-300:]  # streaming steadily by then
    rate_hz = (len(recent) - 1) / ((recent[-1].t_mono_ns - recent[0].t_mono_ns) / 1e9)
    assert 60 < rate_hz < 115, rate_hz
    for head, cam in matched:
        T, v, cov = _expected_camera(head, X)
        assert np.allclose(_T(cam), T, atol=1e-9)
        assert np.allclose(cam.vel_m_s, v, atol=1e-9)
        assert cam.angvel_rad_s == head.angvel_rad_s
        assert np.allclose(np.reshape(cam.cov, (6, 6)), cov, rtol=1e-9, atol=1e-18)
        assert (cam.source, cam.bridged_ms, cam.t_utc_ns) == (
            head.source,
            head.bridged_ms,
            head.t_utc_ns,
        )

    # pose_at between two head poses: their interpolation, carried through the mount
    (mid,) = out["mid"]
    assert mid.ok is not None and str(mid.ok.key_expr) == CAMERA_KEY
    m = decode(mid.ok.payload.to_bytes(), CAMERA_KEY)
    h0, h1, t_mid = out["h0"], out["h1"], out["t_mid"]
    f = (t_mid - h0.t_mono_ns) / (h1.t_mono_ns - h0.t_mono_ns)
    want = interpolate(_T(h0), _T(h1), f) @ X
    assert m.t_mono_ns == t_mid and m.component == "camera"
    assert np.allclose(_T(m), want, atol=1e-9)
    (mid_utc,) = out["mid_utc"]
    assert mid_utc.ok.payload.to_bytes() == mid.ok.payload.to_bytes()
    # a wildcard: the camera's reply, and every other component's own (pose_at_history_s;
    # the hands keep 2 s, so an instant further back is an error reply naming the hand)
    wild = {
        str(r.ok.key_expr) if r.ok else json.loads(r.err.payload.to_bytes())["key"]: r
        for r in out["wildcard"]
    }
    assert {k.split("/")[-2] for k in wild} == {"camera", "head", "left_hand", "right_hand"}
    assert wild[CAMERA_KEY].ok.payload.to_bytes() == mid.ok.payload.to_bytes()
    # at a published instant: the published camera pose itself (but for seq)
    (at_h0,) = out["at_h0"]
    published = next(c for c in out["cams"] if c.t_mono_ns == h0.t_mono_ns)
    answered = decode(at_h0.ok.payload.to_bytes(), CAMERA_KEY)
    assert {**answered.to_dict(), "seq": 0} == {**published.to_dict(), "seq": 0}
    # outside the history: an error reply saying so
    (too_old,) = out["too_old"]
    assert too_old.ok is None
    err = json.loads(too_old.err.payload.to_bytes())
    assert "outside the pose history" in err["error"] and err["key"] == CAMERA_KEY
    # hybridd echo --at prints the same pose
    assert out["echo_rc"] == 0
    lines = [json.loads(x) for x in out["echo"].splitlines()]
    (line,) = [x for x in lines if x["key"] == CAMERA_KEY]  # the others: head and hands
    assert line["key"] == CAMERA_KEY and line["pos_m"] == m.pos_m

    # the status: the camera as a component, and its pose_at reach and counts
    worker = out["state"]["status"]["objects"]["worker1"]
    assert worker["components"]["camera"]["published"] > 0
    cam_status = worker["cameras"]["camera"]
    assert cam_status["on"] == "head" and cam_status["pose_at_answered"] >= 4
    assert cam_status["pose_at_refused"] == 1
    first_ns, last_ns = cam_status["history_ns"]
    assert first_ns <= h0.t_mono_ns < last_ns
    assert out["state"]["poses"]["worker1"]["camera"]["component"] == "camera"

    # the recorded session replays bit for bit, camera poses included
    replay, lines = replay_checked(capture, tmp_path / "poses.jsonl")
    assert replay.returncode == 0, replay.stderr
    assert " 0 different" in replay.stderr
    assert {p["component"] for p in lines} == {"head", "left_hand", "right_hand", "camera"}


def test_the_demo_with_a_camera_compares_it_with_its_truth(tmp_path):
    """... and records its session (`--record`), ground truth kept, for the tools after it."""
    capture = tmp_path / "demo.jsonl"
    out = subprocess.run(
        [sys.executable, "-m", "hybridd", "demo", "--seconds", "3", "--plain", "--no-scouting",
         "--camera", "--record", str(capture)],
        capture_output=True, text=True, timeout=60, env={**os.environ, "TMPDIR": str(tmp_path)},
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    (truth,) = [line.split(": ", 1)[1] for line in out.stdout.splitlines()
                if line.startswith("ground truth: ")]  # fmt: skip

    def hybridd(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "hybridd", *args], capture_output=True,
                              text=True, timeout=120)  # fmt: skip

    with ThreadPoolExecutor(2) as pool:  # side by side: both cores are free now
        replay = pool.submit(hybridd, "replay", str(capture), "--check")
        evaluate = pool.submit(hybridd, "evaluate", str(capture), "--truth", truth, "--json", "-")
    replay, evaluate = replay.result(), evaluate.result()
    assert replay.returncode == 0 and " 0 different" in replay.stderr, replay.stderr
    assert evaluate.returncode == 0, evaluate.stderr
    assert json.loads(evaluate.stdout)["bodies"]["worker1/head"] == "fixture"
    last = [json.loads(x) for x in out.stdout.splitlines() if x.startswith("{")][-1]
    comps = last["components"]
    head, cam = comps["worker1/head"], comps["worker1/camera"]
    assert cam["published"] > 20 and abs(cam["published"] - head["published"]) <= 2
    # the camera's truth is the fixture's composed with the mounting: as close as the head's
    assert cam["median_err_mm"] is not None and cam["median_err_mm"] < 10.0
