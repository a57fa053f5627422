"""examples/safety_zone.py and examples/consumer.py: a robot consumer of the poses.

The payload reader beside the examples must read what hybridd encodes (both
encodings, every field); the monitor's clearance must take the error along
the line to the robot (not across it), and its states must slow the cell
for what it cannot trust near it, and stop it only for what is inside.
"""

from __future__ import annotations

import importlib.util
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hybridd.fusion.observations import PoseEstimate
from hybridd.output.payload import encode, message_of

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
UTC = 1_780_000_000_000_000_000


def _example(name: str):
    if str(EXAMPLES) not in sys.path:  # as when run as a script: consumer.py beside it
        sys.path.insert(0, str(EXAMPLES))
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def _estimate(pos, cov_pos, source="laser", ok=True, t_ns=5_000_000_000) -> PoseEstimate:
    cov = np.zeros((6, 6))
    cov[:3, :3] = np.eye(3) * 1e-4
    cov[3:, 3:] = cov_pos
    cov[0, 4] = cov[4, 0] = 3e-7  # a cross term, to see it land where it belongs
    return PoseEstimate(
        "worker1", "left_hand", t_ns, np.eye(3), np.array(pos, float), np.array([0.1, 0, 0]),
        np.zeros(3), cov, source, 12.5 if source != "laser" else 0.0, ok,
    )  # fmt: skip


@pytest.mark.parametrize("enc", ["json", "binary"])
def test_the_payload_reader_reads_what_hybridd_encodes(enc):
    payload = _example("consumer")
    p = _estimate([20.5, 5.0, 1.0], np.diag([4e-6, 9e-6, 1e-6]), "bridged", ok=False)
    m = message_of(p, "shopfloor", 7, UTC)
    d = payload.decode(encode(m, enc))
    assert (d["seq"], d["t_mono_ns"], d["t_utc_ns"]) == (7, p.t_ns, p.t_ns + UTC)
    assert d["pos_m"] == m.pos_m and d["source"] == "bridged" and d["accuracy_ok"] is False
    assert d["bridged_ms"] == pytest.approx(12.5)
    np.testing.assert_allclose(d["cov"], p.cov.ravel(), rtol=1e-6, atol=1e-12)  # f32 binary
    np.testing.assert_allclose(d["vel_m_s"], [0.1, 0, 0], rtol=1e-6)


def _pose(pos, sd_along_x=0.01, sd_along_y=0.01, source="laser", ok=True, age_ms=5.0):
    cov = [0.0] * 36
    cov[21], cov[28], cov[35] = sd_along_x**2, sd_along_y**2, 1e-6
    t_utc = UTC - round(age_ms * 1e6)
    return {"pos_m": list(pos), "cov": cov, "source": source, "accuracy_ok": ok,
            "t_utc_ns": t_utc}  # fmt: skip


def test_the_clearance_takes_the_error_towards_the_robot():
    sz = _example("safety_zone")
    cell = sz.Cell(20.0, 5.0, 1.2)
    # 2 m east of the axis: 0.8 m beyond the reach, less 3 sigma along x
    c, beyond = sz.clearance_m(_pose([22.0, 5.0, 1.0], sd_along_x=0.05, sd_along_y=0.5), cell)
    assert beyond == pytest.approx(0.8) and c == pytest.approx(0.8 - 0.15)
    # the same errors 2 m north: now the large one is along the line
    c, _ = sz.clearance_m(_pose([20.0, 7.0, 1.0], sd_along_x=0.05, sd_along_y=0.5), cell)
    assert c == pytest.approx(0.8 - 1.5)


def test_the_clearance_reads_the_cross_term_of_the_position_block():
    """Diagonal from the robot, an error correlated along that diagonal: all of it counts."""
    sz = _example("safety_zone")
    cell = sz.Cell(0.0, 0.0, 1.0, k=1.0)
    pose = _pose([2.0, 2.0, 1.0])
    cov = pose["cov"]
    cov[21] = cov[28] = 0.04  # 0.2 m sd in x and in y ...
    cov[22] = cov[27] = 0.04  # ... fully correlated: 0.2 * sqrt(2) m along the diagonal
    c, beyond = sz.clearance_m(pose, cell)
    assert beyond == pytest.approx(2 * math.sqrt(2) - 1)
    assert c == pytest.approx(beyond - 0.2 * math.sqrt(2))
    cov[22] = cov[27] = -0.04  # anti-correlated: nothing along the diagonal
    assert sz.clearance_m(pose, cell)[0] == pytest.approx(beyond, abs=1e-9)


