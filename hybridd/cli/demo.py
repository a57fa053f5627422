"""`hybridd demo`: the emulated shop floor and the daemon, live, in one command.

Starts the emulated laser controller and magnetic tracker on
pseudo-terminals, writes a configuration for them (kept, and shown at the end,
with `--keep`), and
runs the real daemon against it in the same process: serial transport,
start-up sequences, tracker, Zenoh publisher (an embedded peer; `hybridd
echo` in another terminal sees the poses). The live view shows, per
component, the published pose, its source (laser, bridged, magnetic-only),
its error against the emulator's ground truth, the predicted error, the
outage timer and the rate; per port its state and counters. Until Ctrl-C or
`--seconds`. `--plain` prints one JSON line per second instead (as it does
when stdout is not a terminal): per port its counters, per component the
same figures as the view (or what its object waits for), the CPU. The
session's folder (its configuration, the ground truth) is removed at the end
unless `--keep`. `--camera` mounts the emulated camera on the worker's
fixture (its true mounting as the calibration): one more component, whose
truth is the fixture's true pose composed with the mounting, and its
`pose_at` queryable.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import shutil
import signal
import sys
import tempfile
import time
from collections import deque
from pathlib import Path

import numpy as np
from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from scipy.spatial.transform import Rotation

from hybridd.cli._loop import run as run_loop
from hybridd.cli.simulate import add_scenario_arguments, check_scenario_arguments, options_from_args
from hybridd.cli.status import fmt, ports_table
from hybridd.config.emulated import emulated_config, write_camera_calibration
from hybridd.config.load import load_config
from hybridd.config.toml_out import dumps
from hybridd.emulator.scenario import Scenario
from hybridd.emulator.shopfloor import ShopFloor

DEFAULT_SCENARIO_S = 4 * 3600.0  # without --seconds: until Ctrl-C (or four hours)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="the emulated shop floor and the daemon, live",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_scenario_arguments(p, "stop after this many seconds (default: until Ctrl-C)")
    p.set_defaults(seconds=None)
    p.add_argument(
        "--plain",
        action="store_true",
        help="print a JSON summary line per second instead of the live view",
    )
    p.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="Zenoh endpoint to listen on (default: Zenoh's own, found by scouting)",
    )
    p.add_argument("--no-scouting", action="store_true", help="Zenoh scouting off")
    p.add_argument(
        "--keep",
        action="store_true",
        help="keep the session's folder (configuration, ground truth) and print where",
    )
    p.add_argument(
        "--record",
        type=Path,
        default=None,
        metavar="FILE",
        help="also write the session to a capture file (hybridd replay, evaluate, export), "
        "as hybridd run --record does; the ground truth is kept beside it (--keep)",
    )
    p.add_argument("--encoding", choices=["json", "binary"], default="json")
    p.add_argument(
        "--camera",
        action="store_true",
        help="a camera on the worker's fixture, published as one more component",
    )
    p.set_defaults(func=run)


class Truth:
    """Errors of the latest published poses against the emulator's ground truth."""

    def __init__(
        self, floor: ShopFloor, parts: dict[tuple[str, str], tuple[Scenario, str, np.ndarray]]
    ) -> None:
        self.floor = floor
        # (object, component) -> (its worker's motion, truth body part, T_part_component):
        # the identity for a part that is itself tracked, the mounting for a camera
        self.parts = parts
        self.pos_mm: dict[tuple[str, str], deque[float]] = {k: deque(maxlen=200) for k in parts}
        self.last: dict[tuple[str, str], tuple[float, float]] = {}

    def update(self, latest: dict[tuple[str, str], object]) -> None:
        for key, m in latest.items():
            if m is None or key not in self.parts:
                continue
            t_s = (m.t_mono_ns - self.floor.t0_ns) / 1e9  # type: ignore[attr-defined]
            scenario, part, T_part_component = self.parts[key]
            T = scenario.body(np.array([t_s]))[part][0] @ T_part_component
            e_pos = float(np.linalg.norm(np.asarray(m.pos_m) - T[:3, 3])) * 1e3  # type: ignore[attr-defined]
            q = m.quat_wxyz  # type: ignore[attr-defined]
            R = Rotation.from_quat([q[1], q[2], q[3], q[0]])
            e_rot = float(np.degrees((R.inv() * Rotation.from_matrix(T[:3, :3])).magnitude()))
            self.last[key] = (e_pos, e_rot)
            self.pos_mm[key].append(e_pos)

    def median_mm(self, key: tuple[str, str]) -> float:
        v = self.pos_mm.get(key)
        return float(np.median(v)) if v else math.nan


