"""`hybridd calibrate`: X = T_fixture_refrx by AX = ZB, offline or live.

Offline, from a file of stations, one JSON object a line:
`{"laser": {"T": 4x4}, "magnetic": {"T": 4x4}}` (`T_beacon_fixture` and
`T_transmitter_refrx`, metres).

Live, against the devices: set the fixture down at a station, hold it still
until the station is counted, move it to the next with a rotation about
another axis; the command stops when the expected accuracy reaches the
target (after at least `--min-stations`), at `--max-seconds`, or on Ctrl-C,
and solves with what it has.

Both write the calibration file the daemon's configuration points to (TOML)
and print a report: residual per station, outliers, expected accuracy.
Exit status 0 on success, 1 if no calibration could be computed (the reason
says what motion to add), 2 for bad input files.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from hybridd.calibration import calfile
from hybridd.calibration.errors import CalibrationError
from hybridd.calibration.handeye import HandEyeResult, calibrate
from hybridd.calibration.live import LASER_STATION_NOISE, StationCollector
from hybridd.calibration.noise import SensorNoise
from hybridd.calibration.time_offset import (
    estimate_time_offset,
    offset_uncertainty_ms,
    settled,
)
from hybridd.cli._loop import run as run_loop
from hybridd.cli.decode import parse_addresses
from hybridd.config.model import HybriddConfig
from hybridd.drivers import DriverOptions, make_driver, record_bytes
from hybridd.emulator.scenario import fixture_points_m
from hybridd.fusion.so3 import quat_to_matrix
from hybridd.geometry.fixture import FixtureGeometry
from hybridd.protocols.serial_line import byte_ns
from hybridd.records import LaserCycle, MagneticRecord
from hybridd.timebase import LaserClock, SlotClock
from hybridd.transport.serial_port import PortSettings, SerialPort

MIN_CORRELATION = 0.5  # --time-offset: the turns must correlate this well
MAX_STDERR_MS = 1.0  # ... and the offset's standard error be this small to go by


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate",
        help="precalibrate X = T_fixture_refrx (AX = ZB)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--out", type=Path, help="calibration file to write (TOML; not for --time-offset)"
    )
    p.add_argument("--stations", type=Path, help="offline: stations file (JSON lines)")
    p.add_argument(
        "--capture",
        type=Path,
        default=None,
        help="offline: a session recorded by hybridd run --record (or a flight-recorder "
        "dump), its records as live, with its configuration's --object",
    )
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        help="live: take the ports, receivers and fixture of --object from the "
        "daemon's configuration (instead of --laser/--magnetic/...)",
    )
    p.add_argument("--object", default=None, help="live, with --config: which object")
    p.add_argument("--laser", help="live: the laser controller's port")
    p.add_argument("--magnetic", help="live: the magnetic tracker's port")
    p.add_argument("--baud", type=int, default=115200, help="live: both ports' baud")
    p.add_argument("--laser-baud", type=int, default=None, help="live: the laser's (--baud)")
    p.add_argument("--magnetic-baud", type=int, default=None, help="live: the tracker's (--baud)")
    p.add_argument(
        "--laser-latency-ms", type=float, default=2.0, help="live: as the laser's latency_ms"
    )
    p.add_argument(
        "--magnetic-latency-ms",
        type=float,
        default=2.5,
        help="live: as the magnetic tracker's latency_ms (--time-offset says how to change it)",
    )
    p.add_argument("--slot-ms", type=float, default=5.0, help="live: the tracker's slot_ms")
    p.add_argument("--addresses", default="1,2,3", help="live: the tracker's receivers")
    p.add_argument("--reference", type=int, default=1, help="live: the fixture's receiver")
    p.add_argument(
        "--fixture-pts",
        type=Path,
        default=None,
        help='live: JSON {"ids": [...], "pts_m": [[x,y,z],...]} in the fixture frame '
        "(default: three PTs, ids 1-3, on a 200 mm equilateral triangle)",
    )
    p.add_argument(
        "--time-offset",
        action="store_true",
        help="live: instead of X, measure the magnetic stream's time offset to the "
        "laser's while the fixture is moved about (for the latency settings)",
    )
    p.add_argument("--min-stations", type=int, default=6)
    p.add_argument("--max-seconds", type=float, default=300.0)
    p.add_argument("--target-deg", type=float, default=0.1, help="stop at this 1-sigma rotation")
    p.add_argument("--target-mm", type=float, default=0.5, help="stop at this 1-sigma translation")
    p.add_argument(
        "--method",
        default="robust",
        choices=["robust", "weighted", "park_martin", "andreff", "daniilidis"],
        help="solver (park_martin with --pairs consecutive is the paper's)",
    )
    p.add_argument("--pairs", default="all", choices=["all", "consecutive"])
    p.add_argument(
        "--laser-noise",
        nargs=2,
        type=float,
        metavar=("DEG", "MM"),
        default=(LASER_STATION_NOISE.rot_deg, LASER_STATION_NOISE.trans_mm),
    )
    p.add_argument(
        "--magnetic-noise",
        nargs=2,
        type=float,
        metavar=("DEG", "MM"),
        default=None,
        help="a station's magnetic pose noise (default: judged from the residuals)",
    )
    p.set_defaults(func=run)


def report(r: HandEyeResult) -> str:
    lines = [
        f"method {r.method} ({r.pairs} pairs), {r.n_stations} stations, "
        f"{int(np.sum(r.used))} used, {r.iterations} iterations"
    ]
    lines.append("station  rot deg  trans mm  mahalanobis^2  ")
    for i in range(r.n_stations):
        flag = "OUTLIER" if r.outlier[i] else ("" if r.used[i] else "not used")
        lines.append(
            f"{i:7d}  {r.residual_rot_deg[i]:7.3f}  {r.residual_trans_mm[i]:8.3f}  "
            f"{r.mahalanobis2[i]:13.2f}  {flag}"
        )
    lines.append(
        f"expected accuracy of X (1 sigma): {r.sigma_rot_deg:.3f} deg, {r.sigma_trans_mm:.3f} mm"
    )
    lines.extend(f"note: {n}" for n in r.notes)
    return "\n".join(lines)


def _noise(pair: list[float] | None) -> SensorNoise | None:
    return None if pair is None else SensorNoise(*pair)


def _write(args: argparse.Namespace, r: HandEyeResult) -> int:
    calfile.write(args.out, calfile.CalibrationFile.from_result(r))
    print(report(r))
    print(f"wrote {args.out}")
    return 0


def _load_stations(path: Path) -> tuple[np.ndarray, np.ndarray]:
    T_bf, T_tr = [], []
    with open(path) as fh:
        for n, line in enumerate(fh, 1):
            if not line.strip():
                continue
            try:
                d = json.loads(line)
                a = np.array(d["laser"]["T"], float)
                b = np.array(d["magnetic"]["T"], float)
            except (ValueError, KeyError, TypeError) as exc:
                raise SystemExit(
                    f"hybridd calibrate: {path}:{n}: not a station ({type(exc).__name__}: {exc})"
                ) from None
            if a.shape != (4, 4) or b.shape != (4, 4):
                raise SystemExit(
                    f"hybridd calibrate: {path}:{n}: laser.T and magnetic.T must be 4x4"
                )
            T_bf.append(a)
            T_tr.append(b)
    return np.array(T_bf), np.array(T_tr)


def _offline(args: argparse.Namespace) -> int:
    try:
        T_bf, T_tr = _load_stations(args.stations)
    except OSError as exc:
        print(f"hybridd calibrate: {exc}", file=sys.stderr)
        return 2
    except SystemExit as exc:
        print(exc, file=sys.stderr)
        return 2
    try:
        r = calibrate(
            T_bf,
            T_tr,
            laser=SensorNoise(*args.laser_noise),
            magnetic=_noise(args.magnetic_noise),
            method=args.method,
            pairs=args.pairs,
        )
    except CalibrationError as exc:
        print(f"hybridd calibrate: {exc}", file=sys.stderr)
        return 1
    return _write(args, r)


def _fixture(args: argparse.Namespace) -> FixtureGeometry:
    if getattr(args, "fixture_geometry", None) is not None:
        return args.fixture_geometry
    if args.fixture_pts is None:
        return FixtureGeometry(fixture_points_m(), (1, 2, 3))
    d = json.loads(args.fixture_pts.read_text())
    return FixtureGeometry(np.array(d["pts_m"], float), tuple(int(i) for i in d["ids"]))


def _feeds(args: argparse.Namespace) -> tuple[StationCollector, Callable, Callable, Callable]:
    """The station collector, and what feeds it: (collector, on_laser, on_magnetic,
    reset(port role)), each record stamped as the daemon stamps it (`args`' bauds and
    latencies)."""
    addresses = parse_addresses(args.addresses)
    collector = StationCollector(
        _fixture(args),
        reference_address=args.reference,
        laser_noise=SensorNoise(*args.laser_noise),
        magnetic_noise=_noise(args.magnetic_noise),
        min_stations=args.min_stations,
        target_rot_deg=args.target_deg,
        target_trans_mm=args.target_mm,
    )
    laser_baud, magnetic_baud = _bauds(args)
    laser_clock = LaserClock(round(args.laser_latency_ms * 1e6), byte_ns(laser_baud))
    slot_clock = SlotClock(
        addresses,
        round(args.slot_ms * 1e6),
        round(args.magnetic_latency_ms * 1e6),
        byte_ns(magnetic_baud),
        record_bytes(DriverOptions("ascension", addresses=addresses)),  # as _live sets it up
    )

    def on_laser(ev: object) -> None:
        if isinstance(ev, LaserCycle):
            pts = {f.pt_id: f.pos_m for f in ev.fixes if f.status == "V" and f.pos_m}
            collector.add_laser(laser_clock.epoch_ns(ev), pts)

    def on_magnetic(ev: object) -> None:
        if isinstance(ev, MagneticRecord):
            T = np.eye(4)
            T[:3, :3] = quat_to_matrix(*ev.quat_wxyz)
            T[:3, 3] = ev.pos_m
            collector.add_magnetic(slot_clock.measured_ns(ev), ev.address, T)

    def reset(role: str) -> None:  # the device was restarted: its clock starts again
        (laser_clock if role == "laser" else slot_clock).reset()

    return collector, on_laser, on_magnetic, reset


def _bauds(args: argparse.Namespace) -> tuple[int, int]:
    """The laser's and the magnetic tracker's bauds."""
    return args.laser_baud or args.baud, args.magnetic_baud or args.baud


async def _live(args: argparse.Namespace) -> int:
    collector, on_laser, on_magnetic, _ = _feeds(args)
    laser_baud, magnetic_baud = _bauds(args)
    addresses = parse_addresses(args.addresses)
    ports = []
    for name, url, opts, handler in (
        ("laser", args.laser, DriverOptions("lbt1", baudrate=laser_baud), on_laser),
        (
            "magnetic",
            args.magnetic,
            DriverOptions("ascension", baudrate=magnetic_baud, addresses=addresses),
            on_magnetic,
        ),
    ):
        d = make_driver(opts)
        ports.append(
            SerialPort(
                PortSettings(name, url, opts.baudrate),
                d.decoder,
                d.startup,
                handler,
                shutdown=d.shutdown,
            )
        )
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    tasks = [asyncio.create_task(p.run()) for p in ports]
    deadline = time.monotonic() + args.max_seconds
    windows: list = []
    last_count = -1
    try:
        while args.time_offset and not stop.is_set() and time.monotonic() < deadline:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), 1.0)
        while not args.time_offset and not stop.is_set() and time.monotonic() < deadline:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), 1.0)
            windows = collector.stations()
            prog = collector.progress(windows, time.monotonic_ns())
            state = "still" if prog.still_now else "moving / waiting"
            if prog.stations != last_count or prog.done:
                print(f"[{state}] {prog.stations} station(s) captured; {prog.hint}", flush=True)
                last_count = prog.stations
            if prog.done:
                break
    finally:
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await t
    return _finish(args, collector)


def _finish(args: argparse.Namespace, collector: StationCollector) -> int:
    """The time offset, or X solved from the stations collected and written."""
    if args.time_offset:
        return _report_offset(collector, args.magnetic_latency_ms)
    windows = collector.stations()
    try:
        r = collector.solve(windows)
    except CalibrationError as exc:
        print(f"hybridd calibrate: {len(windows)} stations: {exc}", file=sys.stderr)
        return 1
    rc = _write(args, r)
    if r.sigma_rot_deg > args.target_deg or r.sigma_trans_mm > args.target_mm:
        print(f"hybridd calibrate: the target was not reached: {r.sigma_rot_deg:.3f} deg / "
              f"{r.sigma_trans_mm:.2f} mm 1-sigma against {args.target_deg:g} / "
              f"{args.target_mm:g} (stopped at --max-seconds or Ctrl-C, or the capture "
              "ended): the file is written; more stations, turned about other axes, do "
              "better", file=sys.stderr)  # fmt: skip
    return rc


def _report_offset(collector: StationCollector, latency_ms: float) -> int:
    streams = (
        *settled(collector.t_laser_ns, collector.T_beacon_fixture),
        *settled(collector.t_magnetic_ns, collector.T_transmitter_refrx),
    )
    try:
        est = estimate_time_offset(*streams)
    except (ValueError, IndexError) as exc:
        print(f"hybridd calibrate: no time offset: {exc}", file=sys.stderr)
        return 1
    stderr_ms, pieces = offset_uncertainty_ms(*streams)
    print(
        json.dumps(
            {
                "offset_ms": round(est.offset_ms, 3),
                "stderr_ms": None if math.isnan(stderr_ms) else round(stderr_ms, 3),
                "pieces_ms": [round(x, 3) for x in pieces],
                "correlation": round(est.correlation, 3),
                "overlap_s": round(est.overlap_s, 1),
            }
        )
    )
    if est.correlation < MIN_CORRELATION:
        print(f"hybridd calibrate: no time offset: the streams' turns correlate at "
              f"{est.correlation:.2f} only: turn the fixture about briskly while it is "
              "measured", file=sys.stderr)  # fmt: skip
        return 1
    said = f"magnetic stamps late by {est.offset_ms:+.2f} ms against the laser's"
    if math.isnan(stderr_ms) or stderr_ms > MAX_STDERR_MS:
        spread = "" if math.isnan(stderr_ms) else f" (+-{stderr_ms:.1f} ms over its stretches)"
        advice = (
            "too uncertain to go by; measure for longer (--max-seconds), turning the "
            "fixture about briskly, and leave latency_ms as it is until then"
        )
        print(f"{said}{spread}: {advice}")
    elif abs(est.offset_ms) <= 2 * stderr_ms:
        advice = (
            f"no offset beyond its uncertainty; leave the magnetic latency_ms at {latency_ms:g}"
        )
        print(f"{said} +-{stderr_ms:.2f} ms: {advice}")
    else:
        new_ms = latency_ms + est.offset_ms
        advice = f"set the magnetic latency_ms to {new_ms:.2f} (it was {latency_ms:g})"
        print(f"{said} +-{stderr_ms:.2f} ms, with the laser's latency_ms as given: {advice}")
    print("(measured with the transmitter on a stand: worn, its sway reads as about 1 ms)")
    return 0


def _from_config(args: argparse.Namespace) -> str | None:
    """Fill the live arguments from the configuration; the problem, if any."""
    from hybridd.config.load import load_config
    from hybridd.config.problems import ConfigError

    try:
        cfg = load_config(args.config, ports_must_exist=False).config
    except ConfigError as exc:
        return str(exc)
    return _from_cfg(args, cfg, args.config)


def _from_cfg(args: argparse.Namespace, cfg: HybriddConfig, where: object) -> str | None:
    """Fill the arguments from a configuration (`where` names it); the problem, if any."""
    objects = {o.name: o for o in cfg.object}
    name = args.object or (next(iter(objects)) if len(objects) == 1 else None)
    if name not in objects:
        which = f"no object {args.object!r}" if args.object else "several objects"
        return f"{where}: {which}: give --object, one of {', '.join(objects)}"
    obj = objects[name]
    args.object = name
    lasers = {la.name: la for la in cfg.laser}
    laser = lasers[(obj.lasers or list(lasers))[0]]
    args.laser, args.magnetic = laser.port, obj.magnetic.port
    args.laser_baud, args.magnetic_baud = laser.baud, obj.magnetic.baud
    args.laser_latency_ms, args.magnetic_latency_ms = laser.latency_ms, obj.magnetic.latency_ms
    args.slot_ms = obj.magnetic.slot_ms
    args.addresses = ",".join(str(a) for a in obj.magnetic.addresses)
    args.reference = obj.magnetic.reference_address
    args.fixture_geometry = FixtureGeometry(
        np.array(obj.fixture.pts_m, float), tuple(obj.fixture.pt_ids)
    )
    return None


def _from_capture(args: argparse.Namespace) -> int:
    """X, or the time offset, from a recorded session: its laser's and its object's
    magnetic tracker's records fed in their arrival order, stamped as live."""
    from hybridd.cli._capture import refused
    from hybridd.config.specs import magnetic_port_id
    from hybridd.recording.capture import CaptureError, plan_of, read_capture, record_from_json

    try:
        header, events = read_capture(args.capture)
        cfg, _ = plan_of(header, str(args.capture))
    except (OSError, ValueError) as exc:
        return refused("hybridd calibrate", exc)
    problem = _from_cfg(args, cfg, args.capture)
    if problem is not None:
        print(f"hybridd calibrate: {problem}", file=sys.stderr)
        return 2
    obj = next(o for o in cfg.object if o.name == args.object)
    laser = (obj.lasers or [la.name for la in cfg.laser])[0]
    roles = {laser: "laser", magnetic_port_id(obj.name): "magnetic"}
    collector, on_laser, on_magnetic, reset = _feeds(args)
    feed = {"laser": on_laser, "magnetic": on_magnetic}
    try:
        for n, ev in enumerate(events, 1):
            role = roles.get(ev.get("port"))  # type: ignore[arg-type]
            if role is None:
                continue
            if ev["type"] == "reset":
                reset(role)
            elif ev["type"] in ("laser", "magnetic"):
                try:
                    feed[role](record_from_json(ev))
                except (KeyError, TypeError, ValueError) as exc:
                    raise CaptureError(f"{args.capture}: event {n}: malformed, {exc!r}") from None
    except CaptureError as exc:
        return refused("hybridd calibrate", exc)
    if not args.time_offset:
        print(f"{len(collector.stations())} station(s) captured", flush=True)
    return _finish(args, collector)


def run(args: argparse.Namespace) -> int:
    if args.time_offset and args.stations is not None:
        print("hybridd calibrate: --time-offset is measured from the streams (live, or a "
              "--capture), not from a --stations file", file=sys.stderr)  # fmt: skip
        return 2
    given = [k for k in ("stations", "capture", "config", "laser") if getattr(args, k)]
    if len(given) > 1:
        print(f"hybridd calibrate: {' and '.join('--' + k for k in given)} do not go "
              "together: give one source of stations", file=sys.stderr)  # fmt: skip
        return 2
    if args.out is None and not args.time_offset:
        print("hybridd calibrate: give --out FILE, the calibration file to write",
              file=sys.stderr)  # fmt: skip
        return 2
    if args.stations is not None:
        return _offline(args)
    if args.capture is not None:
        return _from_capture(args)
    if args.config is not None:
        problem = _from_config(args)
        if problem is not None:
            print(f"hybridd calibrate: {problem}", file=sys.stderr)
            return 2
    if not (args.laser and args.magnetic):
        print(
            "hybridd calibrate: give --stations FILE, --config FILE, or --laser PORT and "
            "--magnetic PORT",
            file=sys.stderr,
        )
        return 2
    return run_loop(_live(args))