def test_the_cell_slows_for_what_it_cannot_trust_and_stops_for_what_is_inside():
    sz = _example("safety_zone")
    cell = sz.Cell(20.0, 5.0, 1.2, slow_margin_m=0.5, k=3.0, max_age_ms=100.0, watch_m=3.0)

    def state(**poses):
        return sz.assess(poses, UTC, cell)

    assert state() == (sz.SLOW, "", "nothing tracked yet")
    far = _pose([25.0, 5.0, 1.0])
    assert state(head=far)[0] == sz.CLEAR
    assert state(head=far, hand=_pose([21.6, 5.0, 1.0]))[:2] == (sz.SLOW, "hand")  # 0.37 m
    assert state(head=far, hand=_pose([21.0, 5.0, 1.0]))[:2] == (sz.STOP, "hand")  # inside
    # bridged out of the laser's sight: the error grows and the cell slows, then stops
    at = [22.5, 5.0, 1.0]  # 1.3 m beyond the reach
    assert state(hand=_pose(at, sd_along_x=0.01))[0] == sz.CLEAR
    assert state(hand=_pose(at, sd_along_x=0.3, source="bridged"))[0] == sz.SLOW
    assert state(hand=_pose(at, sd_along_x=0.5, source="bridged"))[0] == sz.STOP
    # untrusted or silent near the cell: slow; the same far away: ignored
    assert state(hand=_pose([23.0, 5.0, 1.0], ok=False))[0] == sz.SLOW
    assert state(hand=_pose([23.0, 5.0, 1.0], source="stale"))[0] == sz.SLOW
    old_hand = _pose([23.0, 5.0, 1.0], age_ms=250)
    assert "no pose for 250 ms" in state(hand=old_hand, head=_pose([25.0, 5.0, 1.0]))[2]
    fresh_far = _pose([25.0, 5.0, 1.0])
    assert state(hand=_pose([30.0, 5.0, 1.0], ok=False, age_ms=900), head=fresh_far)[0] == (
        sz.CLEAR
    )
    # nothing fresh from anyone: the tracker has gone quiet, and the cell slows
    assert state(head=_pose([25.0, 5.0, 1.0], age_ms=500))[:3:2] == (
        sz.SLOW, "no pose from the tracker for 500 ms")  # fmt: skip
    # the worst component decides
    verdict = state(a=_pose([23.0, 5.0, 1.0], ok=False), b=_pose([20.5, 5.0, 1.0]))
    assert verdict[:2] == (sz.STOP, "b")
    assert math.isclose(sz.clearance_m(_pose([20.0, 5.0, 1.0]), cell)[1], -1.2)


def test_the_latch_goes_up_at_once_and_down_only_after_the_hold():
    sz = _example("safety_zone")
    latch = sz.Latch(0.5)
    C, S, X = sz.CLEAR, sz.SLOW, sz.STOP
    seen = [C, S, C, S, C, C, C, X, S, S]
    t_s = [0.0, 0.1, 0.2, 0.3, 0.4, 0.8, 0.9, 1.0, 1.1, 1.7]
    got = [latch.step(state, t) for state, t in zip(seen, t_s, strict=True)]
    assert got == [C, S, S, S, S, S, C, X, X, S]
    # down one level at a time: SLOW held after STOP keeps the cell slow for its own hold
    latch = sz.Latch(0.5)
    seen = [X] + [S] * 30 + [C, C]
    t_s = [0.0] + [0.01 * k for k in range(1, 31)] + [0.5, 0.51]
    got = [latch.step(state, t) for state, t in zip(seen, t_s, strict=True)]
    assert got[-2:] == [X, S] and got[1:31] == [X] * 30


def test_the_monitor_runs_and_says_it_has_nothing_yet():
    """No daemon (nothing listens where it connects): one line, SLOW, and a clean exit."""
    out = subprocess.run(
        [sys.executable, str(EXAMPLES / "safety_zone.py"), "--robot", "20", "5", "--reach",
         "1.2", "--seconds", "0.3", "--no-scouting", "--connect", "tcp/127.0.0.1:9"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    (line,) = out.stdout.splitlines()
    assert line.endswith("SLOW  -: nothing tracked yet"), line