def _view(daemon, truth: Truth, t0_ns: int, config_path: Path, kept: bool) -> Group:
    status = daemon.status()
    comps = Table(
        title=f"hybridd demo: emulated shop floor, {(time.monotonic_ns() - t0_ns) / 1e9:6.1f} s"
    )
    for col in ("object/component", "source", "outage ms", "position m (world)", "err mm",
                "median mm", "err deg", "pred mm", "ok", "rate Hz", "published"):  # fmt: skip
        comps.add_column(
            col, justify="right" if col not in ("object/component", "source") else "left"
        )
    for (obj, comp), cs in daemon.components.items():
        m = cs.last
        # a component not published yet: what its object waits for (the laser, the transmitter)
        waiting = status["objects"][obj]["placement"]  # type: ignore[index]
        e_pos, e_rot = truth.last.get((obj, comp), (math.nan, math.nan))
        pred = _predicted_mm(m) if m else None
        colour = {"laser": "green", "bridged": "yellow", "magnetic-only": "red"}.get(
            m.source if m else "", "white"
        )
        comps.add_row(
            f"{obj}/{comp}",
            f"[{colour}]{m.source}[/]" if m else f"[dim]{waiting}[/]",
            fmt(m.bridged_ms if m else None, ".0f"),
            " ".join(f"{v:8.3f}" for v in m.pos_m) if m else "-",
            fmt(e_pos, ".1f"),
            fmt(truth.median_mm((obj, comp)), ".1f"),
            fmt(e_rot, ".2f"),
            fmt(pred, ".1f"),
            ("yes" if m.accuracy_ok else "[red]no[/]") if m else "-",
            f"{cs.timing.rate_hz():.1f}",
            str(cs.seq),
        )
    ports = ports_table(status)
    q, cpu = status["queue"], status["cpu"]
    foot = (
        f"queue dropped {q['dropped']}  ·  published {status['output']['published']}  ·  "  # type: ignore[index]
        f"CPU {cpu['percent']:.0f} %  ·  keys {daemon.keys.base}/<object>/<component>/pose  ·  "  # type: ignore[index]
        f"config {config_path}{'' if kept else ' (removed at the end; --keep keeps it)'}  ·  "
        "Ctrl-C to stop"
    )
    return Group(comps, ports, foot)


def _plain(daemon, truth: Truth, t0_ns: int, port_names: dict[str, str]) -> str:
    status = daemon.status(sample_cpu=True)
    doc: dict[str, object] = {"t_s": round((time.monotonic_ns() - t0_ns) / 1e9, 3)}
    for emulated, port in port_names.items():  # the emulator's: laser (laser2), magnetic (...)
        doc[emulated] = status["ports"][port]  # type: ignore[index]
    comps = {}
    for (o, c), cs in daemon.components.items():
        m, err = cs.last, truth.last.get((o, c))
        obj = status["objects"][o]  # type: ignore[index]
        comps[f"{o}/{c}"] = {
            "published": cs.seq,
            "rate_hz": round(cs.timing.rate_hz(), 2),
            "source": m.source if m else None,
            "placement": obj["placement"],  # what an unpublished component waits for
            "outage_ms": obj["outage_ms"],
            "err_mm": round(err[0], 2) if err else None,
            "median_err_mm": round(truth.median_mm((o, c)), 2) if err else None,
            "err_deg": round(err[1], 3) if err else None,
            "pred_mm": round(_predicted_mm(m), 2) if m else None,
            "accuracy_ok": m.accuracy_ok if m else None,
        }
    doc["components"] = comps
    doc["queue_dropped"] = status["queue"]["dropped"]  # type: ignore[index]
    doc["cpu_percent"] = status["cpu"]["percent"]  # type: ignore[index]
    return json.dumps(doc)


