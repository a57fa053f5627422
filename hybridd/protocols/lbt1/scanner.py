"""Cut an LBT-1 byte stream into candidate sentences.

Both sides of the wire use this: the host decoder on controller output, the
emulated controller on host commands. It knows only the outline of a frame:

- a sentence starts at `$` and ends at the first `\\n` after it;
- it is at most 512 bytes: a `$` with no `\\n` within 512 bytes is discarded
  (counted malformed) and the scanner resynchronises at the next `$`;
- a `$` inside a partial sentence starts a new sentence there; the partial is
  discarded (counted malformed);
- bytes outside a sentence are discarded.

Every discarded byte is added to `counters.discarded_bytes`, and the next
sentence found is flagged as coming after a loss, so that the owner can count
a resync. What lies between `$` and `\\n` (CRC, fields) is the owner's to check.

Sentences straddle `feed` calls freely: a partial one (at most 511 bytes) is
kept until its end arrives. The search uses `bytes.find` with bounded ranges,
so the cost is linear in the input and no Python loop runs per byte.
"""

from __future__ import annotations

from hybridd.records import DecoderCounters

from .sentences import MAX_SENTENCE_BYTES


class SentenceScanner:
    """Stateful splitter: `feed(data)` returns the sentences completed by `data`."""

    __slots__ = ("_lost", "_partial", "counters")

    def __init__(self, counters: DecoderCounters) -> None:
        self.counters = counters
        self._lost = False  # bytes were discarded since the last sentence found
        self._partial = b""  # an incomplete sentence: starts with `$`, no `$` or `\n` after

    @property
    def buffered_bytes(self) -> int:
        """Bytes of an incomplete sentence held for the next `feed`."""
        return len(self._partial)

    def clear(self) -> None:
        """Drop the incomplete sentence, if any (its bytes count as discarded).

        A deliberate flush, not a loss: the next sentence is not flagged.
        """
        self.counters.discarded_bytes += len(self._partial)
        self._partial = b""
        self._lost = False

    def feed(self, data: bytes) -> list[tuple[bytes, int, bool]]:
        """Scan `data`; return `(sentence, end, after_loss)` for each sentence it completes.

        `sentence` runs from `$` to `\\n` inclusive; `end` is the index in
        `data` of that `\\n` (always inside `data`: the last byte of a
        sentence is in the chunk that completes it); `after_loss` is True
        when bytes were discarded between the previous sentence and this one.
        """
        counters = self.counters
        partial = self._partial
        if partial:
            buf = partial + data
            base = len(partial)
        else:
            buf = bytes(data)
            base = 0
        size = len(buf)
        find = buf.find
        out: list[tuple[bytes, int, bool]] = []
        lost = self._lost
        pos = 0
        # The kept partial holds no `$` or `\n` after its first byte: skip it.
        scan_from = base
        while pos < size:
            start = find(b"$", pos)
            if start < 0:
                counters.discarded_bytes += size - pos
                lost = True
                break
            if start > pos:
                counters.discarded_bytes += start - pos
                lost = True
            if scan_from <= start:
                scan_from = start + 1
            limit = start + MAX_SENTENCE_BYTES
            if limit > size:
                limit = size
            end = find(b"\n", scan_from, limit)
            restart = find(b"$", scan_from, end if end >= 0 else limit)
            scan_from = 0
            if restart >= 0:  # a new sentence starts inside this one
                counters.malformed += 1
                counters.discarded_bytes += restart - start
                lost = True
                pos = restart
            elif end >= 0:
                out.append((buf[start : end + 1], end - base, lost))
                lost = False
                pos = end + 1
            elif limit - start >= MAX_SENTENCE_BYTES:  # too long: drop, resync at next `$`
                counters.malformed += 1
                counters.discarded_bytes += limit - start
                lost = True
                pos = limit
            else:  # incomplete: keep for the next chunk
                self._partial = buf[start:]
                self._lost = lost
                return out
        self._partial = b""
        self._lost = lost
        return out
