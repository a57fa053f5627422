"""CRC-16/CCITT-FALSE of LBT-1: check value, fast path against the table reference."""

from hypothesis import given, settings
from hypothesis import strategies as st

from hybridd.protocols.lbt1.crc import CHECK, crc16, crc16_reference


def test_check_value_is_29b1():
    assert CHECK == 0x29B1
    assert crc16(b"123456789") == 0x29B1
    assert crc16_reference(b"123456789") == 0x29B1
    assert f"{crc16(b'123456789'):04X}" == "29B1"


def test_empty_input_is_the_initial_value():
    assert crc16(b"") == 0xFFFF == crc16_reference(b"")


def test_worked_example_bodies():
    # The CRC covers every byte after `$` and before `*`.
    assert crc16(b"LBCMD,INFO") == 0x8E88
    assert crc16(b"LBCMD,START") == 0x2370
    assert crc16(b"LBCMD,STOP") == 0x2060
    assert crc16(b"LBCMD,CLOCK,0") == 0xB5AE
    assert crc16(b"LBACK,START") == 0xF1EF


@settings(max_examples=300, derandomize=True, database=None, deadline=None)
@given(st.binary(max_size=600))
def test_fast_crc_equals_table_reference(data):
    assert crc16(data) == crc16_reference(data)
