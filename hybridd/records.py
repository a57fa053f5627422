"""Typed records that the device decoders emit and the rest of hybridd consumes.

These are the measurement types of the data flow (`decoder -> clock mapping ->
estimator`). They are plain, immutable and cheap to build, because the
decoders produce hundreds of thousands of them per second. Units are SI;
frames are named as in the design notes (`T_a_b` maps frame b into frame a).

Time stamps: every record carries `t_rx_ns`, the host's estimate (monotonic
nanoseconds, `time.monotonic_ns()`) of when the record's *last* byte arrived.
The transport stamps each read chunk on arrival; the decoder back-dates each
record inside the chunk by the wire time of the bytes that followed it. The
measurement time proper (`t_meas_ns`) is derived later by the clock mapping,
which knows each device's latency and clock.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Literal

Vec3 = tuple[float, float, float]
QuatWXYZ = tuple[float, float, float, float]

# HOT_PATH_NOTE: the records made for every reading (MagneticRecord, LaserCycle and its
# TransponderFix) are values that nothing changes after the decoder made them, but they
# are not declared frozen: a frozen dataclass's __init__ sets each field through
# object.__setattr__, 0.6 us a record against 0.15, 4-5 % of a replay's time.


# ---------------------------------------------------------------- magnetic


@dataclass(slots=True)  # values, not frozen: see HOT_PATH_NOTE
class MagneticRecord:
    """One receiver's reading from an Ascension-style magnetic tracker.

    `pos_m` is the receiver origin in the transmitter frame (metres);
    `quat_wxyz` is the receiver's orientation in the transmitter frame, that
    is the rotation part of `T_transmitter_rx`. (The wire quaternion rotates
    transmitter vectors into the receiver frame; the decoder conjugates it.)
    `address` is the FBB address (0 for a standalone unit).
    """

    address: int
    pos_m: Vec3
    quat_wxyz: QuatWXYZ
    t_rx_ns: int
    button: int | None = None


@dataclass(frozen=True, slots=True)
class ExamineReply:
    """The reply to an EXAMINE VALUE (`O p`) command.

    `value` is the decoded meaning (an int, a str for the model id, a tuple of
    per-address status bytes for FLOCK SYSTEM STATUS); `raw` keeps the bytes.
    """

    parameter: int
    value: object
    raw: bytes
    t_rx_ns: int


# ---------------------------------------------------------------- laser

TransponderStatus = Literal["V", "A", "B", "N"]


@dataclass(slots=True)  # values, not frozen: see HOT_PATH_NOTE
class TransponderFix:
    """One position transponder in one laser cycle.

    `status`: V seen by both beacons (position valid), A or B by one beacon
    only, N by neither. `pos_m` is the PT position in the beacon-A frame in
    metres, present only when `status == "V"`.
    """

    pt_id: int
    status: TransponderStatus
    pos_m: Vec3 | None


@dataclass(slots=True)  # values, not frozen: see HOT_PATH_NOTE
class LaserCycle:
    """One LBT-1 measurement cycle (`$LBPOS`).

    `t_us` is the controller clock as sent (wraps at 2**32); `t_device_us` is
    the same clock unwrapped by the decoder (monotonic over the session).
    `lost_cycles` counts the cycles missing before this one (a `seq` jump);
    `wire_bytes` is the sentence's length on the wire, `$` to `\n`, which
    dates its first byte.
    """

    seq: int
    t_us: int
    t_device_us: int
    fixes: tuple[TransponderFix, ...]
    t_rx_ns: int
    lost_cycles: int = 0
    wire_bytes: int = 0


@dataclass(frozen=True, slots=True)
class LaserInfo:
    """`$LBINF`: the controller's identity and nominal period."""

    model: str
    serial: str
    firmware: str
    beacons: int
    period_us: int
    t_rx_ns: int


@dataclass(frozen=True, slots=True)
class LaserAck:
    """`$LBACK,<verb>`: a command was accepted."""

    verb: str
    t_rx_ns: int


@dataclass(frozen=True, slots=True)
class LaserNak:
    """`$LBNAK,<verb>,<code>`: 1 unknown command, 2 bad CRC, 3 bad argument."""

    verb: str
    code: int
    t_rx_ns: int


@dataclass(frozen=True, slots=True)
class LaserError:
    """`$LBERR,<code>,<text>`: 1/2 beacon A/B sync lost, 3 controller overrun."""

    code: int
    text: str
    t_rx_ns: int


# ---------------------------------------------------------------- counters


@dataclass(slots=True)
class DecoderCounters:
    """What a decoder has seen; the transport reports these per port.

    Both protocols share one type so that status output is uniform; a field a
    protocol has no use for stays 0.
    """

    bytes: int = 0
    records: int = 0  # data records emitted (MagneticRecord / LaserCycle)
    replies: int = 0  # non-data events emitted (acks, info, examine replies ...)
    discarded_bytes: int = 0  # bytes thrown away while (re)synchronising
    crc_errors: int = 0  # LBT-1 sentences with a bad CRC
    malformed: int = 0  # sentences / records that failed to parse
    phase_errors: int = 0  # Ascension: phasing bit where none belongs, or missing
    address_errors: int = 0  # Ascension: group-mode address byte names no configured bird
    resyncs: int = 0  # times the decoder lost and regained its place
    lost_cycles: int = 0  # LBT-1: cycles missing according to `seq`
    device_errors: int = 0  # LBT-1: `$LBERR` sentences received

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


MagneticEvent = MagneticRecord | ExamineReply
LaserEvent = LaserCycle | LaserInfo | LaserAck | LaserNak | LaserError