def _predicted_mm(m) -> float:
    """The RMS position error a pose's covariance predicts, mm."""
    return math.sqrt(max(sum(m.cov[i * 7] for i in range(3, 6)), 0.0)) * 1e3


async def _main(args: argparse.Namespace) -> int:
    from hybridd.daemon.app import Daemon
    from hybridd.daemon.sd_notify import Notifier
    from hybridd.recording.capture import CaptureWriter

    keep = args.keep or args.record is not None  # a capture is evaluated against its truth
    seconds = args.seconds
    args.seconds = seconds if seconds is not None else DEFAULT_SCENARIO_S
    check_scenario_arguments(args)
    directory = Path(tempfile.mkdtemp(prefix="hybridd-demo-"))
    opts = options_from_args(args, directory)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    console = Console()
    camera = write_camera_calibration(directory / "camera.toml") if args.camera else None
    async with ShopFloor(opts) as floor:
        doc = emulated_config(
            floor.ports,
            receivers=opts.receivers,
            listen=args.listen,
            scouting=not args.no_scouting,
            encoding=args.encoding,
            laser_baud=opts.laser_baud,
            magnetic_baud=opts.magnetic_baud,
            camera_calibration=None if camera is None else str(camera),
        )
        config_path = directory / "hybridd.toml"
        config_path.write_text(dumps(doc))
        daemon = Daemon(load_config(config_path), Notifier(env={}))
        if args.record is not None:
            try:
                writer = CaptureWriter(args.record, *daemon.capture_header, daemon.utc.offset_ns)
            except OSError as exc:
                print(f"hybridd demo: --record {args.record}: {exc.strerror or exc}",
                      file=sys.stderr)  # fmt: skip
                shutil.rmtree(directory, ignore_errors=True)
                return 2
            daemon.record_to(writer)
        parts = {}
        motion = {w.name: w.scenario for w in floor.workers}  # the configuration's objects
        for obj in daemon.cfg.object:
            sc = motion[obj.name]
            parts[(obj.name, obj.fixture.component)] = (sc, "fixture", np.eye(4))
            for c in obj.component:
                parts[(obj.name, c.name)] = (sc, f"rx{c.address}", np.eye(4))
        for cam in daemon.plan.cameras:
            mount = cam.mount.T_parent_child
            parts[(cam.object, cam.name)] = (motion[cam.object], "fixture", mount)
        truth = Truth(floor, parts)
        # the emulator's port names -> the daemon's: its lasers by name, each worker's tracker
        trackers = {w.device: f"{w.name}/magnetic" for w in floor.workers}
        port_names = {n: trackers.get(n, n) for n in floor.ports}
        task = asyncio.create_task(daemon.run(stop))
        deadline = None if seconds is None else time.monotonic() + seconds

        def running() -> bool:
            return (
                not stop.is_set()
                and not task.done()
                and (deadline is None or time.monotonic() < deadline)
            )

        def latest() -> dict:
            return {k: cs.last for k, cs in daemon.components.items()}

        try:
            if args.plain or not sys.stdout.isatty():
                while running():
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(stop.wait(), 0.25)
                    truth.update(latest())
                    if int(time.monotonic() * 4) % 4 == 0 or not running():
                        print(_plain(daemon, truth, floor.t0_ns, port_names), flush=True)
            else:
                with Live(
                    _view(daemon, truth, floor.t0_ns, config_path, keep),
                    console=console,
                    refresh_per_second=4,
                ) as live:
                    while running():
                        with contextlib.suppress(TimeoutError):
                            await asyncio.wait_for(stop.wait(), 0.25)
                        truth.update(latest())
                        live.update(_view(daemon, truth, floor.t0_ns, config_path, keep))
        finally:
            stop.set()
            rc = await task
            if daemon.pipeline.recorder is not None:
                daemon.pipeline.recorder.close()
    # plain prints: a path wrapped at the terminal's width cannot be copied
    if args.record is not None:
        print(f"capture: {args.record}")
    if keep:
        print(f"configuration: {config_path}\nground truth: {floor.truth_path}")
    else:  # an hour's ground truth is about 430 MB
        shutil.rmtree(directory, ignore_errors=True)
    return rc


def run(args: argparse.Namespace) -> int:
    return run_loop(_main(args))
