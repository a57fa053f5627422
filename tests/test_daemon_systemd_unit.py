"""The systemd unit: what it must say, and systemd's own verdict where systemd-analyze exists."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

UNIT = Path(__file__).resolve().parents[1] / "systemd" / "hybridd.service"
REALTIME = UNIT.parent / "hybridd.service.d" / "realtime.conf"


def _service(path: Path = UNIT) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    section = ""
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("["):
            section = line.strip("[]")
            continue
        key, _, value = line.partition("=")
        out.setdefault(f"{section}.{key}", []).append(value)
    return out


def test_the_unit_says_what_the_issue_asks():
    s = _service()
    assert s["Service.Type"] == ["notify"]
    assert s["Service.WatchdogSec"] and s["Service.Restart"] == ["on-failure"]
    assert s["Service.DynamicUser"] == ["yes"] and s["Service.SupplementaryGroups"] == ["dialout"]
    assert s["Service.ProtectSystem"] == ["strict"] and s["Service.PrivateTmp"] == ["yes"]
    assert s["Service.NoNewPrivileges"] == ["yes"] and s["Service.CapabilityBoundingSet"] == [""]
    assert {"char-ttyUSB rw", "char-ttyACM rw"} <= set(s["Service.DeviceAllow"])
    assert s["Service.RestartPreventExitStatus"] == ["2"]  # a bad config is not retried
    assert "run --config /etc/hybridd/hybridd.toml" in s["Service.ExecStart"][0]
    assert s["Service.ExecReload"] == ["/bin/kill -HUP $MAINPID"]  # SIGHUP: the reload
    # real-time scheduling is an opt-in drop-in (a kernel may refuse it: the unit would not
    # start); the daemon itself may never raise it
    assert "Service.CPUSchedulingPolicy" not in s and s["Service.RestrictRealtime"] == ["yes"]
    rt = _service(REALTIME)
    assert rt["Service.CPUSchedulingPolicy"] == ["rr"]
    assert 1 <= int(rt["Service.CPUSchedulingPriority"][0]) <= 49  # below the kernel's threads


def _local_unit(tmp_path: Path, realtime: bool = False) -> Path:
    """The unit with ExecStart pointing at this environment's hybridd (verify checks it);
    `realtime`: with the drop-in's [Service] lines folded in, as systemd merges them."""
    exe = Path(sys.executable).parent / "hybridd"
    unit = tmp_path / "hybridd.service"
    text = UNIT.read_text().replace("/opt/hybridd/bin/hybridd", str(exe))
    if realtime:
        dropin = REALTIME.read_text().split("[Service]", 1)[1]
        text = text.replace("[Service]\n", "[Service]\n" + dropin.strip() + "\n", 1)
    unit.write_text(text)
    return unit


needs_systemd = pytest.mark.skipif(
    shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed"
)


@needs_systemd
@pytest.mark.parametrize("realtime", [False, True], ids=["unit", "with-realtime-drop-in"])
def test_systemd_analyze_verify_is_clean(tmp_path, realtime):
    out = subprocess.run(
        ["systemd-analyze", "verify", str(_local_unit(tmp_path, realtime))],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0 and out.stderr.strip() == "", out.stderr


@needs_systemd
@pytest.mark.parametrize("realtime", [False, True], ids=["unit", "with-realtime-drop-in"])
def test_systemd_analyze_security_exposure_at_most_2(tmp_path, realtime):
    out = subprocess.run(
        ["systemd-analyze", "security", "--offline=yes", str(_local_unit(tmp_path, realtime))],
        capture_output=True,
        text=True,
        timeout=60,
    )
    m = re.search(r"Overall exposure level for \S+: (\d+\.\d+)", out.stdout + out.stderr)
    assert m, out.stdout + out.stderr
    assert float(m.group(1)) <= 2.0, out.stdout
