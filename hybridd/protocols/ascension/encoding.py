"""Build one bird's record bytes from a pose: the inverse of the decoder.

Used by the emulated device (`device.py`) and by tests. The pose comes in
hybridd's convention, the receiver in the transmitter frame (`T_transmitter_rx`:
position in metres, orientation quaternion (w, x, y, z)), and goes out in the
wire's: the quaternion conjugated, the matrix M = R^T (column-major on the
wire, which is R row-major), the angles of R = Rz(az) Ry(el) Rx(roll). See
`decoder.py` for the conventions in full.

Words are computed the way the spec's worked example is: the value rounded to
the nearest 16-bit count, saturated at the int16 limits (positions beyond full
scale, a quaternion component of exactly 1), then sent as its top 14 bits.
Angles wrap instead (180 degrees is -180 degrees).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from .orientation import normalised, quat_to_euler_zyx, quat_to_matrix
from .wire import (
    ANGLE_FULL_SCALE_DEG,
    INCH_M,
    UNIT_FULL_SCALE,
    DataFormat,
    check_scale,
    pack_word,
    to_word,
    to_word_wrapped,
)

_WITH_ANGLES = (DataFormat.ANGLES, DataFormat.POSITION_ANGLES)
_WITH_MATRIX = (DataFormat.MATRIX, DataFormat.POSITION_MATRIX)
_WITH_QUATERNION = (DataFormat.QUATERNION, DataFormat.POSITION_QUATERNION)


def record_words(
    data_format: DataFormat,
    pos_m: Sequence[float],
    quat_wxyz: Sequence[float],
    *,
    scale_inch: int = 36,
) -> list[int]:
    """The signed 16-bit data words of one record, in wire order."""
    fmt = DataFormat(data_format)
    words: list[int] = []
    if fmt.has_position:
        full = float(check_scale(scale_inch))
        words += [to_word(float(p) / INCH_M, full) for p in pos_m[:3]]
    if fmt == DataFormat.POSITION:
        return words
    w, x, y, z = (float(c) for c in quat_wxyz[:4])
    q = normalised((w, x, y, z))
    if fmt in _WITH_QUATERNION:
        wire_q = (q[0], -q[1], -q[2], -q[3])  # rotates transmitter vectors into the receiver
        words += [to_word(c, UNIT_FULL_SCALE) for c in wire_q]
    elif fmt in _WITH_MATRIX:
        # M = R^T; its column-major order m11, m21, m31, m12, ... is R row-major.
        words += [to_word(r, UNIT_FULL_SCALE) for r in quat_to_matrix(q)]
    elif fmt in _WITH_ANGLES:
        words += [
            to_word_wrapped(math.degrees(a), ANGLE_FULL_SCALE_DEG) for a in quat_to_euler_zyx(q)
        ]
    return words


def encode_record(
    data_format: DataFormat,
    pos_m: Sequence[float],
    quat_wxyz: Sequence[float],
    *,
    scale_inch: int = 36,
    button: int | None = None,
    address: int | None = None,
) -> bytes:
    """One record: data words (phasing bit on the first byte), button, address.

    `button` is appended when not None (BUTTON MODE 1), `address` when not
    None (group mode); both must fit in 7 bits.
    """
    words = record_words(data_format, pos_m, quat_wxyz, scale_inch=scale_inch)
    out = bytearray()
    for k, w in enumerate(words):
        out += pack_word(w, first=k == 0)
    if button is not None:
        out.append(int(button) & 0x7F)
    if address is not None:
        if not 0 <= address <= 0x7F:
            raise ValueError(f"FBB address {address} does not fit in a record's address byte")
        out.append(address)
    return bytes(out)
