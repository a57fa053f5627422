"""What travels on an Ascension RS-232 line: command bytes, codes, word packing.

Everything here is a fact of the wire (`shared/protocols/ascension-rs232.md`),
with no state: the command and parameter numbers, the data formats and their
record sizes, the hemisphere bytes, the error texts, the 14-bit word packing
with its phasing bit, the position scales and the RS232-TO-FBB prefixes. Both
sides of the line (host decoder and encoder, emulated device) build on it.
"""

from __future__ import annotations

from enum import IntEnum

INCH_M = 0.0254
"""One inch in metres: positions are inches on the wire, metres inside."""

BYTE_NS_115200 = 86806
"""Wire time of one byte at 115200 baud, 8N1 (10 bits), in nanoseconds."""

WORD_FULL_SCALE = 32768
"""A word W stands for `W / 32768` of its quantity's full scale."""

PHASING_BIT = 0x80


def byte_ns(baudrate: int) -> int:
    """Wire time of one byte at `baudrate`, 8N1 (10 bits), in nanoseconds."""
    return round(10e9 / baudrate)


# ---------------------------------------------------------------- commands


class Command(IntEnum):
    """Single-byte host commands (some take data bytes, see `commands.py`)."""

    STREAM = 0x40  # '@'
    POINT = 0x42  # 'B'; also ends STREAM
    RUN = 0x46  # 'F'
    SLEEP = 0x47  # 'G'
    HEMISPHERE = 0x4C  # 'L' axis sign
    BUTTON_MODE = 0x4D  # 'M' 0/1
    EXAMINE = 0x4F  # 'O' parameter
    CHANGE = 0x50  # 'P' parameter data...
    REPORT_EVERY_1 = 0x51  # 'Q'
    REPORT_EVERY_2 = 0x52  # 'R'
    REPORT_EVERY_8 = 0x53  # 'S'
    REPORT_EVERY_32 = 0x54  # 'T'
    POSITION = 0x56  # 'V'
    ANGLES = 0x57  # 'W'
    MATRIX = 0x58  # 'X'
    POSITION_ANGLES = 0x59  # 'Y', the power-up default
    POSITION_MATRIX = 0x5A  # 'Z'
    QUATERNION = 0x5C  # '\'
    POSITION_QUATERNION = 0x5D  # ']'
    FBB_RESET = 0x2F  # '/'; wait about 600 ms after


REPORT_RATE_COMMANDS: dict[int, Command] = {
    1: Command.REPORT_EVERY_1,
    2: Command.REPORT_EVERY_2,
    8: Command.REPORT_EVERY_8,
    32: Command.REPORT_EVERY_32,
}
"""Report every n-th measurement while streaming -> the command."""


class Parameter(IntEnum):
    """EXAMINE VALUE / CHANGE VALUE parameter numbers."""

    BIRD_STATUS = 0
    SOFTWARE_REVISION = 1
    CRYSTAL_SPEED = 2
    POSITION_SCALING = 3
    MEASUREMENT_RATE_COUNT = 6
    ERROR_CODE = 10
    MODEL_ID = 15
    EXPANDED_ERROR_CODE = 16
    FBB_ADDRESSING_MODE = 19
    FBB_ADDRESS = 21
    GROUP_MODE = 35
    FLOCK_SYSTEM_STATUS = 36
    FBB_AUTO_CONFIG = 50


def parameter_name(parameter: int) -> str:
    """`MODEL ID` for 15, `parameter 99` for one this module does not know."""
    try:
        return Parameter(parameter).name.replace("_", " ")
    except ValueError:
        return f"parameter {parameter}"


CHANGE_DATA_BYTES: dict[int, int] = {
    Parameter.POSITION_SCALING: 2,
    Parameter.MEASUREMENT_RATE_COUNT: 2,
    Parameter.GROUP_MODE: 1,
    Parameter.FBB_AUTO_CONFIG: 1,
}
"""Data bytes that follow `P p` for the parameters hybridd can change."""


