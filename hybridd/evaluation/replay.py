"""Replay an emulated session's bytes through the real decoders and the tracker.

`emulated_session` runs the emulated shop floor in virtual time (every byte
on the real wire format, the real start-up sequences) and `replay` feeds the
chunks, merged in arrival order, through each port's decoder into a
`Tracker`, as the daemon would live. `tracker_for_truth` builds the tracker
the emulated site calls for from the ground truth's header (site survey,
fixture geometry, the true X or a calibrated one), with the main estimator
or a baseline (`mode`, see `hybridd.fusion.modes`); `smoothed` gives the
session's poses from the offline smoother (`hybridd.fusion.smoother`).
"""

from __future__ import annotations

import heapq
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from hybridd.config.emulated import emulated_distortion_zone
from hybridd.config.model import DistortionZone
from hybridd.config.specs import distortion_zone
from hybridd.drivers import DriverOptions, make_driver
from hybridd.emulator.beacons import OVERLAP_M
from hybridd.emulator.crew import default_laser_baud, magnetic_device
from hybridd.emulator.line import LineNoise
from hybridd.emulator.offline import Capture, capture
from hybridd.emulator.shopfloor import ShopFloorOptions
from hybridd.fusion.estimator import EstimatorConfig
from hybridd.fusion.modes import ModeTracker
from hybridd.fusion.observations import Observation, PoseEstimate
from hybridd.fusion.smoother import SessionSmoother
from hybridd.fusion.tracker import (
    LaserSpec,
    ObjectSpec,
    ObservationRecorder,
    RecordSink,
    Tracker,
)
from hybridd.geometry.fixture import FixtureGeometry
from hybridd.protocols.serial_line import byte_ns
from hybridd.records import LaserCycle, MagneticRecord

OBJECT = "worker"


@dataclass(slots=True)
class Session:
    """An emulated session and the decoders that were started against it."""

    capture: Capture
    driver_options: dict[str, DriverOptions]
    header: dict[str, object]


def emulated_session(
    seconds: float = 120.0,
    seed: int = 1,
    receivers: int = 3,
    scenario: str = "default",
    laser_baud: int | None = None,
    magnetic_baud: int = 115200,
    beacon_pairs: int = 1,
    beacon_overlap_m: float = OVERLAP_M,
    workers: int = 1,
    line_noise: LineNoise | None = None,
) -> Session:
    """`beacon_pairs` 2: the floor split between two laser controllers (ports `laser` and
    `laser2`, `hybridd.emulator.beacons`), their stretches `beacon_overlap_m` apart.
    `workers` > 1: a crew (`hybridd.emulator.crew`), magnetic ports `magnetic`,
    `magnetic2`, ...; `laser_baud` defaults to the emulator's for the crew (115200 for
    one worker). `line_noise`: bytes corrupted on the devices' lines, as `simulate
    --line-noise`."""
    laser_baud = laser_baud or default_laser_baud(workers)
    opts = ShopFloorOptions(
        scenario=scenario,
        seconds=seconds,
        seed=seed,  # type: ignore[arg-type]
        receivers=receivers,
        beacon_pairs=beacon_pairs,
        beacon_overlap_m=beacon_overlap_m,
        laser_baud=laser_baud,
        magnetic_baud=magnetic_baud,
        workers=workers,
        line_noise=line_noise or LineNoise(),
    )
    addresses = tuple(range(1, receivers + 1))
    lasers = ["laser", "laser2"][:beacon_pairs]
    magnetic = DriverOptions("ascension", baudrate=magnetic_baud, addresses=addresses, settle_s=0.0)
    options = {
        **{name: DriverOptions("lbt1", baudrate=laser_baud) for name in lasers},
        **{magnetic_device(k): magnetic for k in range(1, workers + 1)},
    }
    drivers = {k: make_driver(o) for k, o in options.items()}
    cap = capture(
        opts,
        {k: d.startup for k, d in drivers.items()},
        {k: d.decoder for k, d in drivers.items()},
        poses=False,
    )
    bad = {k: r.error for k, r in cap.startup.items() if not r.ok}
    if bad:
        raise RuntimeError(f"emulated start-up failed: {bad}")
    return Session(cap, options, cap.truth[0])


def estimator_config_for_truth(
    header: dict, X_fixture_refrx: np.ndarray | None = None, **overrides: object
) -> EstimatorConfig:
    receivers = {int(a): name for a, name in header["receivers"].items()}
    geo = FixtureGeometry(np.array(header["fixture_pts_m"]), tuple(header["pt_ids"]))
    X = np.array(header["X_fixture_refrx"]) if X_fixture_refrx is None else X_fixture_refrx
    cfg = EstimatorConfig(
        X_fixture_refrx=X,
        fixture=geo,
        reference_address=1,
        components={a: n for a, n in receivers.items() if a != 1},
        # as the emulated floor's configuration has it (`config.emulated`)
        distortion_zones=(distortion_zone(DistortionZone(**emulated_distortion_zone())),),
    )
    return replace(cfg, **overrides) if overrides else cfg


