"""A tracker unplugged when the service starts: READY=1 anyway, degraded, and it joins later.

All real: `hybridd simulate` on pseudo-terminals with its magnetic tracker
unplugged before the daemon starts, `hybridd run` as a child process with a
real NOTIFY_SOCKET. The daemon must not wait for the missing tracker for
ever (under systemd it would be killed after TimeoutStartSec and restarted,
over and over, taking every other object down with it): after
`[service] ready_timeout_s` it says READY=1 with the missing port named in
STATUS=, keeps retrying the port, and reports it streaming once it is back.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal

import pytest
import uvloop
from e2e_helpers import free_tcp_port, hybridd_run, notify_listener, start_simulator, until

from hybridd.config.emulated import emulated_config
from hybridd.config.toml_out import dumps

pytestmark = pytest.mark.e2e

READY_TIMEOUT_S = 2.0


def test_ready_without_an_unplugged_tracker_then_it_joins(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"

    async def main() -> dict:
        sim = await start_simulator(tmp_path / "sim", "--seconds", "40", "--seed", "2")
        # a port the floor does not have is named as such
        reply = await sim.command("unplug magnetc")
        assert reply["error"].startswith("unplug: unknown port 'magnetc', one of "), reply
        await sim.command("unplug magnetic")
        cfg = emulated_config(sim.ports, listen=[endpoint])
        cfg["service"] = {"ready_timeout_s": READY_TIMEOUT_S}
        cfg_path = tmp_path / "hybridd.toml"
        cfg_path.write_text(dumps(cfg))
        running = contextlib.AsyncExitStack()
        _, messages = running.enter_context(notify_listener(tmp_path / "notify"))
        env = {**os.environ, "NOTIFY_SOCKET": str(tmp_path / "notify")}
        daemon = await running.enter_async_context(
            hybridd_run(tmp_path / "daemon.log", "--config", str(cfg_path), env=env)
        )
        out: dict = {}
        try:
            await until(lambda: "READY=1" in messages, 30, "READY=1")
            i = messages.index("READY=1")
            # before the kernels load: time for their first compilation, and the ports'
            out["extend"] = [m for m in messages[:i] if m.startswith("EXTEND_TIMEOUT_USEC=")]
            out["ready_status"] = messages[i + 1] if i + 1 < len(messages) else ""
            # the periodic STATUS= keeps saying so while the tracker is away
            await until(lambda: any(m.startswith("STATUS=") for m in messages[i + 2 :]), 5,
                        "a STATUS= after READY=1")  # fmt: skip
            out["later_status"] = next(m for m in messages[i + 2 :] if m.startswith("STATUS="))
            await sim.command("replug magnetic")
            n_before = len(messages)
            await until(
                lambda: any(
                    m.startswith("STATUS=ports streaming 2/2") for m in messages[n_before:]
                ),
                15,
                "the replugged tracker streaming",
            )
            daemon.send_signal(signal.SIGTERM)
            out["rc"] = await asyncio.wait_for(daemon.wait(), 10)
        finally:
            await running.aclose()  # the daemon killed if the test failed before stopping it
            await sim.stop()
        return out

    out = uvloop.run(main())
    daemon_log = (tmp_path / "daemon.log").read_text()
    assert "Traceback" not in daemon_log, daemon_log
    status = out["ready_status"]
    assert status.startswith("STATUS=degraded (ports not streaming: worker1/magnetic"), status
    assert "ports streaming 1/2" in status, status
    assert "worker1: laser (awaiting-transmitter)" in status, status  # why no hands
    assert out["later_status"].startswith("STATUS=degraded (ports not streaming"), out
    assert "without everything" in daemon_log and "worker1/magnetic" in daemon_log
    assert out["rc"] == 0
    assert out["extend"] == [f"EXTEND_TIMEOUT_USEC={int((120.0 + READY_TIMEOUT_S) * 1e6)}"]
