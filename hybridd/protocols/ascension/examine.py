"""EXAMINE VALUE replies: how long each is and what its bytes mean.

A reply is not framed: no phasing bit, no length, no checksum. The host must
know how many bytes to take, so the driver announces each `O p` it sends
(`AscensionDecoder.expect_reply`) and the length comes from `reply_size`.
Words in replies are plain 16-bit little-endian, bytes are bytes.

`decode_reply` gives each parameter's value a useful Python form; the
`BirdStatus` and `FlockUnitStatus` helpers spell out the bits of the two
status replies. The device side (`device.py`) builds replies with the
inverse `encode_*` helpers kept next to them here.
"""

from __future__ import annotations

from dataclasses import dataclass

from .wire import ADDRESSING_BY_CODE, DataFormat, Parameter, flock_status_size

REPLY_BYTES: dict[int, int] = {
    Parameter.BIRD_STATUS: 2,
    Parameter.SOFTWARE_REVISION: 2,
    Parameter.CRYSTAL_SPEED: 2,
    Parameter.POSITION_SCALING: 2,
    Parameter.MEASUREMENT_RATE_COUNT: 2,
    Parameter.ERROR_CODE: 1,
    Parameter.MODEL_ID: 10,
    Parameter.EXPANDED_ERROR_CODE: 2,
    Parameter.FBB_ADDRESSING_MODE: 1,
    Parameter.FBB_ADDRESS: 1,
    Parameter.GROUP_MODE: 1,
}
"""Reply length per parameter; FLOCK SYSTEM STATUS depends on the addressing."""

MODEL_ID_BYTES = 10


def reply_size(parameter: int, addressing: str = "normal") -> int:
    """Bytes in the reply to `O parameter` (FLOCK SYSTEM STATUS: 14 / 30 / 126)."""
    if parameter == Parameter.FLOCK_SYSTEM_STATUS:
        return flock_status_size(addressing)
    try:
        return REPLY_BYTES[parameter]
    except KeyError:
        raise ValueError(f"reply length of EXAMINE parameter {parameter} is not known") from None


def decode_reply(parameter: int, raw: bytes) -> object:
    """The meaning of a reply's bytes.

    - BIRD STATUS, POSITION SCALING, MEASUREMENT RATE COUNT: the word as an int
      (see `BirdStatus.from_word`, `wire.scale_from_position_scaling`);
    - SOFTWARE REVISION: (major, minor);
    - CRYSTAL SPEED: MHz (byte 0);
    - ERROR CODE, FBB ADDRESS, GROUP MODE: the byte as an int;
    - FBB ADDRESSING MODE: 0, 1 or 3; an ASCII digit ('0', '1', '3') is read as
      that number too, because drivers disagree about the form;
    - MODEL ID: the ASCII text with its padding stripped;
    - EXPANDED ERROR CODE: (code, address);
    - FLOCK SYSTEM STATUS: a tuple with one status byte per address, index 0
      for address 1 (see `FlockUnitStatus.from_byte`).
    """
    p = parameter
    if p == Parameter.MODEL_ID:
        return raw.decode("ascii", "replace").strip(" \x00")
    if p == Parameter.FLOCK_SYSTEM_STATUS:
        return tuple(raw)
    if p == Parameter.SOFTWARE_REVISION or p == Parameter.EXPANDED_ERROR_CODE:
        return (raw[0], raw[1])
    if p == Parameter.CRYSTAL_SPEED:
        return raw[0]
    if p == Parameter.FBB_ADDRESSING_MODE:
        b = raw[0]
        return b - 0x30 if 0x30 <= b <= 0x39 else b
    if len(raw) == 2:
        return raw[0] | raw[1] << 8
    if len(raw) == 1:
        return raw[0]
    return bytes(raw)


def addressing_name(code: int) -> str | None:
    """FBB ADDRESSING MODE value -> "normal" / "expanded" / "super-expanded"."""
    return ADDRESSING_BY_CODE.get(code)


# ---------------------------------------------------------------- bird status


@dataclass(frozen=True, slots=True)
class BirdStatus:
    """The bits of a BIRD STATUS word (`O 0`)."""

    master: bool  # bit 15
    initialised: bool  # bit 14
    error: bool  # bit 13
    running: bool  # bit 12
    sleeping: bool  # bit 5
    data_format: DataFormat | int  # bits 1-4 (an int if the code is not a known format)
    streaming: bool  # bit 0: 1 stream mode, 0 point mode

    @classmethod
    def from_word(cls, word: int) -> BirdStatus:
        code = (word >> 1) & 0x0F
        try:
            fmt: DataFormat | int = DataFormat(code)
        except ValueError:
            fmt = code
        return cls(
            master=bool(word & 0x8000),
            initialised=bool(word & 0x4000),
            error=bool(word & 0x2000),
            running=bool(word & 0x1000),
            sleeping=bool(word & 0x0020),
            data_format=fmt,
            streaming=bool(word & 0x0001),
        )

    def to_word(self) -> int:
        return (
            self.master << 15
            | self.initialised << 14
            | self.error << 13
            | self.running << 12
            | self.sleeping << 5
            | (int(self.data_format) & 0x0F) << 1
            | int(self.streaming)
        )


# ---------------------------------------------------------------- flock status

FLOCK_ACCESSIBLE = 0x80
FLOCK_RUNNING = 0x40
FLOCK_RECEIVER = 0x20
FLOCK_ERC = 0x10
FLOCK_TRANSMITTER_MASK = 0x0F


@dataclass(frozen=True, slots=True)
class FlockUnitStatus:
    """One address's byte of FLOCK SYSTEM STATUS (`O 36`)."""

    accessible: bool  # 0x80
    running: bool  # 0x40
    has_receiver: bool  # 0x20
    erc: bool  # 0x10: an extended-range controller
    transmitter_bits: int  # low bits: a transmitter is present

    @classmethod
    def from_byte(cls, b: int) -> FlockUnitStatus:
        return cls(
            accessible=bool(b & FLOCK_ACCESSIBLE),
            running=bool(b & FLOCK_RUNNING),
            has_receiver=bool(b & FLOCK_RECEIVER),
            erc=bool(b & FLOCK_ERC),
            transmitter_bits=b & FLOCK_TRANSMITTER_MASK,
        )

    def to_byte(self) -> int:
        return (
            FLOCK_ACCESSIBLE * self.accessible
            | FLOCK_RUNNING * self.running
            | FLOCK_RECEIVER * self.has_receiver
            | FLOCK_ERC * self.erc
            | (self.transmitter_bits & FLOCK_TRANSMITTER_MASK)
        )


def flock_unit(status: tuple[int, ...], address: int) -> FlockUnitStatus | None:
    """The FLOCK SYSTEM STATUS entry of one address, None if the reply is too short."""
    if not 1 <= address <= len(status):
        return None
    return FlockUnitStatus.from_byte(status[address - 1])


# ---------------------------------------------------------------- device side


def encode_word(value: int) -> bytes:
    """A reply word: plain 16-bit little-endian."""
    return bytes((value & 0xFF, (value >> 8) & 0xFF))


def encode_model_id(model_id: str) -> bytes:
    """MODEL ID reply: ASCII, space padded (or cut) to 10 bytes."""
    return model_id.encode("ascii", "replace")[:MODEL_ID_BYTES].ljust(MODEL_ID_BYTES, b" ")
