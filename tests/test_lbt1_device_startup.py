"""LBT-1 controller protocol and the host's start-up dialogues, driven together.

`Link` is a tiny in-test loop standing in for a transport: it writes each
`Send` into the controller protocol, feeds the replies (and, while started,
a few measurement cycles per wait) to a host decoder, and answers `Await`
from the decoded events, time-out when none matches.
"""

from __future__ import annotations

from collections.abc import Callable

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hybridd.protocols.actions import Await, FlushInput, Send, Sleep, StartupResult
from hybridd.protocols.lbt1 import (
    CMD_CLOCK_RESET,
    CMD_INFO,
    CMD_START,
    CMD_STOP,
    LaserControllerProtocol,
    LaserDecoder,
    encode_ack,
    encode_command,
    encode_info,
    encode_nak,
    encode_pos,
    laser_probe,
    laser_startup,
    laser_stop,
)
from hybridd.records import LaserCycle, TransponderFix

PERIOD_US = 22000
FIXES = [(1, "V", (10.0, -2.0, 1.5)), (2, "V", (10.1, -2.0, 1.5)), (3, "N", None)]


class Link:
    """Host decoder ↔ controller protocol, no ports: the transport of these tests."""

    def __init__(
        self,
        device: LaserControllerProtocol,
        *,
        to_device: Callable[[bytes], bytes] = lambda b: b,
        to_host: Callable[[bytes], bytes] = lambda b: b,
        cycles_per_wait: int = 2,
    ) -> None:
        self.device = device
        self.decoder = LaserDecoder()
        self.to_device = to_device
        self.to_host = to_host
        self.cycles_per_wait = cycles_per_wait
        self.sent: list[bytes] = []
        self.events: list[object] = []
        self.t_ns = 0
        self.clock_origin_ns = -3_600_000_000_000  # controller powered up an hour ago
        self.seq = 1000

    def deliver(self, data: bytes) -> None:
        self.t_ns += len(data) * self.decoder.byte_ns
        self.decoder.receive_data(self.to_host(data), self.t_ns)
        self.events += self.decoder.drain()

    def tick(self) -> None:
        """One measurement period of the emulated controller."""
        self.t_ns += PERIOD_US * 1000
        t_us = (self.t_ns - self.clock_origin_ns) // 1000 % 2**32
        self.deliver(self.device.encode_cycle(self.seq, t_us, FIXES))
        self.seq += 1

    def write(self, data: bytes) -> None:
        self.sent.append(data)
        reply = self.device.receive_data(self.to_device(data))
        if self.device.pop_clock_reset():
            self.clock_origin_ns = self.t_ns
        self.deliver(reply)

    def run(self, gen) -> StartupResult:
        outcome: object | None = None
        try:
            action = next(gen)
            while True:
                outcome = None
                if isinstance(action, Send):
                    self.write(action.data)
                elif isinstance(action, FlushInput):
                    self.events.clear()
                    self.decoder.reset()
                elif isinstance(action, Await):
                    for _ in range(self.cycles_per_wait):
                        self.tick()
                    outcome = self._take(action.match)
                elif isinstance(action, Sleep):
                    self.t_ns += int(action.seconds * 1e9)
                else:
                    raise AssertionError(f"unknown action {action!r}")
                action = gen.send(outcome)
        except StopIteration as stop:
            return stop.value

    def _take(self, match: Callable[[object], bool]) -> object | None:
        while self.events:
            event = self.events.pop(0)
            if match(event):
                return event
        return None  # time-out

    def stream(self, periods: int) -> list[LaserCycle]:
        for _ in range(periods):
            self.tick()
        cycles = [e for e in self.events if isinstance(e, LaserCycle)]
        self.events.clear()
        return cycles


def controller() -> LaserControllerProtocol:
    return LaserControllerProtocol(model="LBT-1", serial="SN-0042", firmware="2.1.0")


# ---------------------------------------------------------------- controller alone


def test_controller_replies_to_every_command():
    dev = controller()
    assert dev.receive_data(CMD_INFO) == encode_info("LBT-1", "SN-0042", "2.1.0", 2, 22000)
    assert dev.receive_data(CMD_START) == b"$LBACK,START*F1EF\r\n"
    assert dev.started
    assert dev.receive_data(CMD_CLOCK_RESET) == encode_ack("CLOCK")
    assert dev.pop_clock_reset() is True
    assert dev.pop_clock_reset() is False
    assert dev.clock_resets == 1
    assert dev.receive_data(CMD_STOP) == encode_ack("STOP")
    assert not dev.started
    assert dev.receive_data(CMD_STOP) == encode_ack("STOP")  # stopping when stopped is fine


