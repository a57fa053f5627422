"""`hybridd demo`: the emulated shop floor read through the real transport, live.

Starts the emulated laser controller and magnetic tracker on
pseudo-terminals, opens them as the daemon would (start-up sequences,
stamping, watchdog), and shows every source's records as they arrive: rate,
jitter, error counters and the latest values. Until Ctrl-C or `--seconds`.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import signal
import sys
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.live import Live
from rich.table import Table

from hybridd.cli._loop import run as run_loop
from hybridd.cli.simulate import add_scenario_arguments, options_from_args
from hybridd.drivers import DriverOptions, make_driver
from hybridd.emulator.scenario import component_name
from hybridd.emulator.shopfloor import ShopFloor
from hybridd.records import LaserCycle, MagneticRecord
from hybridd.transport.serial_port import PortSettings, SerialPort


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="the emulated shop floor, read live",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_scenario_arguments(p)
    p.set_defaults(seconds=None)
    p.add_argument(
        "--plain",
        action="store_true",
        help="print a JSON summary line per second instead of the live view",
    )
    p.set_defaults(func=run)


class Latest:
    """The newest record and the count per source."""

    def __init__(self) -> None:
        self.records: dict[str, object] = {}
        self.counts: dict[str, int] = {}

    def __call__(self, event: object) -> None:
        if isinstance(event, MagneticRecord):
            key = f"rx{event.address}"
        elif isinstance(event, LaserCycle):
            key = "laser"
        else:
            key = type(event).__name__
        self.records[key] = event
        self.counts[key] = self.counts.get(key, 0) + 1


def _describe(event: object) -> str:
    if isinstance(event, LaserCycle):
        fixes = " ".join(
            f"{f.pt_id}:{f.status}"
            + (f"({f.pos_m[0]:8.3f},{f.pos_m[1]:8.3f},{f.pos_m[2]:6.3f})" if f.pos_m else "")
            for f in event.fixes
        )
        return f"seq {event.seq} t_us {event.t_us}  {fixes}"
    if isinstance(event, MagneticRecord):
        p, q = event.pos_m, event.quat_wxyz
        return (
            f"pos_m ({p[0]:+.4f}, {p[1]:+.4f}, {p[2]:+.4f})  "
            f"q ({q[0]:+.4f}, {q[1]:+.4f}, {q[2]:+.4f}, {q[3]:+.4f})"
        )
    return repr(event)


def _table(ports: dict[str, SerialPort], latest: Latest, t0_ns: int) -> Table:
    table = Table(
        title=f"hybridd demo: emulated shop floor, {(time.monotonic_ns() - t0_ns) / 1e9:6.1f} s"
    )
    for col in ("port", "source", "state", "records", "rate Hz", "jitter ms", "errors", "latest"):
        table.add_column(col)
    for name, port in ports.items():
        st = port.stats
        c = st.decoder
        errors = c.crc_errors + c.malformed + c.phase_errors + c.address_errors + c.lost_cycles
        for source, timing in sorted(st.sources.items()) or [("-", None)]:
            label = (
                source
                if source == "laser"
                else f"{source} ({component_name(int(source[2:]))})"
                if source.startswith("rx")
                else source
            )
            table.add_row(
                name,
                label,
                st.state,
                str(latest.counts.get(source, 0)),
                f"{timing.rate_hz():.2f}" if timing else "-",
                f"{timing.jitter_ms():.2f}" if timing else "-",
                str(errors),
                _describe(latest.records[source]) if source in latest.records else "",
            )
    return table


async def _main(args: argparse.Namespace) -> int:
    seconds = args.seconds
    args.seconds = seconds if seconds is not None else 24 * 3600.0
    directory = Path(tempfile.mkdtemp(prefix="hybridd-demo-"))
    opts = options_from_args(args, directory)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    latest = Latest()
    console = Console()
    async with ShopFloor(opts) as floor:
        ports = {}
        specs = {
            "laser": DriverOptions(protocol="lbt1", baudrate=opts.laser_baud),
            "magnetic": DriverOptions(
                protocol="ascension",
                baudrate=opts.magnetic_baud,
                addresses=floor.scenario.addresses,
            ),
        }
        for name, spec in specs.items():
            driver = make_driver(spec)
            ports[name] = SerialPort(
                PortSettings(name=name, url=floor.ports[name], baudrate=spec.baudrate),
                driver.decoder,
                driver.startup,
                latest,
                shutdown=driver.shutdown,
            )
        tasks = [asyncio.create_task(p.run()) for p in ports.values()]
        deadline = None if seconds is None else time.monotonic() + seconds
        try:
            if args.plain or not sys.stdout.isatty():
                while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(stop.wait(), 1.0)
                    print(json.dumps({n: p.stats.as_dict() for n, p in ports.items()}), flush=True)
            else:
                with Live(
                    _table(ports, latest, floor.t0_ns), console=console, refresh_per_second=4
                ) as live:
                    while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
                        with contextlib.suppress(TimeoutError):
                            await asyncio.wait_for(stop.wait(), 0.25)
                        live.update(_table(ports, latest, floor.t0_ns))
        finally:
            for t in tasks:
                t.cancel()
            for t in tasks:
                with contextlib.suppress(asyncio.CancelledError):
                    await t
    console.print(f"ground truth: {floor.truth_path}")
    return 0


def run(args: argparse.Namespace) -> int:
    return run_loop(_main(args))
