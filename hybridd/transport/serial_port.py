"""One serial port, read for ever: open, start the device, stream, and reconnect.

The transport owns the port and the clock and never parses: every chunk is
stamped with `time.monotonic_ns()` the moment it arrives and handed to the
port's sans-I/O decoder, which back-dates each record by the wire time of the
bytes behind it. The device's start-up sequence (a generator of actions, see
`hybridd.protocols.actions`) is driven from here, so the same sequence runs
against a real device, a pseudo-terminal emulator or a test harness.

A port that vanishes (unplugged, `connection_lost`), goes silent (no data
record for `silence_timeout_s`) or fails its start-up is reported in
`stats`, closed and opened again with exponential back-off; the consumer
keeps running with whatever the other ports still deliver.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import serial
import serial_asyncio

from hybridd.protocols.actions import Await, FlushInput, Send, Sleep, Startup, StartupResult
from hybridd.records import DecoderCounters, LaserCycle, MagneticRecord
from hybridd.transport.stats import PortStats

log = logging.getLogger("hybridd.transport")


class Decoder(Protocol):
    """What the transport needs of a protocol's decoder."""

    counters: DecoderCounters

    def receive_data(self, data: bytes, t_rx_ns: int) -> None: ...

    def drain(self) -> list[object]: ...

    def reset(self) -> None: ...


@dataclass(frozen=True, slots=True)
class PortSettings:
    """How to open and supervise one port."""

    name: str  # a label for logs and status ("laser", "worker1-magnetic")
    url: str  # a device path (/dev/ttyUSB0, a pty) or a pyserial URL (socket://...)
    baudrate: int = 115200
    silence_timeout_s: float = 1.0
    backoff_min_s: float = 0.1
    backoff_max_s: float = 2.0


def source_of(event: object) -> str | None:
    """The rate-tracking source of a data record, or None for replies and errors."""
    if isinstance(event, MagneticRecord):
        return f"rx{event.address}"
    if isinstance(event, LaserCycle):
        return "laser"
    return None


class _LineProtocol(asyncio.Protocol):
    """pyserial-asyncio protocol: stamps chunks and hands them to the port."""

    def __init__(self, port: SerialPort) -> None:
        self._port = port
        self.lost: asyncio.Future[Exception | None] = asyncio.get_running_loop().create_future()

    def data_received(self, data: bytes) -> None:
        self._port._on_chunk(data, time.monotonic_ns())

    def connection_lost(self, exc: Exception | None) -> None:
        if not self.lost.done():
            self.lost.set_result(exc)


