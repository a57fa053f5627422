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
event it matches, or times out when the next write or flush comes first.

Pure: events in, events out, with the decoder's counters at the end.
"""

from __future__ import annotations

import base64
from collections.abc import Iterator
from dataclasses import dataclass

from hybridd.drivers import DriverOptions, make_driver
from hybridd.protocols.actions import Await, FlushInput, Send, Sleep, Startup


@dataclass(frozen=True, slots=True)
class Sent:
    """Bytes the host wrote to the port (a start-up or stop command)."""

    t_ns: int
    raw: bytes


class WireDecoder:
    """Feed it a port's capture events in order; it yields what the daemon decoded."""

    def __init__(self, options: DriverOptions) -> None:
        self._driver = make_driver(options)
        self.decoder = self._driver.decoder
        self._startup: Startup | None = None
        self._action: object | None = None
        self.chunks = 0
        self.startups = 0

    def feed(self, event: dict) -> Iterator[object]:
        """One capture event of this port (`bytes` or `reset`): the records, replies and
        `Sent` commands it gives."""
        if event["type"] == "reset":
            self._startup = self._driver.startup(self.decoder)
            self._action = None
            self.startups += 1
            self._advance(None)
            return
        if event["type"] != "bytes":
            return
        self.chunks += 1
        data = base64.b64decode(event["data"])
        direction = event["dir"]
        if direction == "rx":
            self.decoder.receive_data(data, event["t_ns"])
            for ev in self.decoder.drain():
                yield ev
                action = self._action
                if isinstance(action, Await) and action.match(ev):
                    self._advance(ev)
            return
        # a write or a flush: what the start-up did next; an Await still open timed out
        if isinstance(self._action, Await):
            self._advance(None)
        if direction == "tx":
            yield Sent(event["t_ns"], data)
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
        except StopIteration:
            self._startup = None
            self._action = None
            return
        self._action = action