@pytest.mark.parametrize(
    ("command", "reply"),
    [
        (encode_command("FOO"), encode_nak("FOO", 1)),
        (encode_command("CLOCK", "5"), encode_nak("CLOCK", 3)),
        (encode_command("CLOCK"), encode_nak("CLOCK", 3)),
        (encode_command("CLOCK", "0", "0"), encode_nak("CLOCK", 3)),
        (encode_command("START", "1"), encode_nak("START", 3)),
        (encode_command("INFO", "x"), encode_nak("INFO", 3)),
        (encode_command("lower"), encode_nak("", 1)),  # not echoed: not an upper-case word
        (b"$LBCMD*%04X\r\n" % 0xFFFF, encode_nak("", 2)),  # CRC of "LBCMD" is not FFFF
        (CMD_INFO.replace(b"8E88", b"8E89"), encode_nak("INFO", 2)),
        (CMD_INFO.replace(b"*8E88", b""), encode_nak("INFO", 2)),  # no CRC at all
        (CMD_INFO.replace(b"INFO", b"INFP"), encode_nak("INFP", 2)),
        (encode_ack("START"), encode_nak("", 1)),  # not a command
    ],
)
def test_controller_naks_with_the_spec_codes(command, reply):
    dev = controller()
    assert dev.receive_data(command) == reply
    assert not dev.started


def test_controller_reads_commands_split_and_joined_and_ignores_noise():
    dev = controller()
    wire = b"\x00noise" + CMD_INFO + b"$LBC" + CMD_START + CMD_CLOCK_RESET
    replies = b"".join(dev.receive_data(wire[i : i + 3]) for i in range(0, len(wire), 3))
    info = encode_info("LBT-1", "SN-0042", "2.1.0", 2, 22000)
    assert replies == info + encode_ack("START") + encode_ack("CLOCK")
    assert dev.counters.malformed == 1  # the `$LBC` cut short by a `$`


def test_controller_is_silent_until_start_and_after_stop():
    dev = controller()
    assert dev.encode_cycle(1, 2, FIXES) == b""
    assert dev.encode_error(3, "overrun") == b""
    dev.receive_data(CMD_START)
    assert dev.encode_cycle(1, 2, FIXES) == encode_pos(1, 2, FIXES)
    assert dev.encode_error(3, "overrun") == b"$LBERR,3,overrun*%04X\r\n" % _crc(b"LBERR,3,overrun")
    dev.receive_data(CMD_STOP)
    assert dev.encode_cycle(2, 3, FIXES) == b""


def test_power_cycle_stops_the_controller_and_drops_partial_input():
    dev = controller()
    dev.receive_data(CMD_START + CMD_INFO[:5])
    dev.power_cycle()
    assert not dev.started
    assert dev.receive_data(CMD_INFO[5:]) == b""  # the rest of a dropped sentence is noise


def test_encode_cycle_accepts_transponder_fix_records():
    dev = controller()
    dev.receive_data(CMD_START)
    fixes = [TransponderFix(p, s, pos) for p, s, pos in FIXES]
    assert dev.encode_cycle(5, 6, fixes) == encode_pos(5, 6, FIXES)


@settings(max_examples=200, derandomize=True, database=None, deadline=None)
@given(st.lists(st.binary(max_size=40), max_size=10))
def test_controller_never_raises_on_arbitrary_bytes(chunks):
    dev = controller()
    for chunk in chunks:
        reply = dev.receive_data(chunk)
        decoder = LaserDecoder()  # whatever it says is itself valid LBT-1
        decoder.receive_data(reply, 0)
        assert decoder.counters.discarded_bytes == 0


def _crc(body: bytes) -> int:
    from hybridd.protocols.lbt1.crc import crc16

    return crc16(body)


# ---------------------------------------------------------------- start-up dialogue


def test_startup_reaches_ok_and_data_flows_on_the_reset_clock():
    link = Link(controller())
    result = link.run(laser_startup(link.decoder))
    assert result == StartupResult(
        ok=True,
        info={
            "model": "LBT-1",
            "serial": "SN-0042",
            "firmware": "2.1.0",
            "beacons": 2,
            "period_us": 22000,
        },
    )
    assert link.sent == [CMD_STOP, CMD_INFO, CMD_CLOCK_RESET, CMD_START]
    assert link.device.started
    link.events.clear()  # the cycles streamed while the START ack was awaited
    cycles = link.stream(5)
    assert len(cycles) == 5
    # The clock was set to 0 at CLOCK,0: the data starts a few periods later.
    assert all(0 < c.t_device_us < 20 * PERIOD_US for c in cycles), cycles
    assert [c.lost_cycles for c in cycles] == [0] * 5
    assert [f.status for f in cycles[0].fixes] == ["V", "V", "N"]


def test_startup_stops_a_controller_still_streaming():
    link = Link(controller())
    link.device.receive_data(CMD_START)  # left running by an earlier session
    link.stream(3)
    result = link.run(laser_startup(link.decoder))
    assert result.ok, result.error
    assert link.sent[0] == CMD_STOP
    assert link.decoder.counters.lost_cycles == 0


def test_startup_without_clock_reset():
    link = Link(controller())
    result = link.run(laser_startup(link.decoder, reset_clock=False))
    assert result.ok
    assert CMD_CLOCK_RESET not in link.sent
    assert link.stream(1)[0].t_device_us > 3_600_000_000  # still the power-up clock


