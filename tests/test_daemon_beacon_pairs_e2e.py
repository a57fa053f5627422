"""End to end, two beacon pairs: the emulator with two laser controllers on ptys, `hybridd run`
reading three ports, and the head laser-tracked as the worker walks from one pair's stretch
into the other's (the capture's poses held against the ground truth by `hybridd evaluate`)."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pytest
import uvloop
from e2e_helpers import record_emulated_session

from hybridd.emulator.beacons import OVERLAP_M, SPLIT_X_M
from hybridd.evaluation.truth import scenario_for

pytestmark = pytest.mark.e2e

# the worker reaches the second pair's own stretch (x > 42 m) 14.5 s into the default
# scenario (seed 1) and is at x = 48 m by 19 s
UNTIL_S = 19.0


def test_the_daemon_tracks_the_head_across_two_beacon_pairs(tmp_path):
    capture = tmp_path / "session.jsonl"  # what record_emulated_session writes
    rc, truth = uvloop.run(record_emulated_session(
        tmp_path, ["--seconds", "40", "--seed", "1", "--beacon-pairs", "2"],
        lambda sim: time.monotonic_ns() > sim.t0_ns + int(UNTIL_S * 1e9), UNTIL_S + 10.0,
        "the walk",
    ))  # fmt: skip
    assert rc == 0
    errors = tmp_path / "errors.jsonl"
    ev = subprocess.run(
        [sys.executable, "-m", "hybridd", "evaluate", str(capture), "--truth", str(truth),
         "--errors", str(errors), "--json", "-"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert ev.returncode == 0, ev.stderr
    with open(truth) as fh:
        header = json.loads(fh.readline())
    assert [p["name"] for p in header["beacon_pairs"]] == ["laser", "laser2"]
    scenario = scenario_for(header)
    head = [d for d in map(json.loads, errors.read_text().splitlines()) if d["component"] == "head"]
    t_s = np.array([(d["t_ns"] - header["t0_ns"]) / 1e9 for d in head])
    x = scenario.body(t_s)["fixture"][:, 0, 3]
    visible = scenario.pt_status(t_s).tolist()
    visible = np.array([s == ["V", "V", "V"] for s in visible])
    err = np.array([d["pos_err_mm"] for d in head])
    group = np.array([d["group"] for d in head])
    for name, m in (("first", x < SPLIT_X_M - OVERLAP_M / 2),
                    ("second", x > SPLIT_X_M + OVERLAP_M / 2)):  # fmt: skip
        m &= visible & (t_s > 2.0)  # the daemon's first second: the filters settle
        assert m.sum() > 200, name
        # the laser on both stretches (a poses' few percent bridged would be a laser port read
        # late on a loaded machine: more than 50 ms behind the magnetic readings)
        assert (group[m] == "laser").mean() > 0.98, name
        assert np.sqrt(np.mean(err[m] ** 2)) < 3.0, name
