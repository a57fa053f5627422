"""End to end, all real: `hybridd simulate` and `hybridd run` as child processes, Zenoh on loopback.

One session of about 20 s checks what the daemon issue asks for: READY=1
and watchdog pings on a real NOTIFY_SOCKET, liveliness tokens that appear and
disappear with the daemon, every component's poses at the expected rate with
no gap in their sequence numbers, head and hand positions close to the
ground truth while the laser sees the fixture, the state and pose
queryables, an unplugged port in the status within 1 s, a late joiner
(`hybridd echo` in a third process) getting the last pose of a component
that no longer publishes, recovery after the replug, and SIGTERM: exit 0
within 1 s. Zenoh: peer mode, scouting off, tcp/127.0.0.1 on a free port.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import copy
import itertools
import json
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import uvloop
from e2e_helpers import (
    BASE,
    Probe,
    drain,
    free_tcp_port,
    hybridd_run,
    notify_listener,
    start_simulator,
    until,
)

from hybridd.cli import main as hybridd_main
from hybridd.config.emulated import emulated_config
from hybridd.config.toml_out import dumps
from hybridd.emulator.scenario import Scenario
from hybridd.output.payload import decode
from hybridd.recording.capture import read_capture

pytestmark = pytest.mark.e2e

SEED = 3
SIM_SECONDS = 60.0
COMPONENTS = ("head", "left_hand", "right_hand")
TOKENS = {
    f"{BASE}/@alive/daemon",
    f"{BASE}/@alive/worker1",
    *(f"{BASE}/@alive/worker1/{c}" for c in COMPONENTS),
}


async def run_command(*args: str) -> tuple[int, str]:
    """A command's exit status and output (stdout and stderr together)."""
    proc = await asyncio.create_subprocess_exec(
        sys.executable, *args, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT
    )
    text, _ = await asyncio.wait_for(proc.communicate(), 30)
    return int(proc.returncode or 0), text.decode()


def t0_ns_of(truth_path: Path) -> int:
    with open(truth_path) as fh:
        return int(json.loads(fh.readline())["t0_ns"])


def position_errors_mm(poses: list, t0_ns: int, part: str, scenario: Scenario) -> np.ndarray:
    t_s = np.array([(m.t_mono_ns - t0_ns) / 1e9 for m in poses])
    truth = scenario.body(t_s)[part][:, :3, 3]
    return np.linalg.norm(np.array([m.pos_m for m in poses]) - truth, axis=1) * 1e3


