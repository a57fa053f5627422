"""Start-up and probe sequences driven against the device protocol by a tiny in-test loop."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from hybridd.protocols.actions import Await, FlushInput, Send, Sleep, Startup, StartupResult
from hybridd.protocols.ascension import (
    INCH_M,
    AscensionDecoder,
    AscensionDeviceProtocol,
    DataFormat,
    ascension_probe,
    ascension_startup,
    commands,
)
from hybridd.records import MagneticRecord


class Harness:
    """Device output goes straight into the decoder; `Await` takes the first match.

    `tamper(sent, reply) -> reply` may lose or change what the device answers.
    """

    def __init__(
        self,
        device: AscensionDeviceProtocol,
        decoder: AscensionDecoder,
        tamper: Callable[[bytes, bytes], bytes] | None = None,
    ) -> None:
        self.device = device
        self.decoder = decoder
        self.tamper = tamper
        self.actions: list[object] = []
        self.sent = b""
        self.t_ns = 0
        self._events: list[object] = []

    def run(self, gen: Startup) -> StartupResult:
        reply: object | None = None
        try:
            action = next(gen)
            while True:
                self.actions.append(action)
                reply = None
                if isinstance(action, Send):
                    self.sent += action.data
                    out = self.device.receive_data(action.data)
                    if self.tamper is not None:
                        out = self.tamper(action.data, out)
                    self.t_ns += 1_000_000
                    if out:
                        self.decoder.receive_data(out, self.t_ns)
                        self._events += self.decoder.drain()
                elif isinstance(action, FlushInput):
                    self.decoder.reset()
                    self._events.clear()
                elif isinstance(action, Await):
                    reply = next((e for e in self._events if action.match(e)), None)
                    self._events.clear()
                else:
                    assert isinstance(action, Sleep)
                action = gen.send(reply)
        except StopIteration as stop:
            return stop.value


def run_startup(device, decoder=None, *args, tamper=None, **kw) -> tuple[StartupResult, Harness]:
    decoder = decoder or AscensionDecoder()
    h = Harness(device, decoder, tamper)
    kw.setdefault("settle_s", 0)
    result = h.run(ascension_startup(decoder, *args, **kw))
    return result, h


def stream_through(dev: AscensionDeviceProtocol, dec: AscensionDecoder, rng, cycles: int = 5):
    """Poses the device encodes for each reporting bird, and what the decoder makes of them."""
    full = dec.scale_inch * INCH_M
    sent = []
    data = b""
    for _ in range(cycles):
        for a in dev.reporting_addresses():
            pos = tuple(rng.uniform(-0.9 * full, 0.9 * full, 3))
            q = rng.normal(size=4)
            q = tuple(q / np.linalg.norm(q))
            sent.append((a, pos, q))
            data += dev.encode_record(a, pos, q)
    dec.receive_data(data, 0)
    return sent, dec.drain()


def angle_rad(q1, q2) -> float:
    d = abs(np.dot(q1, q2)) / (np.linalg.norm(q1) * np.linalg.norm(q2))
    return float(2 * np.arccos(min(1.0, d)))


def check_stream(sent, got, scale_inch: int = 36) -> None:
    assert len(got) == len(sent)
    lsb = scale_inch * INCH_M / 32768
    for (a, pos, q), r in zip(sent, got, strict=True):
        assert isinstance(r, MagneticRecord)
        assert r.address == a
        assert r.pos_m == pytest.approx(pos, abs=4 * lsb)
        assert angle_rad(r.quat_wxyz, q) < 1.5e-3


def test_startup_brings_a_three_receiver_flock_to_stream():
    dev = AscensionDeviceProtocol([1, 2, 3])
    dec = AscensionDecoder()
    result, h = run_startup(dev, dec, [1, 2, 3])
    assert result.ok, result.error
    assert dev.streaming and dev.group_mode and dev.configured
    assert dev.reporting_addresses() == [1, 2, 3]
    assert all(b.data_format == DataFormat.POSITION_QUATERNION for b in dev.birds.values())
    info = result.info
    assert info["model"] == "MOTIONSTAR"
    assert info["revision"] == (3, 67)
    assert info["scale_inch"] == 36
    assert info["receivers"] == [1, 2, 3]
    assert info["flock_status"][:3] == (0xE1, 0xE0, 0xE0)
    assert info["error_code"] == 0
    # The sequence of the spec, in order.
    a = h.actions
    assert a[0] == Send(b"B") and isinstance(a[1], Sleep) and isinstance(a[2], FlushInput)
    assert a[3] == Send(commands.auto_config(3)) and isinstance(a[4], Sleep)
    assert a[5] == Send(commands.group_mode(True))
    assert a[6] == Send(b"\xf1]") and a[7] == Send(b"\xf1L\x00\x00")
    examined = [x.data[1] for x in a if isinstance(x, Send) and x.data[:1] == b"O"]
    assert examined == [15, 1, 3, 0, 10, 36]
    assert a[-1] == Send(b"@")
    assert dec.group_mode and dec.record_size == 15
    check_stream(*stream_through(dev, dec, np.random.default_rng(0)))


def test_startup_waits_are_configurable_and_default_to_the_spec():
    dev = AscensionDeviceProtocol([1])
    result, h = run_startup(dev, None, [1], settle_s=0.35)
    assert result.ok
    assert [x.seconds for x in h.actions if isinstance(x, Sleep)] == [0.35, 0.35]
    gen = ascension_startup(AscensionDecoder(), [1])
    assert next(gen) == Send(b"B")
    assert next(gen).seconds >= 0.3  # at least 300 ms around auto-config


def test_silent_device_gives_a_clear_error():
    dev = AscensionDeviceProtocol([1, 2])
    result, _ = run_startup(dev, None, [1, 2], tamper=lambda sent, out: b"")
    assert not result.ok
    assert result.error == (
        "no reply to EXAMINE MODEL ID (parameter 15): is the device on this port, "
        "at this baud rate?"
    )
    assert not dev.streaming


def test_a_lost_later_reply_names_its_parameter():
    def lose_flock_status(sent: bytes, out: bytes) -> bytes:
        return b"" if sent == commands.examine(36) else out

    dec = AscensionDecoder()
    result, _ = run_startup(AscensionDeviceProtocol([1, 2]), dec, [1, 2], tamper=lose_flock_status)
    assert not result.ok
    assert "FLOCK SYSTEM STATUS (parameter 36)" in result.error
    assert dec.replies_pending == 0  # the time-out withdrew the announcement


def test_a_receiver_that_does_not_run_is_named():
    dev = AscensionDeviceProtocol([1, 2, 3], not_running={2})
    result, _ = run_startup(dev, None, [1, 2, 3])
    assert not result.ok
    assert "FBB address 2" in result.error and "not running" in result.error
    assert not dev.streaming
    assert result.info["flock_status"][1] == 0xA0


def test_a_missing_receiver_is_named():
    dev = AscensionDeviceProtocol([1, 2, 3])
    result, _ = run_startup(dev, None, [1, 2, 3, 4])
    assert not result.ok
    assert "FBB address 4" in result.error and "not accessible" in result.error


@pytest.mark.parametrize("scale", [72, 144])
def test_the_decoder_takes_the_scale_the_device_reports(scale):
    dev = AscensionDeviceProtocol([1, 2], scale_inch=scale)
    dec = AscensionDecoder()
    result, _ = run_startup(dev, dec, [1, 2])
    assert result.ok
    assert result.info["scale_inch"] == scale == dec.scale_inch
    check_stream(*stream_through(dev, dec, np.random.default_rng(scale)), scale_inch=scale)


def test_a_scale_given_by_the_caller_wins():
    dev = AscensionDeviceProtocol([1], scale_inch=72)
    dec = AscensionDecoder()
    result, _ = run_startup(dev, dec, [1], scale_inch=144)
    assert result.ok
    assert dec.scale_inch == 144 and result.info["device_scale_inch"] == 72


@pytest.mark.parametrize("fmt", [DataFormat.POSITION_MATRIX, DataFormat.POSITION_ANGLES])
def test_startup_in_other_formats_with_buttons(fmt):
    dev = AscensionDeviceProtocol([1, 2])
    dec = AscensionDecoder()
    result, _ = run_startup(dev, dec, [1, 2], "aft", fmt, button_mode=True)
    assert result.ok
    assert all(b.data_format == fmt and b.hemisphere == "aft" for b in dev.birds.values())
    assert dec.data_format == fmt and dec.button_mode
    sent, got = stream_through(dev, dec, np.random.default_rng(1))
    assert all(r.button == 0 for r in got)
    for (_, _, q), r in zip(sent, got, strict=True):
        assert angle_rad(r.quat_wxyz, q) < 1.5e-3


def test_standalone_unit_starts_without_fbb_commands():
    dev = AscensionDeviceProtocol(standalone=True)
    dec = AscensionDecoder()
    result, h = run_startup(dev, dec, [])
    assert result.ok, result.error
    assert dev.streaming and dev.reporting_addresses() == [0]
    assert b"P" not in h.sent and not any(b >= 0xA0 for b in h.sent)
    assert "flock_status" not in result.info
    sent, got = stream_through(dev, dec, np.random.default_rng(2))
    check_stream(sent, got)


def test_one_bird_of_a_flock_without_group_mode():
    dev = AscensionDeviceProtocol([1, 2])
    dec = AscensionDecoder()
    result, h = run_startup(dev, dec, [2], group_mode=False)
    assert result.ok, result.error
    assert not dev.group_mode and dev.streaming
    assert h.actions[-1] == Send(b"\xf2@")
    assert dev.reporting_addresses() == [2]
    check_stream(*stream_through(dev, dec, np.random.default_rng(3)))


def test_expanded_addressing():
    dev = AscensionDeviceProtocol([1, 20], addressing="expanded")
    dec = AscensionDecoder(addressing="expanded")
    result, h = run_startup(dev, dec, [1, 20])
    assert result.ok, result.error
    assert b"\xe4]" in h.sent
    assert len(result.info["flock_status"]) == 30
    check_stream(*stream_through(dev, dec, np.random.default_rng(4)))


def test_point_mode_start_up_leaves_the_host_to_poll():
    dev = AscensionDeviceProtocol([1, 2])
    result, _ = run_startup(dev, None, [1, 2], stream=False)
    assert result.ok and not dev.streaming
    dev.receive_data(commands.point())
    assert dev.take_point_requests() == 1


def test_impossible_requests_fail_before_anything_is_sent():
    dec = AscensionDecoder()
    for kwargs in (
        {"addresses": [1, 2], "group_mode": False},
        {"addresses": [1], "hemisphere": "north"},
        {"addresses": [1], "data_format": DataFormat.POSITION},
        {"addresses": [20]},  # beyond normal addressing
        {"addresses": [1, 1]},
        {"addresses": [3], "units": 2},
    ):
        with pytest.raises(ValueError):
            ascension_startup(dec, **kwargs)


def test_probe_changes_nothing():
    dev = AscensionDeviceProtocol([1, 2, 3], model_id="6DFOB", revision=(4, 1))
    started_dev = AscensionDeviceProtocol([1, 2, 3])
    for d in (dev, started_dev):
        d.receive_data(commands.stream())
    dec = AscensionDecoder()
    h = Harness(dev, dec)
    result = h.run(ascension_probe(dec, settle_s=0))
    assert result.ok, result.error
    info = result.info
    assert info["model"] == "6DFOB" and info["revision_text"] == "4.1"
    assert info["addressing"] == "normal" and info["fbb_address"] == 1
    assert info["receivers"] == [1, 2, 3]
    assert info["scale_inch"] == 36
    assert not dev.configured and not dev.streaming
    assert all(b.data_format == DataFormat.POSITION_ANGLES for b in dev.birds.values())
    assert b"P" not in h.sent


def test_probe_of_a_silent_port():
    dec = AscensionDecoder()
    h = Harness(AscensionDeviceProtocol([1]), dec, tamper=lambda s, o: b"")
    result = h.run(ascension_probe(dec, settle_s=0))
    assert not result.ok and "is the device on this port" in result.error
