"""Controller side of LBT-1 (sans-I/O), for the emulator and for tests.

`LaserControllerProtocol` is what the controller's firmware would be, minus
the beacons and the clock: host command bytes in, reply bytes out, plus the
encoders of the sentences the controller sends on its own.

Contract with the emulator that drives it:

- Feed every chunk read from the host to `receive_data`; write the bytes it
  returns to the host. Never cut a sentence that is on the wire: replies go
  after the sentence in progress. That is also what the spec asks of STOP
  ("finishes the sentence in progress, then `$LBACK,STOP`").
- Each measurement period, call `encode_cycle(seq, t_us, fixes)` and write
  what it returns. It returns b"" while the controller is stopped (before
  START, after STOP, after `power_cycle`), so a host that skips START gets
  no data and nothing follows `$LBACK,STOP`. `encode_error` is gated alike.
  A cycle encoded but not yet started on the wire when `started` turns False
  must be dropped, not sent.
- After each `receive_data`, call `pop_clock_reset()`: True means an accepted
  `$LBCMD,CLOCK,0` arrived, and the emulator sets its controller clock to
  0 µs at that moment (the `$LBACK,CLOCK` is already in the returned bytes).
- `power_cycle()` models a power cycle or reconnect: stopped again, partial
  input dropped.

Replies (see the spec's table): INFO → `$LBINF`; START → `$LBACK,START`
(also when already started); STOP → `$LBACK,STOP` (also when stopped);
CLOCK,0 → `$LBACK,CLOCK`; a frame that ends in `\\n` but fails the CRC or
has no readable CRC → `$LBNAK,<verb>,2`; a good frame that is no known
command → `$LBNAK,<verb>,1`; a known verb with wrong arguments (`CLOCK,5`,
`CLOCK`, `START,1`) → `$LBNAK,<verb>,3`. `<verb>` is echoed when it is an
upper-case word (letters and digits, at most 16) in an `LBCMD` sentence,
else left empty. Line noise and partial sentences get no reply.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

from hybridd.records import DecoderCounters

from .scanner import SentenceScanner
from .sentences import (
    FixLike,
    encode_ack,
    encode_err,
    encode_info,
    encode_nak,
    encode_pos,
    parse_command,
    unframe,
)

_ECHO_VERB_RE = re.compile(rb"[A-Z][A-Z0-9]{0,15}")
_NAK_UNKNOWN, _NAK_BAD_CRC, _NAK_BAD_ARGUMENT = 1, 2, 3


class LaserControllerProtocol:
    """The LBT-1 controller's command handling and sentence encoding."""

    def __init__(
        self,
        model: str = "LBT-1",
        serial: str = "LBT1-00001",
        firmware: str = "1.0.0",
        beacons: int = 2,
        period_us: int = 22000,
    ) -> None:
        self._info_reply = encode_info(model, serial, firmware, beacons, period_us)
        self.model = model
        self.serial = serial
        self.firmware = firmware
        self.beacons = beacons
        self.period_us = period_us
        self.counters = DecoderCounters()  # of the host's bytes (crc_errors, malformed ...)
        self.clock_resets = 0  # accepted CLOCK,0 commands, ever
        self._scanner = SentenceScanner(self.counters)
        self._started = False
        self._clock_reset_pending = False

    @property
    def started(self) -> bool:
        """True between an accepted START and the next STOP / power cycle."""
        return self._started

    def receive_data(self, data: bytes) -> bytes:
        """Feed host bytes; return the reply bytes to write (b"" if none)."""
        self.counters.bytes += len(data)
        replies = [self._reply(sentence) for sentence, _end, _lost in self._scanner.feed(data)]
        self.counters.replies += len(replies)
        return b"".join(replies)

    def pop_clock_reset(self) -> bool:
        """True once per accepted CLOCK,0 since the last call: set the clock to 0 µs now."""
        pending = self._clock_reset_pending
        self._clock_reset_pending = False
        return pending

    def power_cycle(self) -> None:
        """Back to the power-on state: stopped, no partial command, no pending reset."""
        self._started = False
        self._clock_reset_pending = False
        self._scanner.clear()

    def encode_cycle(self, seq: int, t_us: int, fixes: Sequence[FixLike]) -> bytes:
        """The `$LBPOS` sentence of one cycle, or b"" while stopped.

        `fixes`: `(pt_id, status, pos_m | None)` tuples or `TransponderFix`
        records, ascending ids, `pos_m` in metres in the beacon-A frame.
        """
        return encode_pos(seq, t_us, fixes) if self._started else b""

    def encode_error(self, code: int, text: str) -> bytes:
        """The `$LBERR` sentence, or b"" while stopped (the controller is silent then)."""
        return encode_err(code, text) if self._started else b""

    # ---------------------------------------------------------------- commands

    def _reply(self, sentence: bytes) -> bytes:
        body = unframe(sentence)
        if body.__class__ is not bytes:
            self.counters.crc_errors += 1
            readable = sentence[1:].split(b"*")[0].rstrip(b"\r\n")
            return encode_nak(_echo_verb(readable), _NAK_BAD_CRC)
        command = parse_command(body)
        if command is None:
            self.counters.malformed += 1
            return encode_nak(_echo_verb(body), _NAK_UNKNOWN)
        verb, args = command
        if verb == "INFO":
            return self._info_reply if not args else encode_nak(verb, _NAK_BAD_ARGUMENT)
        if verb == "START":
            if args:
                return encode_nak(verb, _NAK_BAD_ARGUMENT)
            self._started = True
            return encode_ack("START")
        if verb == "STOP":
            if args:
                return encode_nak(verb, _NAK_BAD_ARGUMENT)
            self._started = False
            return encode_ack("STOP")
        if verb == "CLOCK":
            if args != ("0",):
                return encode_nak(verb, _NAK_BAD_ARGUMENT)
            self._clock_reset_pending = True
            self.clock_resets += 1
            return encode_ack("CLOCK")
        return encode_nak(_echo_verb(body), _NAK_UNKNOWN)


def _echo_verb(body: bytes) -> str:
    """The verb of an `LBCMD` body if it is safe to echo in a NAK, else ""."""
    fields = body.split(b",", 2)
    if len(fields) >= 2 and fields[0] == b"LBCMD" and _ECHO_VERB_RE.fullmatch(fields[1]):
        return fields[1].decode("ascii")
    return ""