# ---------------------------------------------------------------- data formats


class DataFormat(IntEnum):
    """Data-format codes (bird status bits 1-4); command byte = 'V' - 1 + code."""

    POSITION = 1
    ANGLES = 2
    MATRIX = 3
    POSITION_ANGLES = 4
    POSITION_MATRIX = 5
    QUATERNION = 7
    POSITION_QUATERNION = 8

    @property
    def command(self) -> int:
        """The command byte that selects this format."""
        return Command.POSITION - 1 + self.value

    @property
    def words(self) -> int:
        """16-bit data words in one record of this format."""
        return FORMAT_WORDS[self]

    @property
    def data_bytes(self) -> int:
        """Bytes of data words in one record (no button or address byte)."""
        return 2 * FORMAT_WORDS[self]

    @property
    def has_position(self) -> bool:
        return self in _WITH_POSITION

    @classmethod
    def from_command(cls, command: int) -> DataFormat | None:
        """The format a command byte selects, or None."""
        try:
            return cls(command - Command.POSITION + 1)
        except ValueError:
            return None


FORMAT_WORDS: dict[DataFormat, int] = {
    DataFormat.POSITION: 3,
    DataFormat.ANGLES: 3,
    DataFormat.MATRIX: 9,
    DataFormat.POSITION_ANGLES: 6,
    DataFormat.POSITION_MATRIX: 12,
    DataFormat.QUATERNION: 4,
    DataFormat.POSITION_QUATERNION: 7,
}

_WITH_POSITION = frozenset(
    {
        DataFormat.POSITION,
        DataFormat.POSITION_ANGLES,
        DataFormat.POSITION_MATRIX,
        DataFormat.POSITION_QUATERNION,
    }
)


def record_size(data_format: DataFormat, *, button_mode: bool, group_mode: bool) -> int:
    """Bytes of one bird's record: data words, button byte, FBB address byte."""
    return data_format.data_bytes + int(button_mode) + int(group_mode)


# ---------------------------------------------------------------- hemispheres

HEMISPHERES: dict[str, bytes] = {
    "front": b"\x00\x00",  # +X
    "aft": b"\x00\x01",  # -X
    "upper": b"\x0c\x01",  # -Z
    "lower": b"\x0c\x00",  # +Z
    "left": b"\x06\x01",  # -Y
    "right": b"\x06\x00",  # +Y
}
"""Hemisphere name -> the `L` command's axis and sign bytes."""

HEMISPHERE_AXES: dict[str, tuple[int, int]] = {
    "front": (0, +1),
    "aft": (0, -1),
    "upper": (2, -1),
    "lower": (2, +1),
    "left": (1, -1),
    "right": (1, +1),
}
"""Hemisphere name -> (axis index, sign) of the half space it selects."""

HEMISPHERE_BY_BYTES: dict[bytes, str] = {v: k for k, v in HEMISPHERES.items()}


# ---------------------------------------------------------------- addressing

ADDRESSING_MODES: dict[str, tuple[int, int]] = {
    "normal": (0, 14),
    "expanded": (1, 30),
    "super-expanded": (3, 126),
}
"""FBB addressing mode -> (FBB ADDRESSING MODE value, highest address).

The highest address is also the length of the FLOCK SYSTEM STATUS reply.
"""

ADDRESSING_BY_CODE: dict[int, str] = {code: name for name, (code, _) in ADDRESSING_MODES.items()}

MAX_ADDRESS = 126


def flock_status_size(addressing: str) -> int:
    """Length of the FLOCK SYSTEM STATUS reply: 14, 30 or 126 bytes."""
    try:
        return ADDRESSING_MODES[addressing][1]
    except KeyError:
        raise ValueError(
            f"unknown FBB addressing mode {addressing!r}: one of {', '.join(ADDRESSING_MODES)}"
        ) from None


