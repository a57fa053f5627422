"""Ascension wire facts: word packing, prefixes, record sizes, command bytes, orientation maths."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hybridd.protocols.ascension import commands
from hybridd.protocols.ascension.orientation import (
    euler_zyx_to_quat,
    matrix_to_quat,
    quat_to_euler_zyx,
    quat_to_matrix,
)
from hybridd.protocols.ascension.wire import (
    HEMISPHERES,
    DataFormat,
    byte_ns,
    error_text,
    fbb_prefix,
    pack_word,
    position_m_per_count,
    record_size,
    to_word,
    to_word_wrapped,
    unpack_word,
)


def test_every_word_survives_packing_but_its_two_low_bits():
    for w in range(-32768, 32768):
        lo, hi = pack_word(w, first=True)
        assert lo & 0x80 and not hi & 0x80
        assert unpack_word(lo, hi) == w & ~3
        lo2, hi2 = pack_word(w)
        assert lo2 == lo & 0x7F and hi2 == hi


def test_spec_word_formula():
    # decode: W = int16(((hi & 0x7F) << 9) | ((lo & 0x7F) << 2))
    assert unpack_word(0xE3, 0x11) == 9100
    assert unpack_word(0x0E, 0x77) == -4552
    assert unpack_word(0x00, 0x40) == -32768
    assert unpack_word(0x7F, 0x3F) == 32764


def test_words_round_and_saturate():
    assert to_word(10.0, 36.0) == 9102
    assert to_word(1.0, 1.0) == 32767
    assert to_word(-1.0, 1.0) == -32768
    assert to_word(-5.0, 1.0) == -32768
    assert to_word_wrapped(180.0, 180.0) == -32768  # 180 degrees is -180 degrees
    assert to_word_wrapped(-90.0, 180.0) == -16384


def test_scales_and_wire_time():
    assert position_m_per_count(36) == pytest.approx(36 * 0.0254 / 32768)
    assert position_m_per_count(144) == 4 * position_m_per_count(36)
    with pytest.raises(ValueError):
        position_m_per_count(100)
    assert byte_ns(115200) == 86806
    assert byte_ns(9600) * 15 == pytest.approx(15.6e6, rel=5e-3)  # the spec says 15.6 ms


def test_record_sizes_as_in_the_spec():
    sizes = {
        DataFormat.POSITION: 6,
        DataFormat.ANGLES: 6,
        DataFormat.MATRIX: 18,
        DataFormat.POSITION_ANGLES: 12,
        DataFormat.POSITION_MATRIX: 24,
        DataFormat.QUATERNION: 8,
        DataFormat.POSITION_QUATERNION: 14,
    }
    for fmt, n in sizes.items():
        assert record_size(fmt, button_mode=False, group_mode=False) == n
        assert record_size(fmt, button_mode=True, group_mode=True) == n + 2
    assert record_size(DataFormat.POSITION_QUATERNION, button_mode=False, group_mode=True) == 15


def test_format_command_bytes():
    assert {f: bytes((f.command,)) for f in DataFormat} == {
        DataFormat.POSITION: b"V",
        DataFormat.ANGLES: b"W",
        DataFormat.MATRIX: b"X",
        DataFormat.POSITION_ANGLES: b"Y",
        DataFormat.POSITION_MATRIX: b"Z",
        DataFormat.QUATERNION: b"\\",
        DataFormat.POSITION_QUATERNION: b"]",
    }
    assert DataFormat.from_command(ord("]")) == DataFormat.POSITION_QUATERNION
    assert DataFormat.from_command(ord("[")) is None  # code 6 is no format


def test_fbb_prefixes():
    assert fbb_prefix(1) == b"\xf1"
    assert fbb_prefix(15) == b"\xff"
    assert fbb_prefix(16) == b"\xe0"
    assert fbb_prefix(30) == b"\xee"
    assert fbb_prefix(31) == b"\xa0\x1f"
    assert fbb_prefix(126) == b"\xa0\x7e"
    for bad in (0, 127, -1):
        with pytest.raises(ValueError):
            fbb_prefix(bad)


def test_command_bytes():
    c = commands
    assert c.stream() == b"@"
    assert c.point() == c.stop_stream() == b"B"
    assert c.run() == b"F"
    assert c.sleep() == b"G"
    assert c.fbb_reset() == b"/"
    assert c.hemisphere("front") == b"L\x00\x00"
    assert c.hemisphere("upper") == b"L\x0c\x01"
    assert {h: c.hemisphere(h)[1:] for h in HEMISPHERES} == HEMISPHERES
    assert c.button_mode(True) == b"M\x01"
    assert c.button_mode(False) == b"M\x00"
    assert c.examine(36) == b"O\x24"
    assert c.change_value(3, b"\x01\x00") == b"P\x03\x01\x00"
    assert c.group_mode(True) == b"P\x23\x01"
    assert c.auto_config(3) == b"P\x32\x03"
    assert c.position_scaling(72) == b"P\x03\x01\x00"
    assert [c.report_rate(n) for n in (1, 2, 8, 32)] == [b"Q", b"R", b"S", b"T"]
    assert c.position_quaternion() == b"]"
    assert c.position_matrix() == b"Z"
    assert c.position_angles() == b"Y"
    assert c.position() + c.angles() + c.matrix() + c.quaternion() == b"VWX\\"
    assert c.to_bird(2, c.position_quaternion()) == b"\xf2]"
    assert c.to_bird(20, c.hemisphere("aft")) == b"\xe4L\x00\x01"
    assert c.to_bird(100, c.point()) == b"\xa0\x64B"
    for bad in (lambda: c.hemisphere("north"), lambda: c.report_rate(3), lambda: c.auto_config(0)):
        with pytest.raises(ValueError):
            bad()


def test_error_texts():
    assert error_text(6) == "invalid RS-232 command"
    assert error_text(13) == "no FBB response from an address"
    assert error_text(23) == "CPU fault"
    assert error_text(35) == "over-temperature"
    assert "99" in error_text(99)


# ---------------------------------------------------------------- orientation


def _same_rotation(q1, q2, tol=1e-9):
    return abs(abs(float(np.dot(q1, q2))) - 1.0) < tol


def test_orientation_conversions_agree_with_scipy():
    rots = Rotation.random(500, random_state=3)
    for R in rots:
        q = tuple(R.as_quat(scalar_first=True))
        m = quat_to_matrix(q)
        assert np.reshape(m, (3, 3)) == pytest.approx(R.as_matrix(), abs=1e-12)
        back = matrix_to_quat(*m)
        assert _same_rotation(back, q) and back[0] >= 0
        az, el, roll = quat_to_euler_zyx(q)
        ref = R.as_euler("ZYX")
        assert (az, el, roll) == pytest.approx(tuple(ref), abs=1e-9)
        assert _same_rotation(euler_zyx_to_quat(az, el, roll), q)


@pytest.mark.parametrize("axis", [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 1)])
def test_matrix_to_quat_near_half_turns(axis):
    """Every branch of Shepperd's method: rotations of about 180 degrees."""
    for angle in (math.pi, math.pi - 1e-3, math.pi - 0.3):
        R = Rotation.from_rotvec(np.asarray(axis, float) / np.linalg.norm(axis) * angle)
        q = matrix_to_quat(*R.as_matrix().ravel())
        assert _same_rotation(q, R.as_quat(scalar_first=True))


def test_euler_at_gimbal_lock():
    for el in (90.0, -90.0):
        R = Rotation.from_euler("ZYX", [40, el, 0], degrees=True)
        az, el2, roll = quat_to_euler_zyx(tuple(R.as_quat(scalar_first=True)))
        again = Rotation.from_euler("ZYX", [az, el2, roll])
        assert (again.inv() * R).magnitude() < 1e-6
