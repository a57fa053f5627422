"""`hybridd probe`: ask a device on a live port who it is, and print the answer.

Runs the protocol's identification sequence (no streaming is started): the
laser controller's INFO; the magnetic tracker's model id, software revision,
position scaling, bird status, error code and flock status. Exit status 0 if
the device answered, 1 if not (with the reason on stderr).
"""

from __future__ import annotations

import argparse
import dataclasses
import enum
import json
import sys

from hybridd.cli._loop import run as run_loop
from hybridd.cli.decode import parse_addresses
from hybridd.drivers import DriverOptions, make_driver
from hybridd.transport.serial_port import PortSettings, SerialPort


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "probe",
        help="identify the device on a serial port",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("port", help="serial device path or pyserial URL")
    p.add_argument("--protocol", choices=["ascension", "lbt1"], required=True)
    p.add_argument("--baud", type=int, default=115200)
    p.add_argument("--addresses", default="1,2,3", help="ascension: FBB addresses to check")
    p.add_argument("--timeout", type=float, default=1.0, help="seconds to wait for each reply")
    p.set_defaults(func=run)


async def _probe(args: argparse.Namespace) -> int:
    opts = DriverOptions(
        protocol=args.protocol,
        baudrate=args.baud,
        addresses=parse_addresses(args.addresses),
        timeout_s=args.timeout,
    )
    driver = make_driver(opts)
    port = SerialPort(
        PortSettings(name=args.protocol, url=args.port, baudrate=args.baud),
        driver.decoder,
        driver.startup,
        lambda _e: None,
    )
    result = await port.run_once(driver.probe)
    if not result.ok:
        print(f"hybridd probe: {args.port}: {result.error}", file=sys.stderr)
        return 1
    print(json.dumps({"port": args.port, "protocol": args.protocol, **result.info},
                     default=_plain))  # fmt: skip
    return 0


def _plain(value: object) -> object:
    """A device's answer as plain JSON: a dataclass (the bird status's bits) as an object,
    an enum (a data format) by its name."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        fields = dataclasses.asdict(value)
        return {k: v.name if isinstance(v, enum.Enum) else v for k, v in fields.items()}
    if isinstance(value, enum.Enum):
        return value.name
    return str(value)


def run(args: argparse.Namespace) -> int:
    return run_loop(_probe(args))
