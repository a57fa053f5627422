"""A port's recorded wire bytes decoded again, as the daemon decoded them live.

A capture holds what went over each port's wire (`CaptureWriter.wire`): the
chunks read, with their arrival times, the commands written, the start-up's
input flushes, and a `reset` where the device was (re)started. Decoding the
read bytes alone is not what the daemon did: a start-up sequence sets the
decoder up as it goes (the Ascension one announces each EXAMINE reply it
waits for, and sets the position scale the device reports). So each
(re)start runs the driver's own start-up sequence again (it is sans-I/O, as
in `hybridd.transport.serial_port`), against the recorded bytes: a `Send`
is the next written chunk, a `FlushInput` the next flush (the decoder is
reset there, as it was live), an `Await` is answered by the first decoded
event it matches, or times out when the next write, flush or restart comes
first, or bytes that came after its time-out. What was decoded outside
streaming (start-up replies, a record after the stop command) is marked as
not fed to the tracker, as the daemon did not feed it.

Pure: events in, events out, with the decoder's counters at the end.
"""

from __future__ import annotations

import base64
from collections.abc import Iterator
from dataclasses import dataclass

from hybridd.drivers import DriverOptions, make_driver
from hybridd.protocols.actions import Await, FlushInput, Send, Sleep, Startup, StartupResult
from hybridd.transport.serial_port import source_of


@dataclass(frozen=True, slots=True)
class Sent:
    """Bytes the host wrote to the port (a start-up or stop command)."""

    t_ns: int
    raw: bytes


class WireDecoder:
    """Feed it a port's capture events in order; it yields what the daemon decoded, each
    with whether the daemon fed it to its tracker (a record while the port streamed)."""

    def __init__(self, options: DriverOptions) -> None:
        self._driver = make_driver(options)
        self.decoder = self._driver.decoder
        self._startup: Startup | None = None
        self._action: object | None = None
        self._deadline_ns = 0  # an open Await times out here
        self._now_ns = 0  # the latest event's time
        self.streaming = False
        self.results: list[StartupResult] = []  # each start-up's, as it ended
        self.chunks = 0

    def feed(self, event: dict) -> Iterator[tuple[object, bool]]:
        """One capture event of this port (`bytes` or `reset`): the records, replies and
        `Sent` commands it gives, each with whether the tracker got it."""
        if event["type"] == "reset":  # the device is (re)started
            if isinstance(self._action, Await):
                self._advance(None)  # the old start-up's wait ends as the port did
            self._startup = self._driver.startup(self.decoder)
            self._action = None
            self.streaming = False
            self._advance(None)
            return
        if event["type"] != "bytes":
            return
        self.chunks += 1
        data = base64.b64decode(event["data"], validate=True)
        t_ns = int(event["t_ns"])
        self._now_ns = max(self._now_ns, t_ns)
        direction = event["dir"]
        if direction == "rx":
            if isinstance(self._action, Await) and t_ns > self._deadline_ns:
                self._advance(None)  # it had timed out before these bytes came
            self.decoder.receive_data(data, t_ns)
            # as `SerialPort._on_chunk`: while the start-up waits, a chunk's events go to it
            # (the first that matches answers it; the rest are dropped), and it moves on only
            # once the chunk has been handled
            waiting = isinstance(self._action, Await)
            reply = None
            for ev in self.decoder.drain():
                if waiting:
                    if reply is None and self._action.match(ev):  # type: ignore[union-attr]
                        reply = ev
                    yield ev, False
                else:
                    yield ev, self.streaming and source_of(ev) is not None
            if reply is not None:
                self._advance(reply)
            return
        # a write or a flush: what the start-up did next; an Await still open timed out
        if isinstance(self._action, Await):
            self._advance(None)
        if direction == "tx":
            self.streaming = False  # written while streaming: the stop command on closing
            yield Sent(t_ns, data), False
            if isinstance(self._action, Send):
                self._advance(None)
        elif direction == "flush":
            self.decoder.reset()
            if isinstance(self._action, FlushInput):
                self._advance(None)

    def _advance(self, reply: object | None) -> None:
        """Send `reply` into the start-up and move on to its next action that waits for
        the wire (a Sleep waits for nothing here)."""
        if self._startup is None:
            return
        try:
            action = self._startup.send(reply) if self._action is not None else next(self._startup)
            while isinstance(action, Sleep):
                action = self._startup.send(None)
        except StopIteration as stop:
            result = stop.value
            self.results.append(result)
            self.streaming = bool(getattr(result, "ok", False))
            self._startup = None
            self._action = None
            return
        self._action = action
        if isinstance(action, Await):
            self._deadline_ns = self._now_ns + int(action.timeout_s * 1e9)