def test_daemon_end_to_end(tmp_path, capsys):
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"

    async def main() -> dict:
        sim = await start_simulator(
            tmp_path / "sim", "--seconds", str(SIM_SECONDS), "--seed", str(SEED)
        )
        cfg_path = tmp_path / "hybridd.toml"
        doc = emulated_config(sim.ports, listen=[endpoint], encoding="binary")
        doc.setdefault("service", {}).update(flight_recorder_s=3.0, dump_dir=str(tmp_path))
        cfg_path.write_text(dumps(doc))
        running = contextlib.AsyncExitStack()
        notify, messages = running.enter_context(notify_listener(tmp_path / "notify"))
        env = {**os.environ, "NOTIFY_SOCKET": str(tmp_path / "notify"), "WATCHDOG_USEC": "600000"}
        probe = Probe(endpoint)
        daemon = await running.enter_async_context(
            hybridd_run(tmp_path / "daemon.log", "--config", str(cfg_path), env=env)
        )
        out: dict = {}
        try:
            await until(lambda: "READY=1" in messages, 30, "READY=1")
            await until(lambda: probe.alive_now() == TOKENS, 5, "liveliness tokens")

            # rates and sequence numbers, over 3 s of streaming
            t_a = time.monotonic_ns()
            await asyncio.sleep(3.0)  # the measurement window itself, not a synchronisation
            t_b = time.monotonic_ns()
            window = {
                c: [m for m in probe.poses_of(c, t_a) if m.t_mono_ns < t_b] for c in COMPONENTS
            }
            out["rates"] = {c: len(v) / ((t_b - t_a) / 1e9) for c, v in window.items()}
            out["gaps"] = {
                c: sum(b.seq - a.seq - 1 for a, b in itertools.pairwise(v))
                for c, v in window.items()
            }
            out["window"] = window

            # queryables: latest poses, and the whole state with the configuration
            replies = list(probe.session.get(f"{BASE}/worker1/*/pose", timeout=2.0))
            out["pose_query"] = sorted(str(r.ok.key_expr) for r in replies if r.ok)
            (state,) = [r.ok for r in probe.session.get(f"{BASE}/state", timeout=2.0) if r.ok]
            out["state"] = json.loads(state.payload.to_bytes())
            # a hand's pose at an instant between two it published ([output]
            # pose_at_history_s: the last 2 s kept by default)
            a, b = next(  # two in a row (DROP may lose the odd sample in transit)
                (a, b)
                for a, b in itertools.pairwise(reversed(window["left_hand"]))
                if a.seq == b.seq + 1
            )[::-1]
            mid_ns = (a.t_mono_ns + b.t_mono_ns) // 2
            key = f"{BASE}/worker1/left_hand/pose_at"
            got = list(probe.session.get(f"{key}?t_ns={mid_ns}", timeout=2.0))
            out["pose_at"] = (a, b, mid_ns, [
                decode(r.ok.payload.to_bytes(), str(r.ok.key_expr)) if r.ok else
                r.err.payload.to_bytes() for r in got])  # fmt: skip

            # the operator's view, one answer and followed: healthy
            status_cmd = ("-m", "hybridd", "status", "--config", str(cfg_path), "--no-scouting")
            out["status"], out["status_json"], out["status_watch"] = await asyncio.gather(
                run_command(*status_cmd),
                run_command(*status_cmd, "--json"),
                run_command(*status_cmd, "--watch", "--seconds", "1.5"),
            )

            # SIGHUP reloads the file: a tighter head limit is taken live (the head's poses
            # flagged from then on, its track going on); a file that does not parse, or one
            # that changes what is read at start, changes nothing; the original, taken again
            original = cfg_path.read_text()

            async def reload(text: str, outcome: str) -> dict:
                n = probe.status_since(0)[-1]["reload"]["count"]
                cfg_path.write_text(text)
                t_hup = time.monotonic()
                daemon.send_signal(signal.SIGHUP)

                def reloaded() -> list[dict]:
                    return [d for d in probe.status_since(t_hup) if d["reload"]["count"] > n]

                await until(lambda: bool(reloaded()), 5, outcome)
                return reloaded()[0]

            tight = copy.deepcopy(doc)
            tight["object"][0]["fixture"]["accuracy_limit_mm"] = 0.001
            out["reload_tight"] = (await reload(dumps(tight), "applied"))["reload"]
            t_tight_ns = time.monotonic_ns()
            await until(lambda: len(probe.poses_of("head", t_tight_ns)) > 20, 5, "head poses")
            out["heads_tight"] = probe.poses_of("head", t_tight_ns)
            out["reload_bad"] = (await reload("[site\n", "refused"))["reload"]
            moved = copy.deepcopy(tight)
            moved["laser"][0]["baud"] = 460800
            out["reload_moved"] = (await reload(dumps(moved), "restart needed"))["reload"]
            out["status_moved"] = await run_command(*status_cmd, "--quiet")
            out["reload_back"] = (await reload(original, "applied"))["reload"]

            # SIGUSR1: the flight recorder's last 3 s written as a capture, said in the status
            t_dump = time.monotonic()
            daemon.send_signal(signal.SIGUSR1)
            await until(
                lambda: any(d["flight_recorder"]["dumps"] == 1 for d in probe.status_since(t_dump)),
                10,
                "the flight recorder's dump",
            )
            out["dump"] = probe.status_since(t_dump)[-1]["flight_recorder"]["last_dump"]

            # unplug the magnetic tracker: the status says so within 1 s
            t_unplug = time.monotonic()
            await sim.command("unplug magnetic")

            def unplugged() -> bool:
                return any(
                    d["ports"]["worker1/magnetic"]["state"] != "streaming"
                    for d in probe.status_since(t_unplug)
                )

            out["unplug_seen_s"] = await until(unplugged, 3, "the unplug in the status")
            out["status_unplugged"] = await run_command(*status_cmd, "--quiet")
            last_hand = probe.poses_of("left_hand")[-1]
            # a late joiner in another process gets the last left-hand pose from the cache
            echo = await asyncio.create_subprocess_exec(
                sys.executable, "-m", "hybridd", "echo", f"{BASE}/worker1/left_hand/pose",
                "--connect", endpoint, "--no-scouting", "--count", "1", "--seconds", "10",
                stdout=asyncio.subprocess.PIPE,
            )  # fmt: skip
            echo_out, _ = await asyncio.wait_for(echo.communicate(), 20)
            out["echo"] = echo_out.decode()
            out["last_hand_seq"] = last_hand.seq

            # replug: the port streams again and the hands come back
            await sim.command("replug magnetic")
            t_replug = time.monotonic()
            await until(
                lambda: any(
                    d["ports"]["worker1/magnetic"]["state"] == "streaming"
                    and d["ports"]["worker1/magnetic"]["reconnects"] >= 1
                    for d in probe.status_since(t_replug)
                ),
                10,
                "the magnetic port streaming again",
            )
            await until(
                lambda: probe.poses_of("left_hand")[-1].seq > last_hand.seq, 5, "hand poses again"
            )
            out["final_status"] = probe.status_since(0)[-1]

            # SIGTERM: exit 0 within 1 s, tokens gone, STOPPING=1 sent
            t_term = time.monotonic()
            daemon.send_signal(signal.SIGTERM)
            out["rc"] = await asyncio.wait_for(daemon.wait(), 10)
            out["exit_s"] = time.monotonic() - t_term
            await until(lambda: probe.alive_now() == set(), 3, "liveliness tokens to disappear")
            drain(notify, messages)
            out["notify"] = messages
            out["t0_ns"] = t0_ns_of(sim.truth_path)
        finally:
            await running.aclose()  # the daemon killed if the test failed before stopping it
            probe.close()
            await sim.stop()
        return out

    out = uvloop.run(main())
    daemon_log = (tmp_path / "daemon.log").read_text()
    assert "Traceback" not in daemon_log, daemon_log

    # systemd protocol
    assert out["notify"].count("WATCHDOG=1") >= 5, out["notify"]
    assert "STOPPING=1" in out["notify"], (out["notify"][-6:], out["rc"], out["exit_s"])

    # rates: hands every 3 slots of 5 ms; the head at each reference reading and laser cycle
    rates = out["rates"]
    assert rates["left_hand"] == pytest.approx(200 / 3, rel=0.1), rates
    assert rates["right_hand"] == pytest.approx(200 / 3, rel=0.1), rates
    assert 60 < rates["head"] < 115, rates
    for c, gaps in out["gaps"].items():
        # congestion control DROP: a starved host loses the odd sample (2 of 231 seen),
        # a systematic loss is many more
        assert gaps <= 0.01 * len(out["window"][c]), (c, gaps)

    # accuracy, loose: the fusion is tuned elsewhere
    scenario = Scenario("default", seconds=SIM_SECONDS, seed=SEED, receivers=3)
    for comp, part, bound_mm in (("head", "fixture", 20), ("left_hand", "rx2", 30)):
        seen = [m for m in out["window"][comp] if m.source == "laser"]
        assert len(seen) > 50, comp
        err = position_errors_mm(seen, out["t0_ns"], part, scenario)
        assert np.median(err) < bound_mm, (comp, np.median(err))

    # queryables
    assert out["pose_query"] == [f"{BASE}/worker1/{c}/pose" for c in sorted(COMPONENTS)]
    state = out["state"]
    assert state["config"]["object"][0]["magnetic"]["addresses"] == [1, 2, 3]
    assert set(state["poses"]["worker1"]) == set(COMPONENTS)
    a, b, mid_ns, (between,) = out["pose_at"]
    assert not isinstance(between, bytes), between  # a pose, not an error reply
    assert (between.component, between.t_mono_ns, between.seq) == ("left_hand", mid_ns, 0)
    halfway = (np.array(a.pos_m) + np.array(b.pos_m)) / 2  # linear between the two
    assert np.allclose(between.pos_m, halfway, atol=1e-6), (between.pos_m, halfway)
    assert state["status"]["ports"]["laser"]["state"] == "streaming"

    # hybridd status: healthy while streaming (exit 0), the unplugged port named (exit 3)
    rc, text = out["status"]
    assert rc == 0 and "healthy" in text, text
    for name in ("laser", "worker1/magnetic", "worker1/left_hand", "worker1/head"):
        assert name in text, (name, text)
    rc, text = out["status_json"]
    assert rc == 0 and json.loads(text.splitlines()[0])["ports"]["laser"]["state"] == "streaming"
    rc, text = out["status_watch"]  # not a terminal: a line a status, as a log
    assert (
        rc == 0
        and text.splitlines()
        and all(line.endswith("shopfloor: healthy") for line in text.splitlines())
    ), text
    rc, text = out["status_unplugged"]
    assert rc == 3 and "port worker1/magnetic:" in text, text
    assert "port laser" not in text, text

    # reloads: the limits taken live, the rest refused whole, the daemon running on
    assert out["reload_tight"] == {"count": 1, "applied": 1, "last": "applied", "problems": []}
    assert not any(m.accuracy_ok for m in out["heads_tight"])  # 0.001 mm: none is within it
    bad = out["reload_bad"]
    assert bad["last"] == "refused" and bad["applied"] == 1
    assert any("hybridd.toml:" in p for p in bad["problems"]), bad
    moved = out["reload_moved"]
    assert moved["last"] == "restart needed" and moved["problems"] == [
        "needs a restart: laser[0].baud"
    ]
    rc, text = out["status_moved"]
    assert (
        rc == 3
        and "the last reload not applied, running on as before: needs a restart: laser[0].baud"
        in text
    ), text
    assert out["reload_back"]["last"] == "applied" and out["reload_back"]["applied"] == 2
    # systemd told of each: RELOADING=1 (with the monotonic clock), then READY=1 again
    lines = out["notify"]
    at = [i for i, m in enumerate(lines) if m == "RELOADING=1"]
    assert len(at) == 4 and all(lines[i + 1].startswith("MONOTONIC_USEC=") for i in at)
    assert "READY=1" in lines[at[-1] + 2 :], lines[at[-1] :][:4]
    assert "reload applied: object[0].fixture.accuracy_limit_mm" in daemon_log

    # unplug seen within 1 s; the late joiner got the cached last pose
    assert out["unplug_seen_s"] < 1.0
    echoed = json.loads(out["echo"].splitlines()[0])
    assert echoed["component"] == "left_hand" and echoed["seq"] == out["last_hand_seq"]

    final = out["final_status"]
    assert final["queue"]["dropped"] == 0 and final["tracker"]["errors"] == 0
    assert final["ports"]["worker1/magnetic"]["reconnects"] >= 1
    # the collector's pauses are reported (the start-up heap is frozen out of its way)
    assert final["cpu"]["gc_collections"] >= 0 and final["cpu"]["gc_max_pause_ms"] >= 0.0
    # the UTC offset the daemon stamps with is this host's (the wall clock did not step)
    assert final["utc"]["steps"] == 0 and final["utc"]["last_step_ms"] is None
    assert abs(final["utc"]["offset_ns"] - (time.time_ns() - time.monotonic_ns())) < 1e6

    assert out["rc"] == 0
    assert out["exit_s"] < 1.0, out["exit_s"]

    # the flight recorder's dump: a capture of the 3 s before SIGUSR1, which replays
    header, stream = read_capture(out["dump"])
    events = list(stream)
    kinds = collections.Counter(e["type"] for e in events)
    assert "[site]" in header["config"] and isinstance(header["utc_offset_ns"], int)
    assert kinds["laser"] > 100 and kinds["magnetic"] > 400 and kinds["pose"] > 500, kinds
    assert kinds["bytes"] > 100, kinds  # the wire too
    span_s = np.ptp([e["t_rx_ns"] for e in events if e["type"] == "magnetic"]) / 1e9
    assert span_s <= 3.1, span_s  # the window, and nothing older
    # its bytes decode as live: the port's start-up exchange is kept in front of the window
    capsys.readouterr()
    assert hybridd_main(["decode", out["dump"], "--port", "worker1/magnetic"]) == 0
    decoded = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    fed = sum(1 for d in decoded if d.get("fed"))
    assert any(d["type"] == "Sent" for d in decoded)  # the start-up's commands
    assert fed >= 0.95 * kinds["magnetic"], (fed, kinds["magnetic"])
    assert hybridd_main(["replay", out["dump"], "--out", str(tmp_path / "dump_poses.jsonl")]) == 0
    replayed = (tmp_path / "dump_poses.jsonl").read_text().splitlines()
    assert len(replayed) > 300  # its poses, from a fresh estimator
