"""`hybridd decode`: a raw byte capture in, JSON lines out, one record a line.

A raw capture has no arrival times, so each record is stamped with its last
byte's offset times the wire time of one byte (`t_rx_ns` counts from the
capture's first byte). Errors, resyncs and discarded bytes are counted on
stderr at the end; the exit status is 0 even when bytes were bad, as the
daemon's would be.

`--port NAME` reads a daemon's capture (`hybridd run --record`) instead: the
bytes that went over that port's wire, decoded with the port's protocol
and options from the capture's configuration, each chunk at its arrival
time as the daemon stamped it, and each start-up sequence run again against
them, so the decoder is set up as it was live (`hybridd.recording.wire`);
the commands the host wrote come out as `Sent` lines (hex) in between.
Each line says whether the daemon fed it to its tracker (`fed`: a record
while the port streamed, not a start-up reply nor one after the stop).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Iterator
from typing import BinaryIO

from hybridd.cli._capture import refused
from hybridd.config.specs import Plan
from hybridd.drivers import DATA_FORMATS, DriverOptions, make_decoder
from hybridd.protocols.serial_line import byte_ns
from hybridd.recording.capture import (
    CaptureError,
    plan_of,
    read_capture,
    reloaded_plans,
)
from hybridd.recording.wire import WireDecoder
from hybridd.transport.serial_port import Decoder

CHUNK = 1 << 16


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "decode",
        help="decode a raw byte capture into JSON lines",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("file", help="capture file, or - for standard input")
    p.add_argument("--protocol", choices=["ascension", "lbt1"], help="for a raw capture")
    p.add_argument(
        "--port",
        default=None,
        help="FILE is a daemon's capture: decode the bytes of this port (its name in the "
        "capture's records, e.g. worker1/magnetic)",
    )
    p.add_argument("--baud", type=int, default=115200, help="for the time stamps (default 115200)")
    p.add_argument(
        "--addresses",
        default=None,
        help="ascension: FBB addresses of the receivers (default 1,2,3; "
        "with --standalone none, records get address 0)",
    )
    p.add_argument(
        "--standalone",
        action="store_true",
        help="ascension: one bird, no group mode (no address byte)",
    )
    p.add_argument(
        "--format",
        choices=sorted(DATA_FORMATS),
        default="pq",
        help="ascension: position/quaternion, /matrix or /angles (default pq)",
    )
    p.add_argument("--button", action="store_true", help="ascension: records carry a button byte")
    p.add_argument(
        "--scale",
        type=int,
        choices=[36, 72, 144],
        default=36,
        help="ascension: position full scale in inches (default 36)",
    )
    p.set_defaults(func=run)


def parse_addresses(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(a) for a in text.split(",") if a.strip())
    except ValueError:
        raise SystemExit(
            f"hybridd: --addresses: not a comma-separated list of numbers: {text!r}"
        ) from None


def event_json(event: object) -> dict[str, object]:
    """A record as a JSON-able dict with its type name first."""
    body = dataclasses.asdict(event)  # type: ignore[call-overload]
    if isinstance(body.get("raw"), bytes | bytearray):
        body["raw"] = body["raw"].hex()
    return {"type": type(event).__name__, **body}


def _chunks(fh: BinaryIO) -> Iterator[bytes]:
    while data := fh.read(CHUNK):
        yield data


def run(args: argparse.Namespace) -> int:
    if args.port is not None:
        return _from_capture(args)
    if args.protocol is None:
        print("hybridd decode: give --protocol (a raw capture) or --port (a daemon's capture)",
              file=sys.stderr)  # fmt: skip
        return 2
    if args.addresses is None:
        addresses = () if args.standalone else (1, 2, 3)
    else:
        addresses = parse_addresses(args.addresses)
    opts = DriverOptions(
        protocol=args.protocol,
        baudrate=args.baud,
        addresses=addresses[:1] if args.standalone else addresses,
        group_mode=not args.standalone,
        data_format=args.format,
        button_mode=args.button,
        scale_inch=args.scale,
    )
    decoder = make_decoder(opts)
    per_byte = byte_ns(args.baud)
    offset = 0
    out = sys.stdout
    try:
        fh = sys.stdin.buffer if args.file == "-" else open(args.file, "rb")  # noqa: SIM115
    except OSError as exc:  # a file that cannot be read is a usage error, as elsewhere
        print(f"hybridd decode: {exc}", file=sys.stderr)
        return 2
    with fh:
        for data in _chunks(fh):
            offset += len(data)
            decoder.receive_data(data, offset * per_byte)
            for event in decoder.drain():
                out.write(json.dumps(event_json(event)) + "\n")
    _counters(decoder)  # type: ignore[arg-type]
    return 0


def _counters(decoder: Decoder) -> None:
    counters = {k: v for k, v in decoder.counters.as_dict().items() if v}
    print("hybridd decode: " + ", ".join(f"{k}={v}" for k, v in counters.items()), file=sys.stderr)


def _drivers(specs: Plan) -> dict[str, DriverOptions]:
    return {pp.settings.name: pp.driver for pp in specs.ports}


def _from_capture(args: argparse.Namespace) -> int:
    if args.file == "-" or args.protocol is not None:
        print("hybridd decode: --port reads a capture file (not standard input) and takes the "
              "port's protocol and options from it", file=sys.stderr)  # fmt: skip
        return 2
    try:
        header, events = read_capture(args.file)
        ports = _drivers(plan_of(header, args.file)[1])
        if args.port not in ports:  # a port a reload added?
            for later in reloaded_plans(header, read_capture(args.file)[1], args.file):
                ports = _drivers(later) | ports
    except (OSError, ValueError) as exc:
        return refused("hybridd decode", exc)
    if args.port not in ports:
        print(f"hybridd decode: {args.file} has no port {args.port!r}; its ports: "
              f"{', '.join(ports)}", file=sys.stderr)  # fmt: skip
        return 2
    wire = WireDecoder(ports[args.port])
    out = sys.stdout
    try:
        for ev in events:
            if ev.get("port") != args.port:
                continue
            try:
                decoded = list(wire.feed(ev))
            except (KeyError, TypeError, ValueError) as exc:
                raise CaptureError(f"{args.file}: a malformed bytes event ({exc!r})") from None
            for event, fed in decoded:
                out.write(json.dumps({**event_json(event), "fed": fed}) + "\n")
    except CaptureError as exc:
        print(f"hybridd decode: {exc}", file=sys.stderr)
        return 2
    if not wire.chunks:
        print(f"hybridd decode: {args.file} holds no bytes of port {args.port!r} (recorded "
              "by a version that kept only the records?)", file=sys.stderr)  # fmt: skip
        return 1
    _counters(wire.decoder)
    return 0
