"""CRC-16/CCITT-FALSE, the checksum of every LBT-1 sentence.

Polynomial 0x1021, initial value 0xFFFF, no reflection, no final XOR; the
check value (the CRC of b"123456789") is 0x29B1.

`crc16` is the one the codec uses: `binascii.crc_hqx` computes exactly this
CRC, table-driven in C, so a three-PT sentence costs well under a microsecond.
`crc16_reference` is the same CRC written out in Python from a 256-entry
table; it documents the algorithm and lets the tests cross-check the fast one.
"""

from __future__ import annotations

import binascii

POLY = 0x1021
INIT = 0xFFFF
CHECK = 0x29B1  # crc16(b"123456789")


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of `data` (C speed, via `binascii.crc_hqx`)."""
    return binascii.crc_hqx(data, INIT)


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ POLY) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_TABLE = _make_table()


def crc16_reference(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of `data`, table-driven in pure Python (slow; for tests)."""
    crc = INIT
    for byte in data:
        crc = ((crc << 8) & 0xFFFF) ^ _TABLE[(crc >> 8) ^ byte]
    return crc