def fbb_prefix(address: int) -> bytes:
    """The RS232 TO FBB prefix that sends the next command to bird `address`.

    0xF0+a for birds 1-15, 0xE0+(a-16) for 16-30, 0xA0 then a for 31-126.
    """
    if 1 <= address <= 15:
        return bytes((0xF0 + address,))
    if 16 <= address <= 30:
        return bytes((0xE0 + address - 16,))
    if 31 <= address <= MAX_ADDRESS:
        return bytes((0xA0, address))
    raise ValueError(f"FBB address {address} is outside 1-{MAX_ADDRESS}")


SUPER_EXPANDED_PREFIX = 0xA0


# ---------------------------------------------------------------- words


def pack_word(word: int, first: bool = False) -> bytes:
    """Two record bytes for a 16-bit word: its top 14 bits, low byte first.

    `first` sets the phasing bit (the first byte of a bird's record). The two
    least significant bits of `word` do not travel.
    """
    lo = (word >> 2) & 0x7F
    if first:
        lo |= PHASING_BIT
    return bytes((lo, (word >> 9) & 0x7F))


def unpack_word(lo: int, hi: int) -> int:
    """The signed 16-bit word of two record bytes (phasing bit ignored)."""
    w = ((hi & 0x7F) << 9) | ((lo & 0x7F) << 2)
    return w - 0x10000 if w & 0x8000 else w


def to_word(value: float, full_scale: float) -> int:
    """`value` as a signed word of `full_scale`: rounded, saturated to int16."""
    w = round(value * WORD_FULL_SCALE / full_scale)
    return -32768 if w < -32768 else min(w, 32767)


def to_word_wrapped(value: float, full_scale: float) -> int:
    """`value` as a signed word, wrapped modulo the word (angles: 180° is -180°)."""
    w = round(value * WORD_FULL_SCALE / full_scale)
    return ((w + 32768) & 0xFFFF) - 32768


# ---------------------------------------------------------------- scales

SCALES_INCH = (36, 72, 144)
"""Position full scales: 36 inch (POSITION SCALING 0), 72 inch (1), 144 inch
(extended-range transmitter)."""

ANGLE_FULL_SCALE_DEG = 180.0
UNIT_FULL_SCALE = 1.0  # matrix elements and quaternion components


def position_m_per_count(scale_inch: int) -> float:
    """Metres per word count at a given full scale (36, 72 or 144 inch)."""
    check_scale(scale_inch)
    return scale_inch * INCH_M / WORD_FULL_SCALE


def check_scale(scale_inch: int) -> int:
    if scale_inch not in SCALES_INCH:
        raise ValueError(f"position scale {scale_inch!r} inch: one of 36, 72, 144")
    return scale_inch


def scale_from_position_scaling(value: int) -> int:
    """POSITION SCALING reply -> full scale in inches (0: 36, 1: 72)."""
    return 72 if value == 1 else 36


# ---------------------------------------------------------------- error codes

ERROR_TEXTS: dict[int, str] = {
    0: "none",
    1: "RAM",
    2: "non-volatile write",
    3: "EEPROM configuration",
    4: "transmitter EEPROM",
    5: "receiver EEPROM",
    6: "invalid RS-232 command",
    7: "not FBB master",
    8: "no birds active",
    9: "not initialised",
    10: "FBB receive error, intra-bird bus",
    11: "RS-232 overrun or framing",
    12: "FBB receive error, host bus",
    13: "no FBB response from an address",
    14: "invalid FBB host command",
    15: "FBB run time",
    16: "invalid CPU speed",
    17: "slave no data",
    18: "illegal baud",
    19: "slave acknowledge",
    **{code: "CPU fault" for code in range(20, 28)},
    28: "CRT sync",
    29: "transmitter not active",
    30: "extended-range transmitter not attached",
    31: "CPU time overflow",
    32: "receiver saturated",
    33: "slave configuration",
    34: "watchdog",
    35: "over-temperature",
}


def error_text(code: int) -> str:
    """The meaning of an ERROR CODE value (`unknown error 99` if not listed)."""
    return ERROR_TEXTS.get(code, f"unknown error {code}")
