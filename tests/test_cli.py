"""The `hybridd` command as a user runs it: real subprocesses, real files and ports."""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys

import pytest
import uvloop
from e2e_helpers import start_simulator

from hybridd.protocols.ascension import commands
from hybridd.protocols.ascension.device import AscensionDeviceProtocol
from hybridd.protocols.lbt1 import encode_pos


def hybridd(
    *args: str, stdin: bytes | None = None, timeout: float = 60, env: dict | None = None
) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hybridd", *args],
        input=stdin, capture_output=True, timeout=timeout,
        env=None if env is None else {**os.environ, **env},
    )  # fmt: skip


def _group_records() -> bytes:
    device = AscensionDeviceProtocol([1, 2])
    device.receive_data(commands.group_mode(True))
    for a in (1, 2):
        device.receive_data(commands.to_bird(a, commands.position_quaternion()))
    return b"".join(
        device.encode_record(a, (0.01 * a, -0.02, 0.03), (1.0, 0.0, 0.0, 0.0)) for a in (1, 2) * 5
    )


def test_decode_ascension_capture_to_json_lines(tmp_path):
    capture = tmp_path / "mag.bin"
    capture.write_bytes(b"\x01\x02garbage" + _group_records())
    out = hybridd("decode", "--protocol", "ascension", "--addresses", "1,2", str(capture))
    assert out.returncode == 0, out.stderr
    lines = [json.loads(x) for x in out.stdout.decode().splitlines()]
    assert len(lines) == 10
    assert [x["address"] for x in lines] == [1, 2] * 5
    assert lines[1]["pos_m"] == pytest.approx([0.02, -0.02, 0.03], abs=1e-4)
    assert lines[0]["type"] == "MagneticRecord"
    assert "discarded_bytes=" in out.stderr.decode()


def test_decode_lbt1_from_stdin_counts_bad_sentences():
    good = encode_pos(7, 1000, [(1, "V", (1.0, 2.0, 3.0)), (2, "N", None)])
    bad = good.replace(b"1000", b"1001")  # CRC no longer matches
    out = hybridd("decode", "--protocol", "lbt1", "-", stdin=good + bad + good)
    assert out.returncode == 0
    lines = [json.loads(x) for x in out.stdout.decode().splitlines()]
    assert [x["seq"] for x in lines] == [7, 7]
    assert lines[0]["fixes"][0]["pos_m"] == pytest.approx([1.0, 2.0, 3.0])
    assert "crc_errors=1" in out.stderr.decode()


def test_decode_missing_file_is_a_clear_error(tmp_path):
    out = hybridd("decode", "--protocol", "lbt1", str(tmp_path / "nope.bin"))
    assert out.returncode == 2
    assert "nope.bin" in out.stderr.decode()


@pytest.mark.e2e
def test_probe_identifies_both_emulated_devices(tmp_path):
    async def main():
        sim = await start_simulator(tmp_path, "--seconds", "30")
        results = {}
        for name, protocol in (("laser", "lbt1"), ("magnetic", "ascension")):
            proc = await asyncio.create_subprocess_exec(
                sys.executable,
                "-m",
                "hybridd",
                "probe",
                sim.ports[name],
                "--protocol",
                protocol,
                stdout=asyncio.subprocess.PIPE,
                stderr=asyncio.subprocess.PIPE,
            )
            out, err = await asyncio.wait_for(proc.communicate(), 30)
            results[name] = (proc.returncode, out.decode(), err.decode())
        await sim.stop()
        return results

    results = uvloop.run(main())
    rc, out, err = results["laser"]
    assert rc == 0, err
    info = json.loads(out)
    assert info["model"] == "LBT-1" and info["period_us"] == 22000
    rc, out, err = results["magnetic"]
    assert rc == 0, err
    info = json.loads(out)
    assert "MOTIONSTAR" in json.dumps(info)
    bits = info["bird_status_bits"]  # plain JSON, not a Python repr
    assert isinstance(bits, dict) and isinstance(bits["streaming"], bool), bits
    assert isinstance(bits["data_format"], str | int)


def test_probe_of_a_missing_port_exits_1_with_the_reason(tmp_path):
    out = hybridd("probe", str(tmp_path / "ttyNOPE"), "--protocol", "lbt1", "--timeout", "0.2")
    assert out.returncode == 1
    assert "ttyNOPE" in out.stderr.decode()


@pytest.mark.e2e
def test_demo_runs_the_shop_floor_and_stops_by_itself(tmp_path):
    out = hybridd("demo", "--seconds", "3", "--plain", "--no-scouting", "--beacon-pairs", "2",
                  timeout=60, env={"TMPDIR": str(tmp_path)})  # fmt: skip
    assert out.returncode == 0, out.stderr.decode()
    status = [json.loads(x) for x in out.stdout.decode().splitlines() if x.startswith("{")]
    assert status, out.stdout.decode()
    last = status[-1]
    for laser in ("laser", "laser2"):  # both beacon pairs' controllers
        assert last[laser]["state"] == "streaming" and last[laser]["records"] > 50, laser
    assert last["magnetic"]["state"] == "streaming" and last["magnetic"]["records"] > 150
    # the daemon ran in the demo: every component published, with its error against the truth
    comps = last["components"]
    assert set(comps) == {"worker1/head", "worker1/left_hand", "worker1/right_hand"}
    assert all(c["published"] > 20 and c["median_err_mm"] is not None for c in comps.values())
    assert all(c["placement"] == "placed" and c["pred_mm"] > 0 for c in comps.values())
    assert last["cpu_percent"] > 0
    assert list(tmp_path.iterdir()) == []  # its folder (configuration, ground truth) removed


def test_simulate_refuses_too_many_receivers():
    out = hybridd("simulate", "--receivers", "31", "--seconds", "1")
    assert out.returncode == 2
    assert "receivers" in out.stderr.decode()


def test_the_demos_view_says_what_an_unpublished_component_waits_for():
    """The live terminal view (rich) of a daemon that has seen nothing yet: every component
    of the emulated floor's worker waits for the laser, and the view says so."""
    from pathlib import Path

    from rich.console import Console

    from hybridd.cli.demo import Truth, _view
    from hybridd.config.load import load_config
    from hybridd.daemon.app import Daemon

    example = Path(__file__).resolve().parents[1] / "config" / "hybridd.example.toml"
    daemon = Daemon(load_config(example, ports_must_exist=False))
    console = Console(record=True, width=200)
    console.print(_view(daemon, Truth(None, {}), 0, example, False))  # type: ignore[arg-type]
    text = console.export_text()
    for comp in ("head", "left_hand", "right_hand"):
        row = next(line for line in text.splitlines() if f"worker1/{comp}" in line)
        assert "awaiting-laser" in row, row
    assert "ports" in text and "worker1/magnetic" in text


def test_simulate_writes_a_configuration_that_works_from_anywhere(tmp_path):
    """`--dir` given relative: the configuration names the ports' links absolutely (the links,
    not the ptys behind them), so `check-config` and `run` find them from any directory."""
    out = subprocess.run(
        [sys.executable, "-m", "hybridd", "simulate", "--seconds", "1", "--dir", "sim",
         "--write-config", "floor.toml"],
        capture_output=True, text=True, timeout=60, cwd=tmp_path,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    info = json.loads(out.stdout.splitlines()[0])
    assert info["ports"]["laser"] == str(tmp_path / "sim" / "laser")
    assert info["truth"] == str(tmp_path / "sim" / "truth.jsonl")  # absolute as well
    text = (tmp_path / "floor.toml").read_text()
    assert f'port = "{tmp_path / "sim" / "magnetic"}"' in text
