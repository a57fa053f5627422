"""Shared parts of the end-to-end tests: the emulator as a real subprocess, real ports.

Nothing here is a mock: `hybridd simulate` runs as a child process on
pseudo-terminals, and the ports are read with the production transport.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from hybridd.config.emulated import emulated_config
from hybridd.config.toml_out import dumps
from hybridd.drivers import DriverOptions, make_driver
from hybridd.emulator.truth import read_truth
from hybridd.output.payload import decode
from hybridd.transport.serial_port import PortSettings, SerialPort


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


BASE = "hybridd/shopfloor"  # the emulated configuration's key prefix and site


def loopback_session(endpoint: str):
    """A Zenoh peer session connected to `endpoint` only (scouting off), as tests use them."""
    from hybridd.output.zenoh_config import loopback_peer

    return zenoh.open(loopback_peer(endpoint))


async def until(predicate: Callable[[], bool], timeout_s: float, what: str) -> float:
    """Wait for a condition (checked every 10 ms); the seconds it took. Fails on time-out."""
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(0.01)
    return time.monotonic() - t0


@contextlib.asynccontextmanager
async def hybridd_run(
    log_path: Path, *args: str, env: dict[str, str] | None = None
) -> AsyncIterator[asyncio.subprocess.Process]:
    """`hybridd run ARGS` as a child process, its output in `log_path`; killed on the way
    out if the test has not stopped it (a failure half way)."""
    with open(log_path, "wb") as log:
        daemon = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "hybridd", "run", *args, env=env, stdout=log, stderr=log
        )
        try:
            yield daemon
        finally:
            if daemon.returncode is None:
                daemon.kill()
                await daemon.wait()


def occluded_spans_s(scene: dict) -> list[tuple[float, float]]:
    """A truth header's (or one crew worker's) outages and partial occlusions, in seconds of
    the session, each to 0.5 s past its end: the reacquisition is the occlusion's doing."""
    return [(start, end + 0.5) for start, end, *_ in (*scene["outages"], *scene["partials"])]


def occluded(t_s: float, spans: list[tuple[float, float]]) -> bool:
    return any(start <= t_s < end for start, end in spans)


