"""The LBT-1 sentence grammar: one frame, and the fields of every sentence type.

A frame is `$<TYPE>,<field>,...*<CRC>\\r\\n` (see
`protocols/laser-beacon-lbt1.md`). This module builds and checks single
frames and converts the fields of each sentence type both ways:

- encoders (`encode_*`, `build_sentence`) turn values into wire bytes; they
  serve the host (commands) and the emulated controller (replies, `LBPOS`,
  `LBERR`). They raise `ValueError` for values the wire cannot carry, because
  that is a bug in the caller, not line noise.
- `unframe` checks one candidate frame (terminator, CRC) and returns its body;
  the `parse_*` functions turn a body into values, or None when a field is
  missing or does not parse. They never raise: the decoder counts the None.

Units: positions are metres here and millimetres with exactly two decimals on
the wire. Parsing is strict, so that a sentence is either used whole or not
at all: decimal fields are ASCII digits only (leading zeros are accepted,
signs are not), positions are `-?<digits>.<two digits>` (no `+`, no exponent,
no other number of decimals), text fields are printable ASCII without `$`,
`*` or `,`, the CRC is four upper-case hex digits.
"""

from __future__ import annotations

import enum
import math
import operator
import re
from collections.abc import Iterable, Sequence

from hybridd.records import TransponderFix, TransponderStatus, Vec3

from .crc import crc16

MAX_SENTENCE_BYTES = 512  # including `$` and `\r\n`
U32_MAX = 2**32 - 1  # `seq` and `t_us` range and wrap
MAX_GROUPS = 16  # transponder groups per `LBPOS`
MAX_PT_ID = 64
STATUSES: tuple[TransponderStatus, ...] = ("V", "A", "B", "N")

NAK_MEANINGS: dict[int, str] = {1: "unknown command", 2: "bad CRC", 3: "bad argument"}
ERROR_MEANINGS: dict[int, str] = {
    1: "beacon A synchronisation lost",
    2: "beacon B synchronisation lost",
    3: "controller overrun: cycles were dropped",
}

_MM_PER_M = 1000.0

_TYPE_RE = re.compile(r"LB[A-Z]{3}")
_TEXT_RE = re.compile(rb"[\x20-\x23\x25-\x29\x2b\x2d-\x7e]*")  # printable, no $ * ,
_ERR_TEXT_RE = re.compile(rb"[\x20-\x23\x25-\x29\x2b-\x7e]*")  # printable, no $ *
_HEX4_RE = re.compile(rb"[0-9A-F]{4}")
_POS_RE = re.compile(
    rb"LBPOS,(\d+),(\d+),(\d+)"
    rb"((?:,\d+,(?:V,-?\d+\.\d\d,-?\d+\.\d\d,-?\d+\.\d\d|[ABN],,,))*)"
)


# ---------------------------------------------------------------- one frame


class FrameFault(enum.Enum):
    """Why `unframe` rejected a candidate frame."""

    MALFORMED = "malformed"  # no `\r\n` or `*` where they belong, CRC not 4 hex digits
    BAD_CRC = "bad CRC"  # well formed, but the CRC does not match the body


def build_sentence(type_: str, fields: Iterable[str]) -> bytes:
    """Frame `type_` and `fields` as one sentence, computing its CRC.

    This is the encoder of any sentence, known or not. Each field must be
    printable ASCII without `$`, `*` or `,` (an empty field means "no value").
    """
    if not _TYPE_RE.fullmatch(type_):
        raise ValueError(f"sentence type {type_!r} is not five upper-case letters starting LB")
    items = [type_]
    for value in fields:
        _check_text(value, "field", _TEXT_RE)
        items.append(value)
    return _frame(",".join(items).encode("ascii"))


def unframe(sentence: bytes) -> bytes | FrameFault:
    """Check one candidate frame (`$` ... `\\n`) and return its body.

    The body is what the CRC covers: every byte after `$` and before `*`.
    """
    if len(sentence) < 8 or sentence[-2] != 0x0D or sentence[-7] != 0x2A:
        return FrameFault.MALFORMED
    body = sentence[1:-7]
    crc_field = sentence[-6:-2]
    if crc_field == b"%04X" % crc16(body):
        return body
    if _HEX4_RE.fullmatch(crc_field):
        return FrameFault.BAD_CRC
    return FrameFault.MALFORMED


def _frame(body: bytes) -> bytes:
    sentence = b"$" + body + b"*%04X\r\n" % crc16(body)
    if len(sentence) > MAX_SENTENCE_BYTES:
        raise ValueError(
            f"sentence of {len(sentence)} bytes exceeds the LBT-1 limit of "
            f"{MAX_SENTENCE_BYTES}: {sentence[:40]!r}..."
        )
    return sentence


def _check_text(value: str, what: str, pattern: re.Pattern[bytes]) -> None:
    if not isinstance(value, str):
        raise TypeError(f"{what} must be str, not {type(value).__name__}")
    if not value.isascii() or not pattern.fullmatch(value.encode("ascii")):
        raise ValueError(f"{what} {value!r} holds characters LBT-1 cannot carry")


