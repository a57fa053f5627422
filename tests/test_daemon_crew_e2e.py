"""End to end, a crew: the emulator with three workers on ptys (one laser controller reporting
nine PTs, three magnetic trackers), `hybridd run` reading four ports and publishing every
worker's head and hands, a subscriber in another process, and `hybridd evaluate` holding each
worker's recorded poses against their own ground truth."""

from __future__ import annotations

import json
import subprocess
import sys
import time
import tomllib

import numpy as np
import pytest
import uvloop
from e2e_helpers import occluded, occluded_spans_s, record_emulated_session, start_simulator

pytestmark = pytest.mark.e2e

WORKERS = 3
RUN_S = 16.0
COMPONENTS = ("head", "left_hand", "right_hand")


def test_the_daemon_tracks_every_worker_of_a_crew(tmp_path):
    capture = tmp_path / "session.jsonl"  # what record_emulated_session writes
    rc, truth = uvloop.run(record_emulated_session(
        tmp_path, ["--seconds", "60", "--seed", "1", "--workers", str(WORKERS)],
        lambda sim: time.monotonic_ns() > sim.t0_ns + int(RUN_S * 1e9), RUN_S + 15.0,
        "the crew's session",
    ))  # fmt: skip
    assert rc == 0
    with open(truth) as fh:
        header = json.loads(fh.readline())
    assert [w["name"] for w in header["workers"]] == ["worker1", "worker2", "worker3"]
    assert header["laser"]["baud"] == 460800  # the crew's controller, as configured
    assert set(header["ports"]) == {"laser", "magnetic", "magnetic2", "magnetic3"}

    # every component of every worker published, at its receivers' rate
    stamps: dict[tuple[str, str], list[int]] = {}
    with open(capture) as fh:
        for line in fh:
            d = json.loads(line)
            if d.get("type") == "pose":
                stamps.setdefault((d["object"], d["component"]), []).append(d["t_ns"])
    want = {(f"worker{k}", c) for k in range(1, WORKERS + 1) for c in COMPONENTS}
    assert set(stamps) == want
    for key, t in stamps.items():
        span_s = (t[-1] - t[0]) / 1e9
        assert span_s > RUN_S - 8.0, key  # the daemon's start-up takes a few seconds
        # three receivers in 5 ms slots: each hand at 67 Hz; the head at least as often
        assert len(t) / span_s > 0.9 * 1e3 / (3 * 5.0), (key, len(t) / span_s)

    errors = tmp_path / "errors.jsonl"
    ev = subprocess.run(
        [sys.executable, "-m", "hybridd", "evaluate", str(capture), "--truth", str(truth),
         "--errors", str(errors), "--json", "-"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert ev.returncode == 0, ev.stderr
    doc = json.loads(ev.stdout)
    # each worker held against their own bodies (the emulator's crew prefixes)
    bodies = ("fixture", "rx2", "rx3")
    assert doc["bodies"] == {
        f"worker{k}/{c}": ("" if k == 1 else f"worker{k}/") + b
        for k in range(1, WORKERS + 1)
        for c, b in zip(COMPONENTS, bodies, strict=True)
    }
    # each worker's own occlusions (the header's), and 0.5 s after each: the reacquisition
    hidden = {w["name"]: occluded_spans_s(w) for w in header["workers"]}
    by_key: dict[tuple[str, str], list[float]] = {}
    metal_flags: list[bool] = []  # worker1's hands over the limit in the press's zone
    for d in map(json.loads, errors.read_text().splitlines()):
        key = (d["object"], d["component"])
        t_s = (d["t_ns"] - header["t0_ns"]) / 1e9
        settled = d["t_ns"] > stamps[key][0] + 3_000_000_000  # the filters' first 3 s
        in_sight = not occluded(t_s, hidden[d["object"]])
        if d["group"] == "laser" and settled and in_sight:
            by_key.setdefault(key, []).append(d["pos_err_mm"])
            in_zone = key[0] == "worker1" and key[1] != "head" and 14.0 < t_s < 16.0
            if in_zone and d["pos_err_mm"] > 10.0:
                metal_flags.append(d["accuracy_ok"])
    assert set(by_key) == want
    # the configuration marks the press's distortion zone: there the hands' flags are down
    # whenever they are over their 10 mm limit (unmarked, their covariance said 7 mm)
    assert len(metal_flags) > 20 and np.mean(metal_flags) < 0.1, metal_flags
    for (obj, comp), err in sorted(by_key.items()):
        rms = float(np.sqrt(np.mean(np.square(err))))
        # worker3 hides for 10 s from 10.4 s: after the daemon's start (4-6 s on a slow
        # host) and its filters' 3 s, 0.7 s of in-sight poses at 67 Hz are what is sure
        # to be left (1.0 s seen on a host slowed by a third)
        assert len(err) > 0.7 * 1e3 / 15.0, (obj, comp)
        # the fusion's figures with the laser in sight (head ~0.5 mm, hands ~8 mm); worker1
        # walks past the metal zone at 13-16 s, where the readings themselves are 15-20 mm
        # and 2-3 deg off (the hands' RMS 11-17 mm there), so the hands by their median
        if comp == "head":
            assert rms < 1.5, (obj, comp, rms)
        else:
            assert np.median(err) < 8.0 and rms < 25.0, (obj, comp, np.median(err), rms)


def test_simulate_writes_the_daemons_configuration_for_its_crew(tmp_path):
    cfg = tmp_path / "crew.toml"

    async def start_and_stop():
        sim = await start_simulator(
            tmp_path / "sim", "--workers", "2", "--seconds", "30", "--write-config", str(cfg)
        )
        await sim.stop()
        return sim

    sim = uvloop.run(start_and_stop())
    assert set(sim.ports) == {"laser", "magnetic", "magnetic2"}
    with open(sim.truth_path) as fh:
        header = json.loads(fh.readline())
    assert header["laser"]["baud"] == 460800 and header["laser"]["pt_ids"] == [1, 2, 3, 4, 5, 6]
    doc = tomllib.loads(cfg.read_text())
    assert [o["name"] for o in doc["object"]] == ["worker1", "worker2"]
    assert [o["magnetic"]["port"] for o in doc["object"]] == [
        sim.ports["magnetic"],
        sim.ports["magnetic2"],
    ]
    assert doc["laser"][0]["baud"] == 460800  # the emulator's, not the example file's 115200
    check = subprocess.run(
        [sys.executable, "-m", "hybridd", "check-config", str(cfg), "--allow-missing-ports"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert check.returncode == 0, check.stderr
    assert "2 object(s), 6 component(s)" in check.stdout
    assert ".baud" not in check.stderr  # 460800 carries six PTs: no warning (the ports are gone)
