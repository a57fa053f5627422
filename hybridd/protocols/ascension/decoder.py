"""Host-side decoder of an Ascension byte stream (sans-I/O, h11 style).

Feed it what the port delivers, `receive_data(chunk, t_rx_ns)`, then take
the typed events with `drain()`: a `MagneticRecord` per bird record and an
`ExamineReply` per announced EXAMINE reply. It reads no port, clock or
thread; `reset()` forgets everything (the transport calls it on FlushInput).
It never raises out of `receive_data`, whatever the bytes.

Orientation conventions (`MagneticRecord.quat_wxyz` is always the receiver's
orientation in the transmitter frame, the rotation of `T_transmitter_rx`):

- POSITION/QUATERNION: the wire quaternion rotates transmitter vectors into
  the receiver frame, so the record carries its conjugate (q0, -q1, -q2, -q3),
  as sent otherwise: neither normalised nor sign-canonicalised (its norm is 1
  within the 14-bit quantisation).
- POSITION/MATRIX: the wire matrix M (words m11, m21, m31, m12, m22, m32,
  m13, m23, m33, i.e. column-major) rotates transmitter vectors into the
  receiver frame like the wire quaternion; the orientation is R = M^T, whose
  row-major elements are the wire words in wire order. Converted to a unit
  quaternion with w >= 0.
- POSITION/ANGLES: (azimuth, elevation, roll) in degrees with
  M = (Rz(az) Ry(el) Rx(roll))^T, so R = Rz(az) Ry(el) Rx(roll). Converted to
  a unit quaternion.

Positions are the receiver origin in the transmitter frame, in metres.

Framing and resynchronisation. The phasing bit (bit 7) is the only framing:
a record's first byte has it, no other byte of the record does (button and
address bytes included). A candidate record at a byte with bit 7 is
*consistent* when its other bytes have bit 7 clear and, in group mode, its
last byte names a configured address; it is *confirmed* when the byte after
it has bit 7 (the next record's first byte).

- In sync (the candidate starts right where the last emitted record ended and
  nothing was discarded since; also the first byte after construction or
  `reset()`, which follows a flushed, quiet line), a consistent record is
  emitted as soon as its last byte arrives: no added latency while the
  stream is clean.
- Out of sync (after any discarded byte, or after `configure()` changed the
  layout with bytes buffered) a consistent record is held until the next byte shows the phasing
  bit; then it is emitted and the decoder is in sync again. A record that is
  never followed by another byte stays held (point mode's last record after
  an error: it comes out with the next poll, its time stamp unchanged).
- With `strict=True` every record waits for its confirmation, in sync or not.
  That catches a byte inserted inside a record (the record's window then ends
  one byte early and the next byte, its real last byte, has bit 7 clear),
  which the default mode emits as one corrupted record when the displaced
  byte happens to look like a configured address (group mode) or always
  (standalone, where there is no address byte to check). The price is the
  wait for the next record's first byte.
- On an error the decoder discards bytes up to the next byte with bit 7 and
  tries again there, so a good record right after garbage is not lost. Each
  detected error adds 1 to `phase_errors` (phasing bit missing where a
  record should start, present inside a record, or absent after an
  unconfirmed record) or `address_errors` (group-mode address byte names no
  configured bird); `discarded_bytes` counts the bytes; `resyncs` counts the
  returns to a good record after a discard.

Guarantees (tested in `tests/test_ascension_decoder.py`): every record whose
bytes arrive unchanged, contiguous and followed by the unchanged first byte of
the next record is emitted exactly, whatever the chunking; no byte is ever
read as part of two records; the output does not depend on how the stream is
cut into chunks. A bit flip in bits 0-6 of a data byte is undetectable (there
is no checksum), and so is a substituted first byte.

Time stamps: a record's `t_rx_ns` is the `t_rx_ns` of the chunk in which its
last byte arrived, minus `byte_ns` for each byte of that chunk after it.

EXAMINE replies carry no framing at all, so the driver announces each one
(`expect_reply(parameter)`) before sending `O p`; the next bytes that arrive
after the announcement, as many as the parameter's reply has, are that reply.
Announce replies only while the device is not streaming (the device takes no
other command while it streams anyway).
"""