def _check_uint(value: int, what: str, lo: int = 0, hi: int = U32_MAX) -> str:
    """`value` as decimal text; any integer type (numpy's too), not bool or float."""
    if isinstance(value, bool):
        raise TypeError(f"{what} must be an integer, not bool")
    try:
        number = operator.index(value)
    except TypeError:
        raise TypeError(f"{what} must be an integer, not {type(value).__name__}") from None
    if not lo <= number <= hi:
        raise ValueError(f"{what} {number} is outside {lo}..{hi}")
    return str(number)


# ---------------------------------------------------------------- host to controller


def encode_command(verb: str, *args: str) -> bytes:
    """`$LBCMD,<verb>,<args>...`: any host command, known to the controller or not."""
    if not verb:
        raise ValueError("a command needs a verb")
    return build_sentence("LBCMD", (verb, *args))


CMD_INFO = encode_command("INFO")  # b"$LBCMD,INFO*8E88\r\n"
CMD_START = encode_command("START")  # b"$LBCMD,START*2370\r\n"
CMD_STOP = encode_command("STOP")  # b"$LBCMD,STOP*2060\r\n"
CMD_CLOCK_RESET = encode_command("CLOCK", "0")  # b"$LBCMD,CLOCK,0*B5AE\r\n"


def parse_command(body: bytes) -> tuple[str, tuple[str, ...]] | None:
    """(verb, args) of an `LBCMD` body, or None when it is not a readable command.

    An `LBCMD` without a verb gives `("", ())`; whether the verb and its
    arguments mean anything is the controller's business (`device.py`).
    """
    fields = body.split(b",")
    if fields[0] != b"LBCMD":
        return None
    if len(fields) == 1:
        return "", ()
    for field in fields:
        if not _TEXT_RE.fullmatch(field):
            return None
    text = [f.decode("ascii") for f in fields[1:]]
    return text[0], tuple(text[1:])


# ---------------------------------------------------------------- controller replies


def encode_info(model: str, serial: str, firmware: str, beacons: int, period_us: int) -> bytes:
    """`$LBINF,<model>,<serial>,<firmware>,<beacons>,<period_us>`."""
    return build_sentence(
        "LBINF",
        (
            model,
            serial,
            firmware,
            _check_uint(beacons, "beacons"),
            _check_uint(period_us, "period_us", lo=1),
        ),
    )


def encode_ack(verb: str) -> bytes:
    """`$LBACK,<verb>`: the command `verb` was accepted."""
    if not verb:
        raise ValueError("an LBACK needs a verb")
    return build_sentence("LBACK", (verb,))


def encode_nak(verb: str, code: int) -> bytes:
    """`$LBNAK,<verb or empty>,<code>`: 1 unknown command, 2 bad CRC, 3 bad argument."""
    return build_sentence("LBNAK", (verb, _check_uint(code, "NAK code")))


def encode_err(code: int, text: str) -> bytes:
    """`$LBERR,<code>,<text>`: 1/2 beacon A/B sync lost, 3 controller overrun.

    `text` may contain commas (it is the last field; the parser rejoins them).
    """
    _check_text(text, "error text", _ERR_TEXT_RE)
    return _frame(b"LBERR,%s,%s" % (_check_uint(code, "error code").encode(), text.encode()))


FixLike = TransponderFix | tuple[int, str, Vec3 | None]


def encode_pos(seq: int, t_us: int, fixes: Sequence[FixLike]) -> bytes:
    """`$LBPOS,<seq>,<t_us>,<n>{,<id>,<st>,<x>,<y>,<z>}`: one measurement cycle.

    `fixes` are `TransponderFix` records or `(pt_id, status, pos_m)` tuples,
    in ascending id order; `pos_m` (metres, beacon-A frame) is given exactly
    when status is "V". Positions go on the wire in millimetres, rounded to
    two decimals (so a decoded position is within 0.005 mm of `pos_m`).
    Raises ValueError when the sentence would exceed 512 bytes. Twelve PTs in
    view always fit (coordinates up to ±100 m); sixteen fit only within a few
    metres of beacon A (every coordinate at most 7 characters, `-999.99` or
    `9999.99`), a limit of the spec itself.
    """
    parts = [
        b"LBPOS",
        _check_uint(seq, "seq").encode(),
        _check_uint(t_us, "t_us").encode(),
        _check_uint(len(fixes), "number of transponders", hi=MAX_GROUPS).encode(),
    ]
    last_id = 0
    for fix in fixes:
        pt_id, status, pos_m = (
            (fix.pt_id, fix.status, fix.pos_m) if isinstance(fix, TransponderFix) else fix
        )
        id_text = _check_uint(pt_id, "pt_id", lo=1, hi=MAX_PT_ID)
        if int(id_text) <= last_id:
            raise ValueError(f"transponder ids must ascend: {id_text} after {last_id}")
        last_id = int(id_text)
        if status not in STATUSES:
            raise ValueError(f"status {status!r} is not one of V, A, B, N")
        if (status == "V") != (pos_m is not None):
            raise ValueError(f"PT {id_text}: a position is given exactly when status is V")
        parts += (id_text.encode(), status.encode())
        if pos_m is None:
            parts += (b"", b"", b"")
        else:
            if len(pos_m) != 3:
                raise ValueError(f"PT {id_text}: pos_m must have three coordinates")
            parts += (_mm_field(pos_m[0]), _mm_field(pos_m[1]), _mm_field(pos_m[2]))
    return _frame(b",".join(parts))


