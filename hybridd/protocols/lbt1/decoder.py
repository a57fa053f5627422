"""Host side of LBT-1: controller bytes in, typed laser records out (sans-I/O).

Use it as h11 is used: `receive_data(chunk, t_rx_ns)` for every chunk read
from the port, then `drain()` for the events those bytes completed. Nothing
here reads a port or a clock; the time comes in with the bytes.

What the decoder adds to the wire values:

- `t_rx_ns` of an event is the arrival time of its last byte: the chunk's
  `t_rx_ns` minus the wire time (`byte_ns` per byte) of the bytes of that
  chunk that followed the sentence's `\\n`.
- `LaserCycle.lost_cycles` = `(seq - previous seq - 1) mod 2**32`, summed in
  `counters.lost_cycles`. A step of 2**31 or more (seq went back or repeated:
  only a controller restart does that) is a restart, not four billion lost
  cycles: it reports 0 and counting goes on from the new seq. The first
  cycle after `$LBACK,START` or `$LBACK,STOP` starts counting afresh too,
  since cycles not sent while stopped are not lost.
- `LaserCycle.t_device_us` is `t_us` unwrapped: 2**32 is added when `t_us`
  steps back by more than half its range (a wrap). It restarts from `t_us`
  itself (a) on `$LBACK,CLOCK` (the controller clock was set to 0), (b) when
  the host calls `reset_clock()`, and (c) when `t_us` steps back by less than
  half the range, which only a clock reset explains (its ack was lost).
  So it is monotonic within one controller clock epoch. A wrap that happens
  while the controller is stopped (over 71 min) cannot be seen.

Bad input is discarded and counted, never raised (see `scanner.py` for the
framing rules). `counters.discarded_bytes` counts every byte that did not
end up in an emitted event, so `bytes == bytes of emitted sentences +
discarded_bytes + buffered_bytes` at any moment. Sentences of a type the
host does not expect (`LBCMD`, unknown `LB...` types) count as malformed.
`resyncs` counts the good sentences (CRC correct) that followed discarded
noise, partial or broken frames.
"""

from __future__ import annotations

from hybridd.records import (
    DecoderCounters,
    LaserAck,
    LaserCycle,
    LaserError,
    LaserEvent,
    LaserInfo,
    LaserNak,
)

from .scanner import SentenceScanner
from .sentences import (
    U32_MAX,
    FrameFault,
    parse_ack,
    parse_err,
    parse_info,
    parse_nak,
    parse_pos,
    unframe,
)

BYTE_NS_115200 = 86806  # 10 bits per byte (8N1) at 115200 baud
_HALF_RANGE = 2**31
_WRAP = 2**32


class LaserDecoder:
    """Decode controller output into `LaserEvent` records; see the module notes."""

    def __init__(self, byte_ns: int = BYTE_NS_115200) -> None:
        self.byte_ns = byte_ns
        self.counters = DecoderCounters()
        self._scanner = SentenceScanner(self.counters)
        self._events: list[LaserEvent] = []
        self._last_seq: int | None = None
        self._last_t_us: int | None = None
        self._t_base_us = 0  # multiple of 2**32 added to t_us
        self._lost = False  # noise or a broken frame since the last good sentence

    @property
    def buffered_bytes(self) -> int:
        """Bytes of an incomplete sentence waiting for the next chunk."""
        return self._scanner.buffered_bytes

    def receive_data(self, data: bytes, t_rx_ns: int) -> None:
        """Feed one chunk read from the port; `t_rx_ns` is when its last byte arrived."""
        counters = self.counters
        counters.bytes += len(data)
        found = self._scanner.feed(data)
        if not found:
            return
        events = self._events
        last = len(data) - 1
        byte_ns = self.byte_ns
        for sentence, end, after_loss in found:
            if after_loss:
                self._lost = True
            body = unframe(sentence)
            if body.__class__ is not bytes:
                if body is FrameFault.BAD_CRC:
                    counters.crc_errors += 1
                else:
                    counters.malformed += 1
                    self._lost = True
                counters.discarded_bytes += len(sentence)
                continue
            if self._lost:
                counters.resyncs += 1
                self._lost = False
            try:
                event = self._decode(body, t_rx_ns - (last - end) * byte_ns, len(sentence))
            except (ValueError, IndexError, UnicodeDecodeError):  # defensive: never raise
                event = None
            if event is None:
                counters.malformed += 1
                counters.discarded_bytes += len(sentence)
            else:
                events.append(event)

    def drain(self) -> list[LaserEvent]:
        """The events completed since the last call, in wire order."""
        events = self._events
        self._events = []
        return events

    def reset_clock(self) -> None:
        """Restart the `t_us` unwrap: the controller clock was (or is about to be) reset."""
        self._last_t_us = None
        self._t_base_us = 0

    def reset(self) -> None:
        """Forget all stream state (for FlushInput / reconnect); counters are kept.

        Drops the incomplete sentence, undrained events, the seq baseline and
        the clock unwrap.
        """
        self._scanner.clear()
        self._lost = False
        self._events = []
        self._last_seq = None
        self.reset_clock()

    # ---------------------------------------------------------------- per type

    def _decode(self, body: bytes, t_rx_ns: int, wire_bytes: int) -> LaserEvent | None:
        head = body[:6]
        if head == b"LBPOS,":
            return self._cycle(body, t_rx_ns, wire_bytes)
        if head == b"LBACK,":
            verb = parse_ack(body)
            if verb is None:
                return None
            if verb == "CLOCK":
                self.reset_clock()
            elif verb in ("START", "STOP"):
                self._last_seq = None
            self.counters.replies += 1
            return LaserAck(verb, t_rx_ns)
        if head == b"LBINF,":
            info = parse_info(body)
            if info is None:
                return None
            self.counters.replies += 1
            return LaserInfo(*info, t_rx_ns)
        if head == b"LBNAK,":
            nak = parse_nak(body)
            if nak is None:
                return None
            self.counters.replies += 1
            return LaserNak(*nak, t_rx_ns)
        if head == b"LBERR,":
            err = parse_err(body)
            if err is None:
                return None
            self.counters.replies += 1
            self.counters.device_errors += 1
            return LaserError(*err, t_rx_ns)
        return None

    def _cycle(self, body: bytes, t_rx_ns: int, wire_bytes: int) -> LaserCycle | None:
        parsed = parse_pos(body)
        if parsed is None:
            return None
        seq, t_us, fixes = parsed
        counters = self.counters

        lost = 0
        last_seq = self._last_seq
        if last_seq is not None:
            gap = (seq - last_seq - 1) & U32_MAX
            if gap < _HALF_RANGE:
                lost = gap
                counters.lost_cycles += gap
        self._last_seq = seq

        last_t_us = self._last_t_us
        if last_t_us is not None and t_us < last_t_us:
            if last_t_us - t_us > _HALF_RANGE:
                self._t_base_us += _WRAP
            else:
                self._t_base_us = 0  # a clock reset whose ack we did not see
        self._last_t_us = t_us

        counters.records += 1
        return LaserCycle(seq, t_us, self._t_base_us + t_us, fixes, t_rx_ns, lost, wire_bytes)
