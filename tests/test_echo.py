"""`hybridd echo`'s line format and the avatar example's decoding and drawing (no network).

The processes themselves run against a live daemon in tests/test_daemon_e2e.py
(echo as the late joiner); here the parts that turn samples into text.
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hybridd.cli.echo import line_of
from hybridd.fusion.observations import PoseEstimate
from hybridd.output.payload import encode, message_of

KEY = "hybridd/shopfloor/worker1/{}/pose"


def _message(component: str, p: list[float], source: str = "laser", ok: bool = True):
    est = PoseEstimate(
        object="worker1",
        component=component,
        t_ns=10**12,
        R_world=np.eye(3),
        p_world_m=np.array(p),
        v_world_m_s=np.zeros(3),
        w_world_rad_s=np.zeros(3),
        cov=np.eye(6) * 1e-6,
        source=source,  # type: ignore[arg-type]
        bridged_ms=0.0,
        accuracy_ok=ok,
    )
    return message_of(est, "shopfloor", 7, 0)


def test_echo_prints_binary_poses_decoded_with_their_key():
    m = _message("left_hand", [1.0, 2.0, 0.9])
    line = json.loads(line_of(KEY.format("left_hand"), encode(m, "binary")))
    assert line["key"] == KEY.format("left_hand")
    assert (line["object"], line["component"], line["seq"]) == ("worker1", "left_hand", 7)
    assert line["pos_m"] == [1.0, 2.0, 0.9] and line["source"] == "laser"


def test_echo_prints_json_documents_and_skips_garbage():
    status = json.dumps({"v": 1, "site": "shopfloor", "ports": {}}).encode()
    assert json.loads(line_of("hybridd/shopfloor/status", status))["site"] == "shopfloor"
    assert line_of("x/y", b"\x07\x00garbage") is None


def _avatar():
    examples = Path(__file__).resolve().parents[1] / "examples"
    if str(examples) not in sys.path:  # as when run as a script: consumer.py beside it
        sys.path.insert(0, str(examples))
    path = examples / "avatar.py"
    spec = importlib.util.spec_from_file_location("avatar", path)
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_avatar_reads_both_encodings_and_draws_head_and_hands():
    avatar = _avatar()
    parts = {}
    for comp, p, enc in (
        ("head", [10.0, 5.0, 1.8], "json"),
        ("left_hand", [10.1, 5.3, 0.9], "binary"),
        ("right_hand", [10.1, 4.7, 0.9], "json"),
    ):
        parts[comp] = avatar.decode(encode(_message(comp, p), enc))
    assert parts["left_hand"]["pos_m"] == [10.1, 5.3, 0.9]
    frame = avatar.render(parts)
    top = frame.split("side view")[0]
    assert top.count("H") == 1 and top.count("L") == 1 and top.count("R") == 1
    rows = top.splitlines()
    grid = [r for r in rows if r.startswith("  |")]
    row_of = {c: next(i for i, r in enumerate(grid) if c in r) for c in "HLR"}
    assert row_of["L"] < row_of["H"] < row_of["R"]  # +y is up in the top view
    assert "right_hand: (  10.100,    4.700,  0.900) m  laser" in frame
    assert "over its accuracy limit" not in frame


@pytest.mark.parametrize("enc", ["json", "binary"])
def test_the_avatar_draws_a_hand_over_its_limit_in_lower_case(enc):
    avatar = _avatar()
    parts = {
        "head": avatar.decode(encode(_message("head", [10.0, 5.0, 1.8]), enc)),
        "left_hand": avatar.decode(encode(_message("left_hand", [10.1, 5.3, 0.9], ok=False), enc)),
    }
    assert parts["left_hand"]["accuracy_ok"] is False and parts["head"]["accuracy_ok"] is True
    frame = avatar.render(parts)
    top = frame.split("side view")[0]
    assert top.count("l") == 1 and "L" not in top and top.count("H") == 1
    line = next(x for x in frame.splitlines() if "left_hand:" in x)
    assert line.endswith("over its accuracy limit"), line


def test_echo_at_says_why_when_nothing_answers():
    """No daemon (nothing listens on the port it connects to): exit 1, with the reason."""
    out = subprocess.run(
        [sys.executable, "-m", "hybridd", "echo", "--at", "123", "--seconds", "0.5",
         "--no-scouting", "--connect", "tcp/127.0.0.1:9"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 1 and out.stdout == ""
    assert "no pose_at queryable answered hybridd/**/pose_at within 0.5 s" in out.stderr
