"""`hybridd calibrate`, offline from a stations file and live against the emulated devices."""

from __future__ import annotations

import asyncio
import json
import re
import subprocess
import sys

import numpy as np
import pytest
import uvloop
from e2e_helpers import start_simulator
from scipy.spatial.transform import Rotation

from hybridd.calibration import calfile
from hybridd.calibration.synthetic import random_stations
from hybridd.config.emulated import emulated_config
from hybridd.config.toml_out import dumps


def hybridd(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hybridd", *args], capture_output=True, timeout=timeout, text=True
    )


def _X_error(X_est: np.ndarray, X_true: np.ndarray) -> tuple[float, float]:
    d = np.linalg.inv(X_true) @ X_est
    return (
        float(np.degrees(Rotation.from_matrix(d[:3, :3]).magnitude())),
        float(np.linalg.norm(X_est[:3, 3] - X_true[:3, 3]) * 1000),
    )


def test_offline_stations_file_gives_the_calibration_file(tmp_path):
    st = random_stations(10, np.random.default_rng(5))
    path = tmp_path / "stations.jsonl"
    with open(path, "w") as fh:
        for a, b in zip(st.T_beacon_fixture, st.T_transmitter_refrx, strict=True):
            fh.write(json.dumps({"laser": {"T": a.tolist()}, "magnetic": {"T": b.tolist()}}) + "\n")
    out = hybridd("calibrate", "--stations", str(path), "--out", str(tmp_path / "cal.toml"))
    assert out.returncode == 0, out.stderr
    assert "expected accuracy of X" in out.stdout
    cal = calfile.read(tmp_path / "cal.toml")
    rot, trans = _X_error(cal.X_fixture_refrx, st.X_fixture_refrx)
    assert rot < 1e-6 and trans < 1e-6


def test_offline_degenerate_stations_say_what_motion_to_add(tmp_path):
    path = tmp_path / "two.jsonl"
    T = np.eye(4).tolist()
    path.write_text(
        "".join(json.dumps({"laser": {"T": T}, "magnetic": {"T": T}}) + "\n" for _ in range(2))
    )
    out = hybridd("calibrate", "--stations", str(path), "--out", str(tmp_path / "cal.toml"))
    assert out.returncode == 1
    assert "station" in out.stderr
    assert not (tmp_path / "cal.toml").exists()


def test_offline_bad_file_exits_2_naming_the_line(tmp_path):
    path = tmp_path / "bad.jsonl"
    path.write_text('{"laser": {"T": [[1]]}}\n')
    out = hybridd("calibrate", "--stations", str(path), "--out", str(tmp_path / "cal.toml"))
    assert out.returncode == 2
    assert "bad.jsonl:1" in out.stderr


@pytest.mark.e2e
def test_live_calibration_against_the_emulated_stations(tmp_path):
    """Against the configured devices: the daemon's configuration names ports and fixture."""

    async def main():
        sim = await start_simulator(
            tmp_path / "sim", "--scenario", "calibration", "--seconds", "34", "--seed", "3"
        )
        cfg = tmp_path / "hybridd.toml"
        cfg.write_text(dumps(emulated_config(sim.ports)))
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "hybridd",
            "calibrate",
            "--config",
            str(cfg),
            "--out",
            str(tmp_path / "cal.toml"),
            "--max-seconds",
            "31",
            "--min-stations",
            "5",  # of the scenario's 6: the last is what a stalled loop lost
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.PIPE,
        )
        out, err = await asyncio.wait_for(proc.communicate(), 90)
        truth = await sim.stop()
        return proc.returncode, out.decode(), err.decode(), truth

    rc, out, err, truth = uvloop.run(main())
    assert rc == 0, err
    counts = [int(n) for n in re.findall(r"(\d+) station\(s\) captured", out)]
    assert counts and max(counts) >= 5, out  # the subprocesses start a station or so late
    cal = calfile.read(tmp_path / "cal.toml")
    X_true = np.array(truth[0]["X_fixture_refrx"])
    rot, trans = _X_error(cal.X_fixture_refrx, X_true)
    # the true X lies within the accuracy the report predicts (3 sigma)
    assert rot <= 3 * cal.rot_deg_1sigma and trans <= 3 * cal.trans_mm_1sigma
    assert rot < 0.3 and trans < 2.0


