"""How many transponders one LBT-1 controller can carry: the sentence's size and wire time.

Every transponder a controller is configured for appears in every `LBPOS`
sentence, seen or not, so each fixture added to a controller lengthens
every cycle's sentence, for every fixture on it. Two limits follow from the
spec:

- a sentence is at most 512 bytes and holds at most 16 transponders; with
  coordinates out to the spec's 100 m (`-100000.00` mm) twelve always fit;
- a sentence must leave the line within the 22 ms period, or the
  controller drops cycles (`LBERR,3`): at 115200 baud a second three-PT
  fixture overruns it at the far end of the range (it fits tens of metres
  in); at 230400 four fixtures fit anywhere.

And a longer sentence arrives later: a cycle's poses reach the host a
sentence's wire time after the epoch, which the head's pose between laser
cycles extrapolates over (the accuracy bench's first lever).
"""

from __future__ import annotations

from .sentences import MAX_GROUPS, MAX_SENTENCE_BYTES

PERIOD_US = 22_000  # the LBT-1's nominal measurement period
CONTROLLER_BAUDS = (38400, 57600, 115200, 230400, 460800)  # the line speeds it runs at
BITS_PER_BYTE = 10  # 8N1
ALWAYS_FITS = 12  # transponders whose sentence fits 512 bytes anywhere within 100 m

# `$LBPOS,` + seq + `,` + t_us + `,` (seq and t_us at their longest; then n), `*CRC\r\n`
_HEAD_BYTES = len("$LBPOS,") + 10 + 1 + 10 + 1
_TAIL_BYTES = len("*0000\r\n")
_COORD_BYTES = len("-100000.00")  # a coordinate in mm at the spec's 100 m


def sentence_bytes_max(pt_ids: list[int] | tuple[int, ...]) -> int:
    """The longest `LBPOS` sentence with these transponders (all seen, every coordinate as
    long as the spec's 100 m range makes it)."""
    per_pt = sum(1 + len(str(i)) + len(",V") + 3 * (1 + _COORD_BYTES) for i in pt_ids)
    return _HEAD_BYTES + len(str(len(pt_ids))) + per_pt + _TAIL_BYTES


def wire_ms(n_bytes: int, baud: int) -> float:
    """Time `n_bytes` spend on an 8N1 line at `baud`, ms."""
    return n_bytes * BITS_PER_BYTE / baud * 1e3


def fits_period(pt_ids: list[int] | tuple[int, ...], baud: int) -> bool:
    """Does the longest sentence leave the line within one period?"""
    return wire_ms(sentence_bytes_max(pt_ids), baud) < PERIOD_US / 1e3


__all__ = [
    "ALWAYS_FITS",
    "CONTROLLER_BAUDS",
    "MAX_GROUPS",
    "MAX_SENTENCE_BYTES",
    "PERIOD_US",
    "fits_period",
    "sentence_bytes_max",
    "wire_ms",
]