def _mm_field(x_m: float) -> bytes:
    if not math.isfinite(x_m):
        raise ValueError(f"position {x_m!r} is not finite")
    text = f"{x_m * _MM_PER_M:.2f}"
    return b"0.00" if text == "-0.00" else text.encode()


# ---------------------------------------------------------------- parsers


def _uint(field: bytes, lo: int = 0, hi: int = U32_MAX) -> int | None:
    if not field.isdigit():  # ASCII digits only; empty is not a number
        return None
    value = int(field)
    return value if lo <= value <= hi else None


def _text(field: bytes) -> str | None:
    return field.decode("ascii") if _TEXT_RE.fullmatch(field) else None


def _make_unseen_fixes() -> dict[bytes, tuple[TransponderFix, ...]]:
    # Fixes without a position are immutable and few: share them.
    table: dict[bytes, tuple[TransponderFix, ...]] = {}
    for status in ("A", "B", "N"):
        row = [TransponderFix(0, status, None)]  # index 0 unused (ids start at 1)
        row += [TransponderFix(i, status, None) for i in range(1, MAX_PT_ID + 1)]
        table[status.encode()] = tuple(row)
    return table


_UNSEEN = _make_unseen_fixes()


def parse_pos(body: bytes) -> tuple[int, int, tuple[TransponderFix, ...]] | None:
    """(seq, t_us, fixes) of an `LBPOS` body, or None when any field is wrong.

    Checks every rule of the spec: seq and t_us in 0..2**32-1, n in 0..16 and
    exactly n groups, ids 1..64 ascending, st in V A B N, x y z present iff V.
    """
    m = _POS_RE.fullmatch(body)
    if m is None:
        return None
    seq = int(m[1])
    t_us = int(m[2])
    n = int(m[3])
    if seq > U32_MAX or t_us > U32_MAX or n > MAX_GROUPS:
        return None
    groups = m[4].split(b",")  # groups[0] is the empty text before the first comma
    if len(groups) != 1 + 5 * n:
        return None
    fixes = []
    last_id = 0
    for i in range(1, len(groups), 5):
        pt_id = int(groups[i])
        if pt_id <= last_id or pt_id > MAX_PT_ID:
            return None
        last_id = pt_id
        status = groups[i + 1]
        if status == b"V":
            pos_m = (
                float(groups[i + 2]) / _MM_PER_M,
                float(groups[i + 3]) / _MM_PER_M,
                float(groups[i + 4]) / _MM_PER_M,
            )
            fixes.append(TransponderFix(pt_id, "V", pos_m))
        else:
            fixes.append(_UNSEEN[status][pt_id])
    return seq, t_us, tuple(fixes)


def parse_info(body: bytes) -> tuple[str, str, str, int, int] | None:
    """(model, serial, firmware, beacons, period_us) of an `LBINF` body, or None."""
    fields = body.split(b",")
    if len(fields) != 6 or fields[0] != b"LBINF":
        return None
    model, serial, firmware = _text(fields[1]), _text(fields[2]), _text(fields[3])
    beacons = _uint(fields[4])
    period_us = _uint(fields[5], lo=1)
    if model is None or serial is None or firmware is None or beacons is None or period_us is None:
        return None
    return model, serial, firmware, beacons, period_us


def parse_ack(body: bytes) -> str | None:
    """The verb of an `LBACK` body (non-empty), or None."""
    fields = body.split(b",")
    if len(fields) != 2 or fields[0] != b"LBACK":
        return None
    verb = _text(fields[1])
    return verb or None


def parse_nak(body: bytes) -> tuple[str, int] | None:
    """(verb, code) of an `LBNAK` body, or None. The verb may be empty."""
    fields = body.split(b",")
    if len(fields) != 3 or fields[0] != b"LBNAK":
        return None
    verb = _text(fields[1])
    code = _uint(fields[2])
    if verb is None or code is None:
        return None
    return verb, code


def parse_err(body: bytes) -> tuple[int, str] | None:
    """(code, text) of an `LBERR` body, or None. Commas in the text are kept."""
    fields = body.split(b",", 2)
    if len(fields) != 3 or fields[0] != b"LBERR":
        return None
    code = _uint(fields[1])
    if code is None or not _ERR_TEXT_RE.fullmatch(fields[2]):
        return None
    return code, fields[2].decode("ascii")