from __future__ import annotations

import math
import re
import struct
from collections import deque
from collections.abc import Callable, Iterable
from functools import lru_cache

import numpy as np

from hybridd.records import DecoderCounters, ExamineReply, MagneticEvent, MagneticRecord

from .examine import decode_reply, reply_size
from .orientation import euler_zyx_to_quat, matrix_to_quat
from .wire import (
    ADDRESSING_MODES,
    BYTE_NS_115200,
    MAX_ADDRESS,
    DataFormat,
    position_m_per_count,
)

DECODABLE_FORMATS = (
    DataFormat.POSITION_QUATERNION,
    DataFormat.POSITION_MATRIX,
    DataFormat.POSITION_ANGLES,
)
"""Formats that give a full pose, the ones `MagneticRecord` can carry."""

_BIT7 = re.compile(rb"[\x80-\xff]")


@lru_cache(maxsize=16)
def _word_table(factor: float) -> list[float]:
    """Value of every little-endian byte pair (lo | hi << 8) as `word * factor`.

    Indexing this with the unsigned 16-bit value `struct` reads from two
    record bytes decodes a word in one list look-up; the phasing bit and the
    other bit 7 are masked off, as `wire.unpack_word` does.
    """
    v = np.arange(65536, dtype=np.uint32)
    w = ((((v >> 8) & 0x7F) << 9) | ((v & 0x7F) << 2)).astype(np.uint16).view(np.int16)
    return (w.astype(np.float64) * factor + 0.0).tolist()  # + 0.0: no -0.0


_UNIT = _word_table(1.0 / 32768)  # matrix elements, quaternion components
_UNIT_NEG = _word_table(-1.0 / 32768)
_RADIANS = _word_table(math.pi / 32768)  # angles: full scale 180 degrees