class SerialPort:
    """A supervised serial port: call `run()` in a task; cancel it to stop."""

    def __init__(
        self,
        settings: PortSettings,
        decoder: Decoder,
        startup: Callable[[Decoder], Startup],
        on_event: Callable[[object], None],
        *,
        shutdown: bytes = b"",
        on_state: Callable[[str, str], None] | None = None,
    ) -> None:
        self.settings = settings
        self.decoder = decoder
        self._startup = startup
        self._on_event = on_event
        self._shutdown_bytes = shutdown
        self._on_state = on_state
        self.stats = PortStats(decoder=decoder.counters)
        self.startup_info: dict[str, object] = {}
        self._streaming = False
        self._awaiting: tuple[Callable[[object], bool], asyncio.Future[object]] | None = None
        self._transport: asyncio.Transport | None = None
        # the bytes on the wire, for a recorder: (port, host ns, "rx" | "tx" | "flush", data)
        self.on_bytes: Callable[[str, int, str, bytes], None] | None = None

    # ------------------------------------------------------------ data path

    def _on_chunk(self, data: bytes, t_rx_ns: int) -> None:
        stats = self.stats
        stats.chunks += 1
        stats.last_rx_ns = t_rx_ns
        if self.on_bytes is not None:
            self.on_bytes(self.settings.name, t_rx_ns, "rx", data)
        self.decoder.receive_data(data, t_rx_ns)
        for event in self.decoder.drain():
            awaiting = self._awaiting
            if awaiting is not None:
                match, fut = awaiting
                if not fut.done() and match(event):
                    fut.set_result(event)
                continue
            if not self._streaming:
                continue
            source = source_of(event)
            if source is not None:
                stats.record_arrival(source, event.t_rx_ns)  # type: ignore[attr-defined]
            self._on_event(event)

    # ------------------------------------------------------------ supervision

    async def run(self) -> None:
        """Open, start, stream; on any loss, report and try again with back-off."""
        backoff = self.settings.backoff_min_s
        first = True
        try:
            while True:
                t_start = time.monotonic_ns()
                try:
                    await self._session(first)
                except asyncio.CancelledError:
                    raise
                except Exception as exc:  # a device or OS error must never end the daemon
                    self._report("disconnected", f"{type(exc).__name__}: {exc}")
                first = False
                if time.monotonic_ns() - t_start > 5e9:
                    backoff = self.settings.backoff_min_s
                self._set_state("backoff", time.monotonic_ns())
                await asyncio.sleep(backoff)
                backoff = min(backoff * 2, self.settings.backoff_max_s)
        except asyncio.CancelledError:  # stopped (the daemon stops, or a reload removed it)
            self._set_state("stopped", time.monotonic_ns())
            raise

    def _set_state(self, state: str, t_ns: int) -> None:
        changed = state != self.stats.state
        self.stats.set_state(state, t_ns)
        if changed and self._on_state is not None:
            self._on_state(self.settings.name, state)

    def _report(self, state: str, why: str) -> None:
        self.stats.last_error = why
        self._set_state(state, time.monotonic_ns())
        log.warning("port %s (%s): %s", self.settings.name, self.settings.url, why)

    async def _open(self) -> tuple[asyncio.Transport, _LineProtocol] | None:
        s = self.settings
        self._set_state("opening", time.monotonic_ns())
        try:
            transport, proto = await serial_asyncio.create_serial_connection(
                asyncio.get_running_loop(), lambda: _LineProtocol(self), s.url, baudrate=s.baudrate
            )
        except (OSError, serial.SerialException) as exc:
            # pyserial's text names the port twice; the OS's reason is what to act on
            errno = getattr(exc, "errno", None)
            why = os.strerror(errno) if isinstance(errno, int) else str(exc)
            self._report("disconnected", f"cannot open: {why}")
            return None
        self.stats.opens += 1
        # opened: a failure to open is over (the log has it; a silence or a failed start-up
        # stays the last error until another); rates from this session on
        if self.stats.last_error.startswith("cannot open"):
            self.stats.last_error = ""
        self.stats.sources.clear()
        return transport, proto

    async def run_once(self, sequence: Callable[[Decoder], Startup]) -> StartupResult:
        """Open the port, run one sequence (a probe, say), close it again."""
        opened = await self._open()
        if opened is None:
            return StartupResult(False, error=self.stats.last_error)
        transport, proto = opened
        try:
            return await self._run_startup(transport, proto, sequence)
        finally:
            await self._close(transport)

    async def _session(self, first: bool) -> None:
        s = self.settings
        opened = await self._open()
        if opened is None:
            return
        transport, proto = opened
        self._transport = transport
        if not first:
            self.stats.reconnects += 1
        try:
            self._set_state("starting", time.monotonic_ns())
            result = await self._run_startup(transport, proto, self._startup)
            if not result.ok:
                self.stats.startup_failures += 1
                self._report("starting", f"start-up failed: {result.error}")
                return
            self.startup_info = dict(result.info)
            log.info("port %s (%s): streaming %s", s.name, s.url, result.info)
            self._streaming = True
            t_streaming = time.monotonic_ns()
            self._set_state("streaming", t_streaming)
            await self._watch(proto, t_streaming)
        finally:
            self._streaming = False
            self._awaiting = None
            await self._close(transport)

    async def _watch(self, proto: _LineProtocol, t_streaming_ns: int) -> None:
        """Return when the port is lost or has been silent too long."""
        timeout_ns = int(self.settings.silence_timeout_s * 1e9)
        poll_s = min(0.1, self.settings.silence_timeout_s / 4)
        while True:
            done, _ = await asyncio.wait({proto.lost}, timeout=poll_s)
            if done:
                exc = proto.lost.result()
                self._report("disconnected", f"connection lost: {exc or 'closed'}")
                return
            now = time.monotonic_ns()
            last = max(self.stats.last_record_ns, t_streaming_ns)
            if now - last > timeout_ns:
                self.stats.silences += 1
                if self.stats.last_rx_ns > last:
                    why = (
                        f"bytes but no valid record for {self.settings.silence_timeout_s:g} s "
                        f"({self.decoder.counters.discarded_bytes} bytes discarded): "
                        "wrong baud rate or wrong protocol?"
                    )
                else:
                    why = f"silent for {self.settings.silence_timeout_s:g} s; restarting the device"
                self._report("silent", why)
                return

    async def _run_startup(
        self,
        transport: asyncio.Transport,
        proto: _LineProtocol,
        sequence: Callable[[Decoder], Startup],
    ) -> StartupResult:
        gen = sequence(self.decoder)
        reply: object | None = None
        try:
            action = next(gen)
            while True:
                if proto.lost.done():
                    return StartupResult(False, error="port lost during start-up")
                if isinstance(action, Send):
                    transport.write(action.data)
                    self._wire("tx", action.data)
                    reply = None
                elif isinstance(action, Sleep):
                    await asyncio.sleep(action.seconds)
                    reply = None
                elif isinstance(action, FlushInput):
                    ser = getattr(transport, "serial", None)
                    if ser is not None:
                        with contextlib.suppress(OSError, serial.SerialException):
                            ser.reset_input_buffer()
                    self.decoder.reset()
                    self._wire("flush", b"")
                    reply = None
                elif isinstance(action, Await):
                    fut: asyncio.Future[object] = asyncio.get_running_loop().create_future()
                    self._awaiting = (action.match, fut)
                    try:
                        reply = await asyncio.wait_for(fut, action.timeout_s)
                    except TimeoutError:
                        reply = None
                    finally:
                        self._awaiting = None
                else:
                    raise TypeError(f"unknown start-up action {action!r}")
                action = gen.send(reply)
        except StopIteration as stop:
            return stop.value

    def _wire(self, direction: str, data: bytes) -> None:
        if self.on_bytes is not None:
            self.on_bytes(self.settings.name, time.monotonic_ns(), direction, data)

    async def _close(self, transport: asyncio.Transport) -> None:
        if self._shutdown_bytes and not transport.is_closing():
            with contextlib.suppress(Exception):
                transport.write(self._shutdown_bytes)
                self._wire("tx", self._shutdown_bytes)
                await asyncio.sleep(0.01)
        with contextlib.suppress(Exception):
            transport.close()
        self._transport = None