def specs_for_truth(
    header: dict, config: EstimatorConfig | None = None
) -> tuple[list[LaserSpec], ObjectSpec]:
    """The emulated site's laser controllers (one per beacon pair) and its one object, as
    the daemon would plan them."""
    addresses = tuple(int(a) for a in header["receivers"])
    pairs = header.get("beacon_pairs") or [
        {"name": "laser", "T_world_beacon": header["T_world_beacon"]}
    ]  # a truth file of before the beacon pairs: the one laser
    lasers = [
        LaserSpec(
            port=p["name"],
            T_world_beacon=np.array(p["T_world_beacon"]),
            latency_ns=int(p.get("latency_ns", header["laser"]["latency_ns"])),
            byte_ns=byte_ns(int(header["laser"]["baud"])),
        )
        for p in pairs
    ]
    obj = ObjectSpec(
        name=OBJECT,
        magnetic_port="magnetic",
        addresses=addresses,
        estimator=config or estimator_config_for_truth(header),
        pt_ids=tuple(header["pt_ids"]),
        slot_ns=int(header["magnetic"]["slot_ns"]),
        latency_ns=int(header["magnetic"]["measure_to_slot_end_ns"]),
        byte_ns=byte_ns(int(header["magnetic"]["baud"])),
    )
    return lasers, obj


def objects_for_truth(header: dict, config: EstimatorConfig | None = None) -> list[ObjectSpec]:
    """The emulated site's tracked objects: its one worker (`OBJECT`, as `specs_for_truth`),
    or a crew's (the header's `workers`, named as in the emulated configuration), each with
    its own PTs and magnetic port; `config` is every worker's estimator, but for its PTs."""
    _, obj = specs_for_truth(header, config)
    crew = header.get("workers")
    if not crew:
        return [obj]
    out = []
    for w in crew:
        pt_ids = tuple(int(i) for i in w["pt_ids"])  # type: ignore[index]
        geo = replace(obj.estimator.fixture, ids=pt_ids)
        out.append(
            replace(
                obj,
                name=str(w["name"]),  # type: ignore[index]
                magnetic_port=str(w["device"]),  # type: ignore[index]
                pt_ids=pt_ids,
                estimator=replace(obj.estimator, fixture=geo),
            )
        )
    return out


def tracker_for_truth(
    header: dict,
    config: EstimatorConfig | None = None,
    mode: str = "hybridd",
    options: object | None = None,
) -> Tracker:
    """The emulated site's tracker; `mode` picks the estimator ("hybridd", "paper", "hold"),
    `options` a baseline's settings."""
    lasers, _ = specs_for_truth(header, config)
    objects = objects_for_truth(header, config)
    if mode == "hybridd" and options is None:
        return Tracker(lasers, objects)
    return ModeTracker(lasers, objects, mode, options)


def smoothed(session: Session, config: EstimatorConfig | None = None) -> list[PoseEstimate]:
    """The session's poses from the offline smoother (`hybridd replay --smooth`)."""
    lasers, _ = specs_for_truth(session.header, config)
    smoother = SessionSmoother(lasers, objects_for_truth(session.header, config))
    return replay(session, smoother) + smoother.finish()


def observations(session: Session, config: EstimatorConfig | None = None) -> list[Observation]:
    """The session's object's observations as its estimator would get them (live order)."""
    lasers, obj = specs_for_truth(session.header, config)
    tracker = Tracker(lasers, [obj], ObservationRecorder)
    replay(session, tracker)
    recorder = tracker.estimators[obj.name]
    assert isinstance(recorder, ObservationRecorder)
    return recorder.observations


def replay(
    session: Session,
    tracker: RecordSink,
    on_pose: Callable[[PoseEstimate], None] | None = None,
    published_ns: list[int] | None = None,
) -> list[PoseEstimate]:
    """Every pose the tracker publishes for the session's bytes, in publication order;
    `published_ns`, if given, gets each one's publication time (host ns: the arrival of
    the bytes that completed the record it came from), in the same order."""
    # fresh decoders: a replay is repeatable, and streaming needs no start-up state
    decoders = {name: make_driver(o).decoder for name, o in session.driver_options.items()}
    streams = [
        [(t, name, data) for t, data in chunks] for name, chunks in session.capture.chunks.items()
    ]
    out: list[PoseEstimate] = []
    for t, name, data in heapq.merge(*streams):
        dec = decoders[name]
        before = dec.counters.discarded_bytes
        dec.receive_data(data, t)
        lost = dec.counters.discarded_bytes != before
        for record in dec.drain():
            if isinstance(record, LaserCycle | MagneticRecord):
                poses = tracker.on_record(name, record, maybe_lost=lost)
                if on_pose is not None:
                    for p in poses:
                        on_pose(p)
                if published_ns is not None:
                    published_ns.extend([t] * len(poses))
                out.extend(poses)
    return out
