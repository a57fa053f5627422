"""A port's recorded wire bytes decode as they did live: the start-up sets the decoder up."""

from __future__ import annotations

import asyncio
import base64

import pytest

from hybridd.drivers import DriverOptions, make_driver
from hybridd.protocols.actions import Await, FlushInput, Send
from hybridd.protocols.ascension.device import AscensionDeviceProtocol
from hybridd.protocols.lbt1.device import LaserControllerProtocol
from hybridd.recording.wire import Sent, WireDecoder
from hybridd.records import ExamineReply, LaserCycle, MagneticRecord
from hybridd.transport.serial_port import PortSettings, SerialPort


def _live_session(options: DriverOptions, device: AscensionDeviceProtocol):
    """The daemon's start-up and a few records against an in-memory device, the wire
    recorded as `SerialPort.on_bytes` records it (a reset first, as a start begins)."""
    driver = make_driver(options)
    events = [{"type": "reset", "port": "m"}]
    live: list[object] = []
    t = [0]

    def wire(direction: str, data: bytes) -> None:
        events.append({"type": "bytes", "port": "m", "dir": direction, "t_ns": t[0],
                       "data": base64.b64encode(data).decode()})  # fmt: skip

    def read(data: bytes) -> list[object]:
        t[0] += 1_000_000
        wire("rx", data)
        driver.decoder.receive_data(data, t[0])
        got = driver.decoder.drain()
        live.extend(got)
        return got

    gen = driver.startup(driver.decoder)
    pending, reply = b"", None
    try:
        action = next(gen)
        while True:
            reply = None
            if isinstance(action, Send):
                wire("tx", action.data)
                pending += device.receive_data(action.data)
            elif isinstance(action, FlushInput):
                driver.decoder.reset()
                wire("flush", b"")
                pending = b""
            elif isinstance(action, Await):
                got = read(pending) if pending else []
                pending = b""
                reply = next((e for e in got if action.match(e)), None)
            action = gen.send(reply)
    except StopIteration as stop:
        assert stop.value.ok, stop.value.error
    for a in (1, 2, 3):
        read(device.encode_record(a, (0.5, 0.1, -0.2), (1.0, 0.0, 0.0, 0.0)))
    return driver, events, live


@pytest.mark.parametrize("scale_inch", [36, 72])
def test_decoding_the_wire_again_gives_what_the_daemon_decoded(scale_inch):
    options = DriverOptions(protocol="ascension", addresses=(1, 2, 3), settle_s=0.0)
    device = AscensionDeviceProtocol([1, 2, 3], scale_inch=scale_inch)
    driver, events, live = _live_session(options, device)
    wire = WireDecoder(options)
    decoded = [d for ev in events for d in wire.feed(ev)]
    again = [e for e, _ in decoded]
    assert [e for e, fed in decoded if fed] == [e for e in live if isinstance(e, MagneticRecord)]
    assert wire.results and wire.results[0].ok and wire.streaming
    records = [e for e in again if isinstance(e, MagneticRecord)]
    assert records == [e for e in live if isinstance(e, MagneticRecord)]
    assert len(records) == 3 and abs(records[0].pos_m[0] - 0.5) < 1e-3  # the device's scale
    replies = [e for e in again if isinstance(e, ExamineReply)]
    assert replies and len(replies) == sum(isinstance(e, ExamineReply) for e in live)
    assert wire.decoder.counters.as_dict() == driver.decoder.counters.as_dict()
    assert wire.decoder.counters.discarded_bytes == 0
    sent = [e for e in again if isinstance(e, Sent)]
    assert len(sent) == sum(ev.get("dir") == "tx" for ev in events) and len(wire.results) == 1


def test_a_reply_and_a_record_in_one_chunk_are_handled_as_the_port_handled_them():
    """The LBT-1's START acknowledgement and its first cycle arrive in one read: the port
    gives the acknowledgement to the start-up and drops the rest of that read (the start-up
    resumes only after it); the wire decoder marks the same cycles as fed."""
    options = DriverOptions(protocol="lbt1")
    driver = make_driver(options)
    device = LaserControllerProtocol()
    events: list[dict] = [{"type": "reset", "port": "l"}]
    fed: list[object] = []
    port = SerialPort(PortSettings("l", "unused"), driver.decoder, driver.startup, fed.append)

    def on_bytes(name: str, t_ns: int, direction: str, data: bytes) -> None:
        events.append({"type": "bytes", "port": name, "dir": direction, "t_ns": t_ns,
                       "data": base64.b64encode(data).decode()})  # fmt: skip

    port.on_bytes = on_bytes
    seq = [0]
    clock = [1_000_000_000]

    def cycle() -> bytes:
        seq[0] += 1
        clock[0] += 22_000_000
        return device.encode_cycle(seq[0], 1000 * seq[0], [(1, "V", (0.1, 0.2, 0.3))])

    async def main() -> None:
        loop = asyncio.get_running_loop()

        class Transport:  # the controller streams as soon as it is started: one read
            serial = None

            def write(self, data: bytes) -> None:
                reply = device.receive_data(data) + (cycle() if device.started else b"")
                if reply:
                    loop.call_soon(port._on_chunk, reply, clock[0])

            def is_closing(self) -> bool:
                return False

        class Protocol:
            lost = loop.create_future()

        result = await port._run_startup(Transport(), Protocol(), driver.startup)  # type: ignore[arg-type]
        assert result.ok, result
        port._streaming = True
        for _ in range(3):
            port._on_chunk(cycle(), clock[0])

    asyncio.run(main())
    live = [e.seq for e in fed if isinstance(e, LaserCycle)]
    wire = WireDecoder(options)
    again = [e.seq for ev in events for e, f in wire.feed(ev) if f and isinstance(e, LaserCycle)]
    assert live == again == [2, 3, 4]