def replay_checked(capture: Path, out: Path) -> tuple[subprocess.CompletedProcess, list[dict]]:
    """`hybridd replay CAPTURE --check --out OUT` as a child process: it and the poses it
    wrote (one JSON document a line)."""
    proc = subprocess.run(
        [sys.executable, "-m", "hybridd", "replay", str(capture), "--check", "--out", str(out)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    return proc, [json.loads(x) for x in out.read_text().splitlines()] if out.exists() else []


def notify_socket(path: Path) -> socket.socket:
    """A datagram socket bound at `path`, as systemd binds NOTIFY_SOCKET."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(str(path))
    s.setblocking(False)
    return s


def drain(sock: socket.socket, into: list[str]) -> list[str]:
    """Every sd_notify line waiting on `sock`, appended to `into`."""
    with contextlib.suppress(BlockingIOError):
        while True:
            into.extend(sock.recv(4096).decode().split("\n"))
    return into


@contextlib.contextmanager
def notify_listener(path: Path) -> Iterator[tuple[socket.socket, list[str]]]:
    """A NOTIFY_SOCKET at `path` read on the running loop as datagrams come (its queue
    holds only ~10), with the list of every line so far; unbound on the way out."""
    sock = notify_socket(path)
    messages: list[str] = []
    loop = asyncio.get_running_loop()
    loop.add_reader(sock.fileno(), drain, sock, messages)
    try:
        yield sock, messages
    finally:
        loop.remove_reader(sock.fileno())
        sock.close()


@dataclass
class Simulator:
    """A running `hybridd simulate --control stdin` child."""

    proc: asyncio.subprocess.Process
    ports: dict[str, str]
    truth_path: Path
    t0_ns: int  # the scenario's start on the host's monotonic clock
    replies: list[dict[str, object]] = field(default_factory=list)

    async def command(self, line: str) -> dict[str, object]:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write((line + "\n").encode())
        await self.proc.stdin.drain()
        reply = json.loads(await asyncio.wait_for(self.proc.stdout.readline(), 5.0))
        self.replies.append(reply)
        return reply

    async def stop(self) -> list[dict[str, object]]:
        """Stop the emulator and return the ground truth it wrote."""
        if self.proc.returncode is None:  # it may have reached the end of its scenario
            with contextlib.suppress(BrokenPipeError, ConnectionResetError, RuntimeError, OSError):
                assert self.proc.stdin is not None
                self.proc.stdin.write(b"stop\n")
                await self.proc.stdin.drain()
        rc = await asyncio.wait_for(self.proc.wait(), 10.0)
        assert rc == 0, f"simulate exited {rc}"
        return read_truth(self.truth_path)


async def start_simulator(directory: Path, *args: str) -> Simulator:
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "hybridd",
        "simulate",
        "--dir",
        str(directory),
        "--control",
        "stdin",
        *args,
        stdin=asyncio.subprocess.PIPE,
        stdout=asyncio.subprocess.PIPE,
    )
    assert proc.stdout is not None
    line = await asyncio.wait_for(proc.stdout.readline(), 20.0)
    info = json.loads(line)
    return Simulator(proc, info["ports"], Path(info["truth"]), int(info["t0_ns"]))


@dataclass
class Reader:
    """One production SerialPort and everything it delivered."""

    port: SerialPort
    events: list[object] = field(default_factory=list)
    states: list[tuple[float, str]] = field(default_factory=list)
    task: asyncio.Task[None] | None = None

    def start(self) -> None:
        self.task = asyncio.create_task(self.port.run())

    async def stop(self) -> None:
        assert self.task is not None
        self.task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await self.task


def make_reader(name: str, url: str, opts: DriverOptions, silence_timeout_s: float = 1.0) -> Reader:
    driver = make_driver(opts)
    holder: list[Reader] = []

    def on_state(_name: str, state: str) -> None:
        holder[0].states.append((time.monotonic(), state))

    events: list[object] = []
    port = SerialPort(
        PortSettings(
            name=name, url=url, baudrate=opts.baudrate, silence_timeout_s=silence_timeout_s
        ),
        driver.decoder,
        driver.startup,
        events.append,
        shutdown=driver.shutdown,
        on_state=on_state,
    )
    reader = Reader(port, events)
    holder.append(reader)
    return reader


async def record_emulated_session(
    tmp_path: Path, sim_args: list[str], done: Callable[[Simulator], bool], timeout_s: float,
    what: str, during: Callable[[asyncio.subprocess.Process, Path], Awaitable[None]] | None = None,
) -> tuple[int, Path]:  # fmt: skip
    """The emulator (`simulate SIM_ARGS`) and `hybridd run --record tmp_path/session.jsonl`
    on its ports until `done(simulator)`, then SIGTERM: (the daemon's exit status, the
    ground-truth file). `during(daemon, config path)` runs first, if given. The daemon's
    output goes to tmp_path/daemon.log."""
    sim = await start_simulator(tmp_path / "sim", *sim_args)
    cfg = tmp_path / "hybridd.toml"
    cfg.write_text(dumps(emulated_config(sim.ports, listen=[f"tcp/127.0.0.1:{free_tcp_port()}"])))
    try:
        capture = str(tmp_path / "session.jsonl")
        async with hybridd_run(tmp_path / "daemon.log", "--config", str(cfg), "--record",
                               capture) as daemon:  # fmt: skip
            if during is not None:
                await during(daemon, cfg)
            await until(lambda: done(sim), timeout_s, what)
            daemon.send_signal(signal.SIGTERM)
            rc = await asyncio.wait_for(daemon.wait(), 10.0)
    finally:
        await sim.stop()
    return rc, sim.truth_path


class Probe:
    """The test's Zenoh subscriber (another process than the daemon)."""

    def __init__(self, endpoint: str) -> None:
        self.session = loopback_session(endpoint)
        self.lock = threading.Lock()
        self.poses: list[tuple[int, object]] = []  # (arrival monotonic ns, PoseMessage)
        self.status: list[tuple[float, dict]] = []  # (arrival monotonic s, document)
        self.alive: list[tuple[str, str]] = []  # (PUT|DELETE, key)
        s = self.session
        self._subs = [
            s.declare_subscriber(f"{BASE}/*/*/pose", self._on_pose),
            s.declare_subscriber(f"{BASE}/status", self._on_status),
            s.liveliness().declare_subscriber(f"{BASE}/@alive/**", self._on_alive, history=True),
        ]

    def _on_pose(self, sample: zenoh.Sample) -> None:
        m = decode(sample.payload.to_bytes(), str(sample.key_expr))
        with self.lock:
            self.poses.append((time.monotonic_ns(), m))

    def _on_status(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.status.append((time.monotonic(), json.loads(sample.payload.to_bytes())))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        kind = "PUT" if sample.kind == zenoh.SampleKind.PUT else "DELETE"
        with self.lock:
            self.alive.append((kind, str(sample.key_expr)))

    def alive_now(self) -> set[str]:
        live: set[str] = set()
        with self.lock:
            for kind, key in self.alive:
                (live.add if kind == "PUT" else live.discard)(key)
        return live

    def poses_of(self, component: str, since_ns: int = 0, obj: str | None = None) -> list:
        with self.lock:
            return [m for t, m in self.poses if m.component == component and t >= since_ns
                    and (obj is None or m.object == obj)]  # fmt: skip

    def status_since(self, t_s: float) -> list[dict]:
        with self.lock:
            return [d for t, d in self.status if t >= t_s]

    def close(self) -> None:
        self.session.close()
