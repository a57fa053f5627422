"""End to end, objects joining and leaving a running daemon: the emulator with two workers on
ptys, `hybridd run --record` started with the first worker only, a subscriber in another
process. A reload adds the second worker (their port opened, their poses and liveliness
tokens appear); another removes the first (their tokens go, their port is stopped); the
second worker's track carries on through it, and the recording replays with `--check`, 0
different, the objects joining and leaving where they did live."""

from __future__ import annotations

import asyncio
import copy
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import uvloop
from e2e_helpers import (
    BASE,
    Probe,
    free_tcp_port,
    hybridd_run,
    replay_checked,
    start_simulator,
    until,
)

from hybridd.config.emulated import emulated_config
from hybridd.config.toml_out import dumps
from hybridd.recording.capture import read_capture

pytestmark = pytest.mark.e2e

COMPONENTS = ("head", "left_hand", "right_hand")


def tokens_of(obj: str) -> set[str]:
    return {f"{BASE}/@alive/{obj}", *(f"{BASE}/@alive/{obj}/{c}" for c in COMPONENTS)}


def test_objects_join_and_leave_a_running_daemon(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    capture = tmp_path / "session.jsonl"

    async def main() -> dict:
        sim = await start_simulator(
            tmp_path / "sim", "--workers", "2", "--seconds", "60", "--seed", "5"
        )
        both = emulated_config(sim.ports, listen=[endpoint])
        first = copy.deepcopy(both)
        first["object"] = first["object"][:1]
        cfg = tmp_path / "hybridd.toml"
        cfg.write_text(dumps(first))
        probe = Probe(endpoint)
        out: dict = {}
        try:
            async with hybridd_run(tmp_path / "daemon.log", "--config", str(cfg),
                                   "--record", str(capture)) as daemon:  # fmt: skip

                async def reload(doc: dict) -> tuple[float, dict]:
                    n = max([d["reload"]["count"] for d in probe.status_since(0)], default=0)
                    cfg.write_text(dumps(doc))
                    t_s = time.monotonic()
                    daemon.send_signal(signal.SIGHUP)

                    def done() -> list[dict]:
                        return [d for d in probe.status_since(t_s) if d["reload"]["count"] > n
                                and d["reload"]["last"] != "applying"]  # fmt: skip

                    await until(lambda: bool(done()), 10.0, "the reload taken")
                    return t_s, done()[0]

                await until(lambda: probe.poses_of("head", obj="worker1"), 60.0, "worker1")
                await until(lambda: probe.status_since(0), 5.0, "a status")
                out["alive_before"] = probe.alive_now()
                t_add, out["added"] = await reload(both)
                t_add_ns = int(t_add * 1e9)
                # their hands: their magnetic tracker's port opened and streaming
                await until(lambda: len(probe.poses_of("left_hand", t_add_ns, "worker2")) > 30,
                            20.0, "worker2's hands")  # fmt: skip
                await until(lambda: tokens_of("worker2") <= probe.alive_now(), 5.0, "tokens")
                out["alive_both"] = probe.alive_now()
                second = copy.deepcopy(both)
                second["object"] = second["object"][1:]
                t_rm, out["removed"] = await reload(second)
                await until(lambda: not tokens_of("worker1") & probe.alive_now(), 5.0,
                            "worker1's tokens gone")  # fmt: skip
                out["alive_after"] = probe.alive_now()
                t_rm_ns = int(t_rm * 1e9)
                await until(lambda: len(probe.poses_of("head", t_rm_ns, "worker2")) > 60, 10.0,
                            "worker2 after worker1 left")  # fmt: skip
                out["status_after"] = probe.status_since(t_rm + 1.0) or probe.status_since(t_rm)
                out["worker1_late"] = probe.poses_of("head", t_rm_ns + 500_000_000, "worker1")
                out["worker2_heads"] = probe.poses_of("head", 0, "worker2")
                daemon.send_signal(signal.SIGTERM)
                out["rc"] = await asyncio.wait_for(daemon.wait(), 10.0)
        finally:
            probe.close()
            await sim.stop()
        return out

    out = uvloop.run(main())
    assert out["rc"] == 0
    log = (tmp_path / "daemon.log").read_text()
    assert "reload applied: worker2 added" in log and "reload applied: worker1 removed" in log
    assert out["added"]["reload"]["last"] == "applied"
    assert out["removed"]["reload"] == {"count": 2, "applied": 2, "last": "applied",
                                        "problems": []}  # fmt: skip
    # liveliness: worker2 joins, worker1 leaves, the daemon's own token throughout
    assert tokens_of("worker1") <= out["alive_before"] and not tokens_of("worker2") & out[
        "alive_before"]  # fmt: skip
    assert tokens_of("worker1") | tokens_of("worker2") <= out["alive_both"]
    assert tokens_of("worker2") <= out["alive_after"] and f"{BASE}/@alive/daemon" in out[
        "alive_after"]  # fmt: skip
    # the status: worker1 and their port gone, worker2 with theirs, nothing lost
    status = out["status_after"][-1]
    assert set(status["objects"]) == {"worker2"}
    assert sorted(status["ports"]) == ["laser", "worker2/magnetic"]
    assert status["ports"]["worker2/magnetic"]["state"] == "streaming"
    assert status["queue"]["dropped"] == 0 and status["tracker"]["errors"] == 0
    assert not out["worker1_late"]  # no worker1 pose after they left
    # worker2's head: its sequence numbers without a gap from its first pose, and no pause in
    # its stamps as worker1 left (the reload did not touch its track)
    heads = out["worker2_heads"]
    seqs = [m.seq for m in heads]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    gaps_ms = np.diff([m.t_mono_ns for m in heads]) / 1e6
    assert gaps_ms.max() < 100.0, gaps_ms.max()

    # the recording: two `config` events, and the replay follows them
    _, events = read_capture(capture)
    events = list(events)
    at = [i for i, e in enumerate(events) if e["type"] == "config"]
    assert len(at) == 2
    objects_between = {e["object"] for e in events[at[0] : at[1]] if e["type"] == "pose"}
    assert objects_between == {"worker1", "worker2"}
    assert {e["object"] for e in events[: at[0]] if e["type"] == "pose"} == {"worker1"}
    assert {e["object"] for e in events[at[1] :] if e["type"] == "pose"} == {"worker2"}
    replayed, poses = replay_checked(capture, tmp_path / "poses.jsonl")
    assert replayed.returncode == 0, replayed.stderr
    assert " 0 different" in replayed.stderr and "2 reload(s) taken" in replayed.stderr
    assert len(poses) == sum(e["type"] == "pose" for e in events)
    # the bytes of the port that joined later decode with its own settings
    dec = subprocess.run(
        [sys.executable, "-m", "hybridd", "decode", str(capture), "--port", "worker2/magnetic"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert dec.returncode == 0, dec.stderr
    assert sum('"fed": true' in line for line in dec.stdout.splitlines()) > 100
