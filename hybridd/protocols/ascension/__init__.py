"""The Ascension RS-232 protocol (Flock of Birds, MotionStar), both sides, sans-I/O.

Host side: `AscensionDecoder` (bytes -> `MagneticRecord` / `ExamineReply`),
`commands` (command bytes), `ascension_startup` / `ascension_probe` (action
generators for any transport). Device side: `AscensionDeviceProtocol`
(command parser, flock state, record encoder), used by the emulator.

Modules: `wire` (constants, word packing, scales, prefixes), `examine` (reply
lengths and meanings), `orientation` (quaternion / matrix / angle
conversions), `encoding` (pose -> record bytes), `decoder`, `commands`,
`startup`, `device`. The spec is `shared/protocols/ascension-rs232.md`.
"""

from . import commands
from .decoder import DECODABLE_FORMATS, AscensionDecoder
from .device import AscensionDeviceProtocol, BirdState
from .encoding import encode_record, record_words
from .examine import (
    BirdStatus,
    FlockUnitStatus,
    decode_reply,
    flock_unit,
    reply_size,
)
from .startup import ascension_probe, ascension_startup, check_receivers, reply_to
from .wire import (
    BYTE_NS_115200,
    HEMISPHERES,
    INCH_M,
    SCALES_INCH,
    Command,
    DataFormat,
    Parameter,
    byte_ns,
    error_text,
    fbb_prefix,
    pack_word,
    record_size,
    unpack_word,
)

__all__ = [
    "BYTE_NS_115200",
    "DECODABLE_FORMATS",
    "HEMISPHERES",
    "INCH_M",
    "SCALES_INCH",
    "AscensionDecoder",
    "AscensionDeviceProtocol",
    "BirdState",
    "BirdStatus",
    "Command",
    "DataFormat",
    "FlockUnitStatus",
    "Parameter",
    "ascension_probe",
    "ascension_startup",
    "byte_ns",
    "check_receivers",
    "commands",
    "decode_reply",
    "encode_record",
    "error_text",
    "fbb_prefix",
    "flock_unit",
    "pack_word",
    "record_size",
    "record_words",
    "reply_size",
    "reply_to",
    "unpack_word",
]