def test_startup_times_out_clearly_when_nothing_answers():
    link = Link(controller(), to_host=lambda b: b"")
    result = link.run(laser_startup(link.decoder))
    assert not result.ok
    assert result.error == (
        "no reply to $LBCMD,INFO within 1.0 s: is the controller on this port, at this baud rate?"
    )
    assert link.sent == [CMD_STOP, CMD_INFO]


def test_startup_time_out_names_the_configured_time():
    link = Link(controller(), to_host=lambda b: b"")
    result = link.run(laser_startup(link.decoder, timeout_s=2.5))
    assert "within 2.5 s" in result.error


class Refusing(LaserControllerProtocol):
    """A controller that NAKs one verb with a given code."""

    def __init__(self, verb: str, code: int) -> None:
        super().__init__()
        self.verb, self.code = verb, code

    def receive_data(self, data: bytes) -> bytes:
        if f",{self.verb}".encode() in data:
            return encode_nak(self.verb, self.code)
        return super().receive_data(data)


def test_startup_reports_a_nak_with_command_and_meaning():
    link = Link(Refusing("CLOCK", 3))
    result = link.run(laser_startup(link.decoder))
    assert not result.ok
    assert result.error == "controller refused $LBCMD,CLOCK,0: $LBNAK code 3 (bad argument)"
    assert result.info["model"] == "LBT-1"  # what was learnt before the failure
    assert not link.device.started


def test_refused_start_is_reported_and_followed_by_stop():
    link = Link(Refusing("START", 1))
    result = link.run(laser_startup(link.decoder))
    assert result.error == "controller refused $LBCMD,START: $LBNAK code 1 (unknown command)"
    assert link.sent[-1] == CMD_STOP


def test_refused_info_is_reported():
    link = Link(Refusing("INFO", 7))
    result = link.run(laser_startup(link.decoder))
    assert result.error == (
        "controller refused $LBCMD,INFO: $LBNAK code 7 (a code LBT-1 does not define)"
    )


def test_lost_start_ack_times_out_and_stops_the_controller():
    def drop_start_ack(data: bytes) -> bytes:
        return data.replace(encode_ack("START"), b"")

    link = Link(controller(), to_host=drop_start_ack)
    result = link.run(laser_startup(link.decoder))
    assert not result.ok
    assert result.error.startswith("no reply to $LBCMD,START within 1.0 s")
    assert link.sent[-1] == CMD_STOP
    assert not link.device.started


def test_a_command_hit_by_line_noise_is_resent():
    hits = {"n": 0}

    def corrupt_first_info(data: bytes) -> bytes:
        if data == CMD_INFO and hits["n"] == 0:
            hits["n"] += 1
            return data.replace(b"INFO", b"INFQ")  # bad CRC at the controller
        return data

    link = Link(controller(), to_device=corrupt_first_info)
    result = link.run(laser_startup(link.decoder))
    assert result.ok, result.error
    assert link.sent == [CMD_STOP, CMD_INFO, CMD_INFO, CMD_CLOCK_RESET, CMD_START]


def test_persistent_bad_crc_gives_up_after_resends():
    link = Link(controller(), to_device=lambda b: b.replace(b"START*", b"STARU*"))
    result = link.run(laser_startup(link.decoder))
    assert result.error == "controller refused $LBCMD,START: $LBNAK code 2 (bad CRC)"
    assert link.sent.count(CMD_START) == 3


def test_probe_only_asks_info():
    link = Link(controller())
    result = link.run(laser_probe(link.decoder))
    assert result.ok
    assert result.info["serial"] == "SN-0042"
    assert link.sent == [CMD_INFO]
    assert not link.device.started


def test_probe_failure_message():
    link = Link(controller(), to_host=lambda b: b"")
    result = link.run(laser_probe(link.decoder, timeout_s=0.5))
    assert result.error == (
        "no reply to $LBCMD,INFO within 0.5 s: is the controller on this port, at this baud rate?"
    )


def test_stop_sequence_silences_the_controller():
    link = Link(controller())
    assert link.run(laser_startup(link.decoder)).ok
    assert link.stream(2)
    result = link.run(laser_stop())
    assert result == StartupResult(ok=True)
    assert link.sent[-1] == CMD_STOP
    assert link.stream(5) == []


def test_stop_without_ack_reports_it():
    link = Link(controller(), to_host=lambda b: b"")
    result = link.run(laser_stop(timeout_s=0.2))
    assert not result.ok
    assert result.error.startswith("no reply to $LBCMD,STOP within 0.2 s")


def test_a_host_that_skips_start_gets_no_data():
    link = Link(controller())
    assert link.run(laser_probe(link.decoder)).ok
    link.write(CMD_CLOCK_RESET)
    assert link.stream(10) == []
    assert link.decoder.counters.records == 0
    assert not link.device.started
