"""The device side: command parsing, flock state, replies and record encoding."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from hybridd.protocols.ascension import (
    INCH_M,
    AscensionDecoder,
    AscensionDeviceProtocol,
    BirdStatus,
    DataFormat,
    commands,
)
from hybridd.protocols.ascension.examine import decode_reply

c = commands


def started(dev: AscensionDeviceProtocol, group: bool = True) -> AscensionDeviceProtocol:
    """Configure a flock the way the start-up sequence does, without streaming."""
    dev.receive_data(c.auto_config(max(dev.addresses)) + c.group_mode(group))
    for a in dev.addresses:
        dev.receive_data(c.to_bird(a, c.position_quaternion()))
    return dev


def examine(dev: AscensionDeviceProtocol, parameter: int, prefix: bytes = b"") -> object:
    raw = dev.receive_data(prefix + c.examine(parameter))
    return decode_reply(parameter, raw)


SCRIPT = (
    c.point()
    + c.auto_config(3)
    + c.group_mode(True)
    + c.to_bird(1, c.position_matrix())
    + c.to_bird(2, c.hemisphere("upper"))
    + c.to_bird(3, c.button_mode(True))
    + c.examine(15)
    + c.to_bird(2, c.examine(0))
    + c.examine(36)
    + c.report_rate(8)
    + b"\x01"  # an unknown command: error 6
    + c.examine(10)
    + c.change_value(3, b"\x01\x00")
    + c.examine(3)
    + c.stream()
)


def _state(dev: AscensionDeviceProtocol) -> tuple:
    return (
        dev.streaming,
        dev.group_mode,
        dev.configured,
        dev.units,
        dev.report_every,
        dev.scale_inch,
        dev.error_code,
        {a: (b.data_format, b.hemisphere, b.button_mode) for a, b in dev.birds.items()},
    )


def test_commands_split_anywhere_give_the_same_replies_and_state():
    whole = AscensionDeviceProtocol([1, 2, 3])
    ref = whole.receive_data(SCRIPT)
    assert len(ref) == 10 + 2 + 14 + 1 + 2
    rng = np.random.default_rng(1)
    for chunking in ("bytes", "random"):
        dev = AscensionDeviceProtocol([1, 2, 3])
        out = b""
        if chunking == "bytes":
            for i in range(len(SCRIPT)):
                out += dev.receive_data(SCRIPT[i : i + 1])
        else:
            cuts = sorted({0, len(SCRIPT), *rng.integers(0, len(SCRIPT), 12).tolist()})
            for a, b in itertools.pairwise(cuts):
                out += dev.receive_data(SCRIPT[a:b])
        assert out == ref
        assert _state(dev) == _state(whole)
    assert whole.streaming
    assert whole.birds[1].data_format == DataFormat.POSITION_MATRIX
    assert whole.birds[2].hemisphere == "upper"
    assert whole.birds[3].button_mode
    assert whole.report_every == 8
    assert whole.scale_inch == 72
    assert ref[:10] == b"MOTIONSTAR"
    assert ref[26] == 6  # the error code, read and cleared
    assert whole.error_code == 0


def test_prefix_forms_reach_their_birds():
    dev = AscensionDeviceProtocol([1, 20, 100], addressing="super-expanded")
    dev.receive_data(c.to_bird(20, c.position_matrix()) + c.to_bird(100, c.hemisphere("left")))
    assert c.to_bird(20, b"")[0] == 0xE4 and c.to_bird(100, b"") == b"\xa0\x64"
    assert dev.birds[20].data_format == DataFormat.POSITION_MATRIX
    assert dev.birds[100].hemisphere == "left"
    assert dev.birds[1].data_format == DataFormat.POSITION_ANGLES  # power-up default
    dev.receive_data(c.to_bird(7, c.position_quaternion()))  # nobody at 7
    assert examine(dev, 10) == 13
    dev.receive_data(c.position_quaternion())  # no prefix: the master
    assert dev.birds[1].data_format == DataFormat.POSITION_QUATERNION
    assert len(dev.receive_data(c.examine(36))) == 126


def test_unknown_command_sets_error_6_until_read():
    dev = AscensionDeviceProtocol([1])
    assert dev.receive_data(b"\x01") == b""
    assert examine(dev, 10) == 6
    assert examine(dev, 10) == 0
    dev.receive_data(c.examine(77))  # no such parameter: no reply, error 6
    assert examine(dev, 16) == (6, 0)


def test_a_host_that_skips_start_up_gets_no_stream():
    dev = AscensionDeviceProtocol([1, 2, 3])
    dev.receive_data(c.stream())
    assert not dev.streaming and dev.reporting_addresses() == []
    assert examine(dev, 10) == 9  # not initialised
    dev.receive_data(c.point())
    assert dev.take_point_requests() == 0
    # auto-config without group mode: only the master reports, without address bytes
    dev.receive_data(c.auto_config(3) + c.stream())
    assert dev.streaming and dev.reporting_addresses() == [1]
    rec = dev.encode_record(1, (0, 0, 0), (1, 0, 0, 0))
    assert len(rec) == 12  # POSITION/ANGLES, no address byte


def test_stream_stops_on_B_and_takes_no_other_command():
    dev = started(AscensionDeviceProtocol([1, 2]))
    dev.receive_data(c.stream())
    assert dev.streaming and dev.reporting_addresses() == [1, 2]
    dev.receive_data(c.stream())  # again: still streaming
    assert dev.streaming
    dev.receive_data(c.point())
    assert not dev.streaming
    assert dev.take_point_requests() == 0  # the B only ended the stream
    dev.receive_data(c.stream())
    assert dev.receive_data(c.to_bird(1, c.position_matrix()) + c.examine(15)) == b"MOTIONSTAR"
    assert not dev.streaming  # the first command ended the stream and was dropped
    assert dev.birds[1].data_format == DataFormat.POSITION_QUATERNION
    assert dev.ignored_commands == 1


def test_point_requests_are_counted_for_the_emulator():
    dev = started(AscensionDeviceProtocol([1, 2, 3]))
    assert not dev.point_requested
    dev.receive_data(c.point() + c.point())
    assert dev.point_requested
    assert dev.take_point_requests() == 2
    assert dev.take_point_requests() == 0
    assert dev.reporting_addresses() == [1, 2, 3]


def test_sleep_run_and_resets():
    dev = started(AscensionDeviceProtocol([1, 2]))
    dev.receive_data(c.sleep())
    assert dev.sleeping and not dev.running and dev.reporting_addresses() == []
    assert BirdStatus.from_word(examine(dev, 0)).sleeping
    dev.receive_data(c.run())
    assert dev.running and dev.reporting_addresses() == [1, 2]
    dev.receive_data(c.fbb_reset())
    assert not dev.configured and not dev.group_mode
    assert dev.birds[2].data_format == DataFormat.POSITION_ANGLES
    started(dev).receive_data(c.stream())
    dev.reset()  # the hardware reset / power cycle
    assert not dev.streaming and not dev.configured


def test_bird_and_flock_status():
    dev = AscensionDeviceProtocol([1, 2, 3], not_running={3})
    assert examine(dev, 36) == (0xA1, 0xA0, 0xA0, *[0] * 11)  # accessible, not running
    started(dev).receive_data(c.stream())
    assert dev.receive_data(c.examine(0)) == b""  # streaming: no reply ...
    assert not dev.streaming  # ... but the examine ended the stream
    assert examine(dev, 36) == (0xE1, 0xE0, 0xA0, *[0] * 11)
    st1 = BirdStatus.from_word(examine(dev, 0))
    st2 = BirdStatus.from_word(examine(dev, 0, c.to_bird(2, b"")))
    assert st1.master and not st2.master
    assert st1.initialised and st1.running and not st1.error
    assert st2.data_format == DataFormat.POSITION_QUATERNION
    assert dev.reporting_addresses() == [1, 2]
    assert examine(dev, 21) == 1 and examine(dev, 21, c.to_bird(3, b"")) == 3
    assert examine(dev, 35) == 1
    assert examine(dev, 19) == 0
    assert examine(dev, 1) == (3, 67)
    assert examine(dev, 3) == 0
    erc = AscensionDeviceProtocol([1], scale_inch=144)
    assert examine(erc, 36)[0] & 0x10


def test_auto_config_reaches_only_n_units():
    dev = AscensionDeviceProtocol([1, 2, 3])
    dev.receive_data(c.auto_config(2) + c.group_mode(True) + c.stream())
    assert dev.reporting_addresses() == [1, 2]


def test_standalone_unit():
    dev = AscensionDeviceProtocol(standalone=True)
    assert dev.addresses == [0] and dev.configured
    dev.receive_data(c.position_quaternion() + c.stream())
    assert dev.streaming and dev.reporting_addresses() == [0]
    dev.receive_data(c.point() + c.to_bird(1, c.position_matrix()))
    assert examine(dev, 10) == 14  # no FBB here
    assert examine(dev, 21) == 0
    assert len(dev.encode_record(0, (0, 0, 0), (1, 0, 0, 0))) == 14


@pytest.mark.parametrize("fmt", list(DataFormat), ids=lambda f: f.name)
def test_record_size_and_encoding_follow_each_birds_format(fmt):
    dev = started(AscensionDeviceProtocol([1, 2]))
    dev.receive_data(c.to_bird(2, c.data_format(fmt) + b"") + c.to_bird(2, c.button_mode(True)))
    rec = dev.encode_record(2, (0.1, -0.2, 0.3), (0.5, 0.5, -0.5, 0.5), button=5)
    assert len(rec) == dev.record_size(2) == fmt.data_bytes + 2
    assert rec[0] & 0x80 and not any(b & 0x80 for b in rec[1:])
    assert rec[-2:] == b"\x05\x02"
    assert dev.record_size(1) == 15


def test_encoded_records_decode_back():
    dev = started(AscensionDeviceProtocol([1, 2]))
    dec = AscensionDecoder(group_mode=True, addresses=[1, 2])
    pose = ((0.3, -0.4, 0.5), (0.6, 0.0, -0.8, 0.0))
    dec.receive_data(dev.encode_record(2, *pose) + dev.encode_record(1, *pose), 0)
    r2, r1 = dec.drain()
    assert (r2.address, r1.address) == (2, 1)
    assert r2.pos_m == pytest.approx(pose[0], abs=4 * 36 * INCH_M / 32768)
    assert r2.quat_wxyz == pytest.approx(pose[1], abs=4 / 32768)


def test_hemisphere_mirroring_is_optional():
    pos = (-0.3, 0.1, 0.2)  # behind the transmitter: outside the front hemisphere
    plain = started(AscensionDeviceProtocol([1]))
    mirror = started(AscensionDeviceProtocol([1], mirror_hemisphere=True))
    dec = AscensionDecoder(group_mode=True, addresses=[1])
    dec.receive_data(
        plain.encode_record(1, pos, (1, 0, 0, 0)) + mirror.encode_record(1, pos, (1, 0, 0, 0)), 0
    )
    a, b = dec.drain()
    assert a.pos_m == pytest.approx(pos, abs=1e-4)
    assert b.pos_m == pytest.approx(tuple(-v for v in pos), abs=1e-4)
    mirror.receive_data(c.to_bird(1, c.hemisphere("aft")))
    dec.receive_data(mirror.encode_record(1, pos, (1, 0, 0, 0)), 0)
    (r,) = dec.drain()
    assert r.pos_m == pytest.approx(pos, abs=1e-4)


def test_bad_device_configurations_are_refused():
    with pytest.raises(ValueError):
        AscensionDeviceProtocol([])
    with pytest.raises(ValueError):
        AscensionDeviceProtocol([1, 1])
    with pytest.raises(ValueError):
        AscensionDeviceProtocol([20])  # beyond normal addressing
    with pytest.raises(ValueError):
        AscensionDeviceProtocol([1], scale_inch=50)