@pytest.mark.e2e
def test_live_time_offset_of_the_emulated_streams(tmp_path):
    """The emulator's latencies are what the clocks assume: the offset is near 0.

    The 1 ms accuracy claim is shown offline, on exact time stamps
    (test_calibration_time_offset); live, the emulator's own timing jitter and
    the walk's pelvis-versus-head motion add a millisecond or so. Configured: the laser
    at 460800 baud and the tracker at 115200, each port opened at its own (the laser was
    once opened at the tracker's baud and read nothing but bad bytes).
    """
    cfg = tmp_path / "hybridd.toml"

    async def main():
        sim_args = ["--seconds", "30", "--seed", "2", "--laser-baud", "460800"]
        sim = await start_simulator(tmp_path / "sim", *sim_args, "--write-config", str(cfg))
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "hybridd", "calibrate", "--time-offset", "--config", str(cfg),
            "--max-seconds", "14",
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
        )  # fmt: skip
        out, err = await asyncio.wait_for(proc.communicate(), 60)
        await sim.stop()
        return proc.returncode, out.decode(), err.decode()

    rc, out, err = uvloop.run(main())
    assert rc == 0, err
    result = json.loads(out.splitlines()[0])
    assert abs(result["offset_ms"]) < 3.0
    assert result["correlation"] > 0.5
    # its uncertainty from the stretches' own offsets, and what to do with the latency
    assert len(result["pieces_ms"]) >= 2 and result["stderr_ms"] > 0
    assert "magnetic latency_ms" in out or "too uncertain" in out, out


def test_options_that_do_not_go_together_exit_2_saying_why(tmp_path):
    path = tmp_path / "stations.jsonl"
    path.write_text("")
    out = hybridd("calibrate", "--stations", str(path))
    assert out.returncode == 2 and "give --out FILE" in out.stderr
    out = hybridd("calibrate", "--stations", str(path), "--time-offset")
    assert out.returncode == 2 and "--time-offset is measured from the streams" in out.stderr
    out = hybridd("calibrate", "--stations", str(path), "--capture", str(path), "--out", "x")
    assert out.returncode == 2 and "--stations and --capture do not go together" in out.stderr
    assert "Traceback" not in out.stderr


def _capture_of(session, path) -> None:
    """An emulated session's records as `hybridd run --record` writes them (no poses)."""
    import heapq

    from hybridd.drivers import make_driver
    from hybridd.recording.capture import CaptureWriter

    doc = emulated_config({"laser": "/dev/null", "magnetic": "/dev/null"})
    writer = CaptureWriter(path, dumps(doc), path.parent)
    port_of = {"laser": "laser", "magnetic": "worker1/magnetic"}
    decoders = {n: make_driver(o).decoder for n, o in session.driver_options.items()}
    streams = [[(t, n, d) for t, d in chunks] for n, chunks in session.capture.chunks.items()]
    for t, name, data in heapq.merge(*streams):
        decoders[name].receive_data(data, t)
        for rec in decoders[name].drain():
            if hasattr(rec, "t_rx_ns"):
                writer.record(port_of[name], rec, False)
    writer.close()


def test_calibration_from_a_recorded_session(tmp_path, capsys):
    """A calibration session recorded once (`hybridd run --record`), solved afterwards with
    any method: the same stations and X as live, and its time offset."""
    from hybridd.cli import main
    from hybridd.evaluation.replay import emulated_session

    def calibrate(*args: str) -> subprocess.CompletedProcess:  # in this process
        rc = main(["calibrate", "--capture", str(capture), *args])
        out = capsys.readouterr()
        return subprocess.CompletedProcess(args, rc, out.out, out.err)

    session = emulated_session(seconds=34.0, seed=3, scenario="calibration")
    capture = tmp_path / "calibration.jsonl"
    _capture_of(session, capture)
    out = calibrate("--out", str(tmp_path / "cal.toml"))
    assert out.returncode == 0, out.stderr
    assert re.search(r"^(\d+) station\(s\) captured", out.stdout, re.M)
    cal = calfile.read(tmp_path / "cal.toml")
    rot, trans = _X_error(cal.X_fixture_refrx, np.array(session.header["X_fixture_refrx"]))
    assert rot <= 3 * cal.rot_deg_1sigma and trans <= 3 * cal.trans_mm_1sigma
    assert rot < 0.3 and trans < 2.0
    offset = calibrate("--time-offset")
    assert offset.returncode == 0, offset.stderr
    result = json.loads(offset.stdout.splitlines()[0])
    # stop-and-go turns: the stretches disagree by more than a millisecond, and it says so
    assert result["correlation"] > 0.5 and len(result["pieces_ms"]) == 4
    assert result["stderr_ms"] > 1.0 and "too uncertain to go by" in offset.stdout
    out = calibrate("--object", "nobody", "--out", "x")
    assert out.returncode == 2 and "give --object, one of worker1" in out.stderr
