"""`hybridd simulate`: the emulated shop floor on pseudo-terminals, in real time.

Prints one JSON line on stdout first, `{"ports": {...}, "truth": ...,
"laser_baud": ..., "magnetic_baud": ...}`, so a script can find the ports;
then a line per port for people. `--write-config FILE` writes the daemon's
configuration for the floor (`hybridd run --config FILE`). With
`--control stdin` it reads commands, one a line: `unplug NAME`, `replug
NAME` (the pty goes away and comes back), `mute NAME`, `unmute NAME` (the
device hangs: the port stays open, nothing comes out; it comes back stopped,
as after a power cycle), `stop`.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import signal
import sys
import tempfile
from pathlib import Path
from typing import get_args

from hybridd.cli._loop import run as run_loop
from hybridd.config.emulated import emulated_config
from hybridd.config.model import Baud
from hybridd.config.toml_out import dumps
from hybridd.emulator.crew import MAX_WORKERS, default_laser_baud
from hybridd.emulator.line import LineNoise
from hybridd.emulator.shopfloor import ShopFloor, ShopFloorOptions


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate",
        help="run the emulated devices on pseudo-terminals",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_scenario_arguments(p)
    p.add_argument(
        "--dir",
        type=Path,
        default=None,
        help="folder for the port links and the ground truth (default: a new temp folder)",
    )
    p.add_argument(
        "--truth", type=Path, default=None, help="ground-truth file (default: DIR/truth.jsonl)"
    )
    p.add_argument("--ports-file", type=Path, default=None, help="also write the ports JSON here")
    p.add_argument(
        "--write-config",
        type=Path,
        default=None,
        metavar="FILE",
        help="write the daemon's configuration for this floor (its ports, an object per "
        "worker, the line speeds; Zenoh as in the example file) for `hybridd run --config`",
    )
    p.add_argument(
        "--control",
        choices=["none", "stdin"],
        default="none",
        help="read unplug/replug/stop commands from stdin",
    )
    p.set_defaults(func=run)


def seconds(text: str) -> float:
    value = float(text)
    if not (value > 0 and value != float("inf")):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, not {text}")
    return value


def receivers(text: str) -> int:
    value = int(text)
    if not 1 <= value <= 30:
        raise argparse.ArgumentTypeError(f"must be between 1 and 30, not {value}")
    return value


def workers(text: str) -> int:
    value = int(text)
    if not 1 <= value <= MAX_WORKERS:
        raise argparse.ArgumentTypeError(f"must be between 1 and {MAX_WORKERS}, not {value}")
    return value


def probability(text: str) -> float:
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"a probability is between 0 and 1, not {text}")
    return value


def add_scenario_arguments(
    p: argparse.ArgumentParser, seconds_help: str = "scenario length (default 120)"
) -> None:
    p.add_argument("--scenario", choices=["default", "calibration", "survey"], default="default")
    p.add_argument("--seconds", type=seconds, default=120.0, help=seconds_help)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument(
        "--receivers",
        type=receivers,
        default=3,
        help="magnetic receivers, reference receiver included (1-30, default 3)",
    )
    p.add_argument(
        "--workers",
        type=workers,
        default=1,
        help=f"workers on the floor (1-{MAX_WORKERS}), each with a fixture (PTs 1-3, 4-6, ...) "
        "and a magnetic tracker (ports magnetic, magnetic2, ...) (default 1)",
    )
    p.add_argument(
        "--beacon-pairs",
        type=int,
        choices=[1, 2],
        default=1,
        help="laser controllers along the floor: 1 sees it all; 2 split it, each its own "
        "stretch and T_world_beacon, ports laser and laser2 (default 1)",
    )
    bauds = list(get_args(Baud))  # the line speeds the configuration accepts
    p.add_argument(
        "--laser-baud",
        type=int,
        choices=bauds,
        default=None,
        metavar="BAUD",
        help="the laser controller's line speed (default 115200 for one worker; 460800 for a "
        "crew, whose PTs share each cycle's sentence)",
    )
    p.add_argument("--magnetic-baud", type=int, choices=bauds, default=115200, metavar="BAUD")
    p.add_argument(
        "--line-noise",
        type=probability,
        default=0.0,
        metavar="P",
        help="per-byte probability of each of: inserted garbage, dropped byte, bit flip",
    )


def check_scenario_arguments(args: argparse.Namespace) -> None:
    """The combinations argparse cannot refuse: exit 2 with one line."""
    if args.workers > 1 and args.scenario != "default":
        print(f"hybridd: --workers {args.workers}: the {args.scenario} scenario has one "
              "fixture, so one worker", file=sys.stderr)  # fmt: skip
        raise SystemExit(2)


def options_from_args(args: argparse.Namespace, directory: Path) -> ShopFloorOptions:
    check_scenario_arguments(args)
    p = args.line_noise
    return ShopFloorOptions(
        scenario=args.scenario,
        seconds=args.seconds,
        seed=args.seed,
        receivers=args.receivers,
        workers=args.workers,
        beacon_pairs=args.beacon_pairs,
        laser_baud=args.laser_baud or default_laser_baud(args.workers),
        magnetic_baud=args.magnetic_baud,
        line_noise=LineNoise(insert=p, drop=p, flip=p),
        directory=directory,
        truth_path=getattr(args, "truth", None),
    )


async def _control(floor: ShopFloor, stop: asyncio.Event) -> None:
    loop = asyncio.get_running_loop()
    reader = asyncio.StreamReader()
    await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)
    while line := await reader.readline():
        words = line.decode(errors="replace").split()
        if not words:
            continue
        cmd, rest = words[0], words[1:]
        if cmd == "stop":
            break
        if cmd in ("unplug", "replug", "mute", "unmute") and rest and rest[0] in floor.links:
            getattr(floor, cmd)(rest[0])
            print(json.dumps({"ok": cmd, "port": rest[0]}), flush=True)
        elif cmd in ("unplug", "replug", "mute", "unmute"):
            port = rest[0] if rest else ""
            error = f"{cmd}: unknown port {port!r}, one of {', '.join(floor.links)}"
            print(json.dumps({"error": error}), flush=True)
        else:
            print(json.dumps({"error": f"unknown command {line.decode().strip()!r}"}), flush=True)
    stop.set()


async def _main(args: argparse.Namespace) -> int:
    check_scenario_arguments(args)
    if args.write_config is not None:
        try:  # an unwritable file: one line now, not once the floor is up
            args.write_config.touch()
        except OSError as e:
            print(f"hybridd: --write-config {args.write_config}: {e.strerror}", file=sys.stderr)
            return 2
    directory = args.dir or Path(tempfile.mkdtemp(prefix="hybridd-sim-"))
    opts = options_from_args(args, directory)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    async with ShopFloor(opts) as floor:
        # absolute (the links themselves, not the ptys they point to): the configuration
        # written works from any directory, as a daemon's does; the truth's path too
        ports = {name: os.path.abspath(path) for name, path in floor.ports.items()}
        info = {
            "ports": ports,
            "truth": os.path.abspath(floor.truth_path),
            "t0_ns": floor.t0_ns,
            "laser_baud": opts.laser_baud,
            "magnetic_baud": opts.magnetic_baud,
        }
        if args.write_config:  # before the ports line: a script that read it finds the file
            doc = emulated_config(
                ports,
                receivers=opts.receivers,
                scouting=True,
                laser_baud=opts.laser_baud,
                magnetic_baud=opts.magnetic_baud,
            )
            args.write_config.write_text(dumps(doc), encoding="utf-8")
            print(f"# configuration: {args.write_config}", file=sys.stderr, flush=True)
        print(json.dumps(info), flush=True)
        if args.ports_file:
            args.ports_file.write_text(json.dumps(info) + "\n")
        bauds = {name: opts.laser_baud if name.startswith("laser") else opts.magnetic_baud
                 for name in floor.ports}  # fmt: skip
        for name, path in ports.items():
            print(f"# {name}: {path} ({bauds[name]} baud)", file=sys.stderr, flush=True)
        tasks = [asyncio.create_task(floor.run_until_done()), asyncio.create_task(stop.wait())]
        if args.control == "stdin":
            tasks.append(asyncio.create_task(_control(floor, stop)))
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        for t in tasks:
            t.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await t
    return 0


def run(args: argparse.Namespace) -> int:
    return run_loop(_main(args))
