"""The systemd unit: what it must say, and systemd's own verdict where systemd-analyze exists."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

UNIT = Path(__file__).resolve().parents[1] / "systemd" / "hybridd.service"


def _service() -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    section = ""
    for raw in UNIT.read_text().splitlines():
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
    # real-time scheduling set by systemd; the daemon itself still may not raise it
    assert s["Service.CPUSchedulingPolicy"] == ["rr"] and s["Service.RestrictRealtime"] == ["yes"]
    assert 1 <= int(s["Service.CPUSchedulingPriority"][0]) <= 49  # below the kernel's threads


def _local_unit(tmp_path: Path) -> Path:
    """The unit with ExecStart pointing at this environment's hybridd (verify checks it)."""
    exe = Path(sys.executable).parent / "hybridd"
    unit = tmp_path / "hybridd.service"
    unit.write_text(UNIT.read_text().replace("/opt/hybridd/bin/hybridd", str(exe)))
    return unit


needs_systemd = pytest.mark.skipif(
    shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed"
)


@needs_systemd
def test_systemd_analyze_verify_is_clean(tmp_path):
    out = subprocess.run(
        ["systemd-analyze", "verify", str(_local_unit(tmp_path))],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0 and out.stderr.strip() == "", out.stderr


@needs_systemd
def test_systemd_analyze_security_exposure_at_most_2(tmp_path):
    out = subprocess.run(
        ["systemd-analyze", "security", "--offline=yes", str(_local_unit(tmp_path))],
        capture_output=True,
        text=True,
        timeout=60,
    )
    m = re.search(r"Overall exposure level for \S+: (\d+\.\d+)", out.stdout + out.stderr)
    assert m, out.stdout + out.stderr
    assert float(m.group(1)) <= 2.0, out.stdout