class AscensionDecoder:
    """Bytes from an Ascension tracker in, `MagneticRecord` / `ExamineReply` out.

    - `group_mode`: records end with the bird's FBB address byte;
    - `addresses`: the configured birds; in group mode a record's address
      byte must name one of them; without group mode at most one, which every
      record is attributed to (none: address 0, a standalone unit);
    - `data_format`: POSITION/QUATERNION, POSITION/MATRIX or POSITION/ANGLES;
    - `button_mode`: each record carries a button byte (`MagneticRecord.button`);
    - `scale_inch`: position full scale, 36, 72 or 144 inch;
    - `byte_ns`: wire time of one byte (10 bits at the baud rate);
    - `strict`: confirm every record by the next phasing byte (see module doc);
    - `addressing`: "normal", "expanded" or "super-expanded", for the length
      of the FLOCK SYSTEM STATUS reply (14, 30, 126 bytes).
    """

    def __init__(
        self,
        *,
        group_mode: bool = False,
        addresses: Iterable[int] = (),
        data_format: DataFormat = DataFormat.POSITION_QUATERNION,
        button_mode: bool = False,
        scale_inch: int = 36,
        byte_ns: int = BYTE_NS_115200,
        strict: bool = False,
        addressing: str = "normal",
    ) -> None:
        self.counters = DecoderCounters()
        self.byte_ns = int(byte_ns)
        self.strict = bool(strict)
        self._events: list[MagneticEvent] = []
        self._buf = bytearray()
        self._chunks: list[tuple[int, int]] = []  # (end index in _buf, t_rx_ns) per chunk
        self._replies: deque[tuple[int, int]] = deque()  # announced (parameter, length)
        self._reply_buf = bytearray()
        self._in_sync = True  # a fresh line starts at a record boundary
        self._lost = False
        self._discarding = False  # the last discard ran to the end of the buffer
        self._scale_inch = 36
        self.addressing = "normal"
        self.configure(
            group_mode=group_mode,
            addresses=addresses,
            data_format=data_format,
            button_mode=button_mode,
            scale_inch=scale_inch,
            addressing=addressing,
        )

    # ------------------------------------------------------------ configuration

    def configure(
        self,
        *,
        group_mode: bool | None = None,
        addresses: Iterable[int] | None = None,
        data_format: DataFormat | None = None,
        button_mode: bool | None = None,
        scale_inch: int | None = None,
        addressing: str | None = None,
    ) -> None:
        """Change the record layout (arguments left None stay as they are).

        Bytes already buffered are kept, but then the decoder falls out of
        sync: the next record must be confirmed. Raises ValueError for a layout
        the decoder cannot read.
        """
        group = self.group_mode if group_mode is None else bool(group_mode)
        addrs = self.addresses if addresses is None else frozenset(int(a) for a in addresses)
        fmt = self.data_format if data_format is None else DataFormat(data_format)
        button = self.button_mode if button_mode is None else bool(button_mode)
        if addressing is not None:
            if addressing not in ADDRESSING_MODES:
                raise ValueError(
                    f"FBB addressing {addressing!r}: one of {', '.join(ADDRESSING_MODES)}"
                )
            self.addressing = addressing
        if fmt not in DECODABLE_FORMATS:
            raise ValueError(
                f"data format {fmt.name}: the decoder reads "
                + ", ".join(f.name for f in DECODABLE_FORMATS)
            )
        if group:
            if not addrs:
                raise ValueError("group mode needs the birds' FBB addresses")
            bad = sorted(a for a in addrs if not 1 <= a <= MAX_ADDRESS)
            if bad:
                raise ValueError(f"FBB addresses {bad} are outside 1-{MAX_ADDRESS}")
        elif len(addrs) > 1:
            raise ValueError(
                f"without group mode records carry no address: give one bird, not {sorted(addrs)}"
            )
        self.group_mode = group
        self.addresses = addrs
        self.data_format = fmt
        self.button_mode = button
        self._address = next(iter(addrs)) if (addrs and not group) else 0
        self._words = fmt.words
        self._size = fmt.data_bytes + int(button) + int(group)
        self._struct = struct.Struct("<" + "H" * self._words + "B" * (int(button) + int(group)))
        rest = self._size - 1 - int(group)
        if group:
            cls = b"".join(b"\\x%02x" % a for a in sorted(addrs))
            pattern = rb"(?:[\x80-\xff][\x00-\x7f]{%d}[%s])*" % (rest, cls)
        else:
            pattern = rb"(?:[\x80-\xff][\x00-\x7f]{%d})*" % rest
        self._run = re.compile(pattern)
        if self._buf:  # bytes cut to the old layout: find the boundary anew
            self._in_sync = False
        self.scale_inch = self._scale_inch if scale_inch is None else scale_inch

    @property
    def scale_inch(self) -> int:
        """Position full scale in inches; may be changed at any time."""
        return self._scale_inch

    @scale_inch.setter
    def scale_inch(self, value: int) -> None:
        self._pos_table = _word_table(position_m_per_count(value))
        self._scale_inch = int(value)

    @property
    def buffered_bytes(self) -> int:
        """Record bytes held for the next chunk (a partial or unconfirmed record)."""
        return len(self._buf)

    @property
    def record_size(self) -> int:
        """Bytes of one bird's record in the configured layout."""
        return self._size

    # ------------------------------------------------------------ events in/out

    def reset(self) -> None:
        """Forget buffered bytes, announced replies and undrained events."""
        self._buf.clear()
        self._chunks.clear()
        self._replies.clear()
        self._reply_buf.clear()
        self._events.clear()
        self._in_sync = True
        self._lost = False
        self._discarding = False

    def expect_reply(self, parameter: int, n_bytes: int | None = None) -> None:
        """Announce that the next bytes are the reply to `O parameter`.

        Its length comes from `examine.reply_size` (FLOCK SYSTEM STATUS from
        the configured addressing) unless `n_bytes` is given. Raises
        ValueError for a parameter of unknown reply length.
        """
        n = reply_size(parameter, self.addressing) if n_bytes is None else int(n_bytes)
        if n < 1:
            raise ValueError(f"a reply has at least one byte, not {n}")
        self._replies.append((int(parameter), n))

    def cancel_replies(self) -> None:
        """Drop announced replies still outstanding (after a time-out)."""
        self._replies.clear()
        self._reply_buf.clear()

    @property
    def replies_pending(self) -> int:
        """Announced replies not yet complete."""
        return len(self._replies)

    def drain(self) -> list[MagneticEvent]:
        """The events decoded since the last call, oldest first."""
        events = self._events
        self._events = []
        return events

    def receive_data(self, data: bytes, t_rx_ns: int) -> None:
        """Take one chunk as it came off the port, stamped on arrival."""
        if not data:
            return
        try:
            self._receive(data, int(t_rx_ns))
        except Exception:  # pragma: no cover - a bug must not end the read loop
            self.counters.malformed += 1
            self.counters.discarded_bytes += len(self._buf)
            self._buf.clear()
            self._chunks.clear()
            self._in_sync = False
            self._lost = True

    # ------------------------------------------------------------ internals

    def _receive(self, data: bytes, t_rx_ns: int) -> None:
        self.counters.bytes += len(data)
        if self._replies:
            data = self._take_replies(data, t_rx_ns)
            if not data:
                return
        buf = self._buf
        if not buf and self._in_sync and not self.strict:
            # Fast path for reads that hold whole records only (one record per
            # read is common on a paced line): the same decision _parse would
            # take, without copying the bytes through the buffer.
            size = self._size
            n = len(data)
            if n % size == 0 and (m := self._run.match(data)) is not None and m.end() == n:
                if n == size:  # one record: the chunk's time is its time
                    self._decode(data, (t_rx_ns,))
                    return
                count = n // size
                step = size * self.byte_ns
                first = t_rx_ns - (count - 1) * step
                times = range(first, t_rx_ns + 1, step) if step else [t_rx_ns] * count
                self._decode(bytes(data), times)
                return
        buf += data
        self._chunks.append((len(buf), t_rx_ns))
        consumed = self._parse()
        if consumed:
            del buf[:consumed]
            self._chunks = [(end - consumed, t) for end, t in self._chunks if end > consumed]

    def _take_replies(self, data: bytes, t_rx_ns: int) -> bytes:
        """Fill announced replies from the front of `data`; return the rest."""
        i = 0
        n = len(data)
        while self._replies and i < n:
            parameter, size = self._replies[0]
            take = min(size - len(self._reply_buf), n - i)
            self._reply_buf += data[i : i + take]
            i += take
            if len(self._reply_buf) == size:
                raw = bytes(self._reply_buf)
                self._reply_buf.clear()
                self._replies.popleft()
                t = t_rx_ns - (n - i) * self.byte_ns
                self._events.append(ExamineReply(parameter, decode_reply(parameter, raw), raw, t))
                self.counters.replies += 1
        return data[i:]

    def _parse(self) -> int:
        """Decode what the buffer holds; return how many bytes are used up."""
        buf = self._buf
        n = len(buf)
        size = self._size
        run = self._run.match
        bit7 = _BIT7.search
        i = 0
        while i < n:
            k = (run(buf, i).end() - i) // size  # consistent records back to back at i
            if k:
                if self.strict or (k == 1 and not self._in_sync):
                    end = i + k * size  # the last one needs its confirmation
                    if end >= n:
                        self._emit(i, k - 1)
                        i = end - size
                        break
                    if buf[end] < 0x80:
                        self._emit(i, k - 1)
                        i = end - size
                        i = self._discard(i, bit7(buf, i + 1), "phase")
                        continue
                self._emit(i, k)
                i += k * size
                continue
            if buf[i] < 0x80:  # no phasing bit where a record should start
                i = self._discard(i, bit7(buf, i + 1), "phase")
                continue
            m = bit7(buf, i + 1, i + size)
            if m is not None:  # a phasing bit inside the record
                i = self._discard(i, m, "phase")
                continue
            if n - i < size:
                break  # incomplete so far, and consistent so far
            # A full window without a stray phasing bit that the run did not
            # take: only the group-mode address byte can be wrong.
            i = self._discard(i, bit7(buf, i + size), "address")
        return i

    def _discard(self, i: int, found: re.Match[bytes] | None, kind: str) -> int:
        """Throw away bytes from `i` up to the next phasing byte (or all).

        Bytes without phasing bit at the start of a chunk that continue a
        discard which ran to the end of the previous chunk are the same
        error, not a new one: the counters do not depend on the chunking.
        """
        j = found.start() if found is not None else len(self._buf)
        c = self.counters
        c.discarded_bytes += j - i
        if kind == "address":
            c.address_errors += 1
        elif not (i == 0 and self._discarding and self._buf[0] < 0x80):
            c.phase_errors += 1
        self._discarding = found is None
        self._in_sync = False
        self._lost = True
        return j

    def _end_times(self, first_end: int, count: int) -> list[int]:
        """Arrival times of `count` records, the first ending at buffer index `first_end`."""
        size = self._size
        bns = self.byte_ns
        out: list[int] = []
        e = first_end
        for end_c, t_c in self._chunks:
            if e >= end_c:
                continue
            here = min(count - len(out), (end_c - 1 - e) // size + 1)
            t0 = t_c - (end_c - 1 - e) * bns
            step = size * bns
            out.extend(range(t0, t0 + here * step, step) if step else [t0] * here)
            e += here * size
            if len(out) == count:
                break
        return out

    def _emit(self, start: int, count: int) -> None:
        """Decode `count` consistent records back to back from buffer index `start`."""
        if count <= 0:
            return
        size = self._size
        self._decode(
            bytes(self._buf[start : start + count * size]),
            self._end_times(start + size - 1, count),
        )

    def _decode(self, data: bytes, times: Iterable[int]) -> None:
        """Turn consistent records back to back into events, one time stamp each."""
        count = len(data) // self._size
        words = self._words
        group = self.group_mode
        button = self.button_mode
        address = self._address
        P = self._pos_table
        out = self._events
        append = out.append
        rows = self._struct.iter_unpack(data)
        if self.data_format == DataFormat.POSITION_QUATERNION:
            Q = _UNIT
            N = _UNIT_NEG  # the conjugate's vector part
            if group and not button:
                for v, t in zip(rows, times, strict=True):
                    append(
                        MagneticRecord(
                            v[7],
                            (P[v[0]], P[v[1]], P[v[2]]),
                            (Q[v[3]], N[v[4]], N[v[5]], N[v[6]]),
                            t,
                            None,
                        )
                    )
            else:
                for v, t in zip(rows, times, strict=True):
                    append(
                        MagneticRecord(
                            v[-1] if group else address,
                            (P[v[0]], P[v[1]], P[v[2]]),
                            (Q[v[3]], N[v[4]], N[v[5]], N[v[6]]),
                            t,
                            v[7] if button else None,
                        )
                    )
        else:
            orient = _ORIENTATION[self.data_format]
            for v, t in zip(rows, times, strict=True):
                append(
                    MagneticRecord(
                        v[-1] if group else address,
                        (P[v[0]], P[v[1]], P[v[2]]),
                        orient(v),
                        t,
                        v[words] if button else None,
                    )
                )
        self.counters.records += count
        self._in_sync = True
        self._discarding = False
        if self._lost:
            self._lost = False
            self.counters.resyncs += 1


def _matrix_orientation(v: tuple[int, ...]) -> tuple[float, float, float, float]:
    """POSITION/MATRIX words 3-11 -> unit quaternion of R = M^T.

    The wire words are M column-major, which is R = M^T row-major.
    """
    S = _UNIT
    return matrix_to_quat(
        S[v[3]], S[v[4]], S[v[5]], S[v[6]], S[v[7]], S[v[8]], S[v[9]], S[v[10]], S[v[11]]
    )


def _angles_orientation(v: tuple[int, ...]) -> tuple[float, float, float, float]:
    """POSITION/ANGLES words 3-5 (azimuth, elevation, roll) -> unit quaternion."""
    A = _RADIANS
    return euler_zyx_to_quat(A[v[3]], A[v[4]], A[v[5]])


_ORIENTATION: dict[DataFormat, Callable[[tuple[int, ...]], tuple[float, float, float, float]]] = {
    DataFormat.POSITION_MATRIX: _matrix_orientation,
    DataFormat.POSITION_ANGLES: _angles_orientation,
}
