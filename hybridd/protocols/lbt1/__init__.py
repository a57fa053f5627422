"""LBT-1, the laser beacon controller's serial protocol: both sides, sans-I/O.

Modules, one job each:

- `crc`: CRC-16/CCITT-FALSE.
- `sentences`: one frame (`$TYPE,fields*CRC\\r\\n`) and the fields of every
  sentence type, encoders and strict parsers; the command constants.
- `scanner`: cuts a byte stream into candidate sentences (resync rules).
- `decoder`: host side, controller bytes in, `LaserEvent` records out
  (seq gaps, `t_us` unwrap, back-dated `t_rx_ns`, counters).
- `startup`: start-up / probe / stop dialogues as action generators.
- `device`: controller side, for the emulator.

The spec is `protocols/laser-beacon-lbt1.md` in the shared project notes.
"""

from .crc import crc16, crc16_reference
from .decoder import BYTE_NS_115200, LaserDecoder
from .device import LaserControllerProtocol
from .scanner import SentenceScanner
from .sentences import (
    CMD_CLOCK_RESET,
    CMD_INFO,
    CMD_START,
    CMD_STOP,
    ERROR_MEANINGS,
    MAX_SENTENCE_BYTES,
    NAK_MEANINGS,
    FixLike,
    FrameFault,
    build_sentence,
    encode_ack,
    encode_command,
    encode_err,
    encode_info,
    encode_nak,
    encode_pos,
    parse_ack,
    parse_command,
    parse_err,
    parse_info,
    parse_nak,
    parse_pos,
    unframe,
)
from .startup import laser_probe, laser_startup, laser_stop

__all__ = [
    "BYTE_NS_115200",
    "CMD_CLOCK_RESET",
    "CMD_INFO",
    "CMD_START",
    "CMD_STOP",
    "ERROR_MEANINGS",
    "MAX_SENTENCE_BYTES",
    "NAK_MEANINGS",
    "FixLike",
    "FrameFault",
    "LaserControllerProtocol",
    "LaserDecoder",
    "SentenceScanner",
    "build_sentence",
    "crc16",
    "crc16_reference",
    "encode_ack",
    "encode_command",
    "encode_err",
    "encode_info",
    "encode_nak",
    "encode_pos",
    "laser_probe",
    "laser_startup",
    "laser_stop",
    "parse_ack",
    "parse_command",
    "parse_err",
    "parse_info",
    "parse_nak",
    "parse_pos",
    "unframe",
]
