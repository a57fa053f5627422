"""The daemon: ports, tracker, publisher, status, systemd, in one asyncio TaskGroup.

    SerialPort (one per laser, one per object's magnetic tracker)
        --on_event (sync)--> PosePipeline: Tracker.on_record --> bounded pose queue
    publisher task: queue --> payload --> Zenoh put (one declared publisher per key)
    status task: status document at status_hz and on every port state change
    ready task: sd_notify READY=1 once every port streams and every object has a pose out
        (or, degraded, after [service] ready_timeout_s)
    watchdog task: sd_notify WATCHDOG=1 every WatchdogSec/2, from the loop itself
    queries (state, latest poses, pose_at): answered on the loop
    SIGHUP (`hybridd.daemon.reload`): the file read again; limits and zones retuned, or
        objects added, removed and remade with their ports and keys (`_change_objects`)
    SIGUSR1: the flight recorder's window dumped to a capture

A camera ([[object.camera]]) is one more component: the tracker follows
each fixture pose with the camera's, and the pipeline keeps the fixture's
recent poses for the camera's `pose_at` queryable (hybridd.daemon.pose_at),
and every other component's for its own (`[output] pose_at_history_s`).

Every task belongs to one TaskGroup: a stop request (SIGTERM, SIGINT) or a
task that fails unwinds them all (the ports write their devices' stop
commands as they close), then the Zenoh session is closed under a time-out.
A port restart (reconnect, silence, failed start-up) resets that port's
clock mapping in the tracker: the device's clock started again.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path

import orjson
import zenoh

from hybridd.config.load import Loaded, load_config
from hybridd.config.model import HybriddConfig, Object
from hybridd.config.problems import ConfigError
from hybridd.config.specs import Plan, PortPlan, plan
from hybridd.daemon.cpu import CpuMeter
from hybridd.daemon.gc_pauses import GcPauses, freeze_startup_heap
from hybridd.daemon.pipeline import ComponentState, PosePipeline
from hybridd.daemon.pose_at import PoseAt, Reply, Target, histories_for, targets_for
from hybridd.daemon.publisher import PosePublisher
from hybridd.daemon.reload import (
    ReloadPlan,
    named,
    plan_reload,
    recalibrated,
    reconfigure,
    retune,
)
from hybridd.daemon.sd_notify import Notifier, watchdog_interval_s
from hybridd.daemon.status import status_document, summary
from hybridd.drivers import make_driver
from hybridd.fusion.kernels import warm_up
from hybridd.fusion.modes import make_estimator
from hybridd.fusion.pose_history import PoseHistory
from hybridd.fusion.tracker import Tracker
from hybridd.output.keys import Keys
from hybridd.output.publisher import ZenohOutput
from hybridd.output.utc import UtcClock
from hybridd.output.zenoh_config import zenoh_config
from hybridd.recording.capture import CaptureWriter, calibration_files
from hybridd.recording.flight import FlightRecorder, Recorder, Tee, write_dump
from hybridd.records import LaserCycle, MagneticRecord
from hybridd.transport.serial_port import SerialPort

log = logging.getLogger("hybridd.daemon")

CLOSE_TIMEOUT_S = 0.5
LASER_DISAGREEMENT_WARN_MM = 5.0  # two beacon pairs' fixes of one object this far apart
KERNELS_TIMEOUT_S = 120.0  # the first compilation of the kernels, a slow machine included
DUMP_WAIT_S = 2.0  # at stop, for a flight recorder's dump being written (TimeoutStopSec 5 s)


def dump_dir(configured: str) -> Path:
    """Where the flight recorder's captures go: `[service] dump_dir`, else systemd's
    StateDirectory, else the working directory."""
    if configured:
        return Path(configured)
    state = os.environ.get("STATE_DIRECTORY", "").split(":")[0]
    return Path(state) if state else Path.cwd()


def _new_dump_file(folder: Path) -> Path:
    """A new, empty `hybridd-dump-<UTC time>[-N].jsonl` in `folder` (made if missing),
    created here so that two dumps never share a name."""
    folder.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    for n in range(1, 1000):
        path = folder / (
            f"hybridd-dump-{stamp}.jsonl" if n == 1 else f"hybridd-dump-{stamp}-{n}.jsonl"
        )
        try:
            path.open("x").close()
        except FileExistsError:
            continue
        return path
    raise FileExistsError(f"{folder}: a thousand dumps in one second")


def prune_dumps(folder: Path, keep: int) -> list[Path]:
    """Remove all but the newest `keep` flight recorder captures in `folder` (their names
    sort by time); the ones removed."""
    dumps = sorted(folder.glob("hybridd-dump-*.jsonl"), key=lambda p: (p.stat().st_mtime, p.name))
    gone = dumps[: max(len(dumps) - keep, 0)]
    for p in gone:
        p.unlink(missing_ok=True)
    return gone


def _json(doc: dict) -> bytes:
    """A status or state document: valid JSON (a non-finite number is null, as in poses)."""
    return orjson.dumps(doc, option=orjson.OPT_SERIALIZE_NUMPY)


def components_of(obj: Object, cameras: bool = True) -> list[str]:
    """An object's components: its fixture's, its receivers', its cameras'."""
    own = [obj.fixture.component, *(c.name for c in obj.component)]
    return own + [c.name for c in obj.camera] if cameras else own


class _StopRequestedError(Exception):
    """Raised in the TaskGroup's body to unwind every task."""


@dataclass(slots=True)
class Reloads:
    """SIGHUP's reloads so far, for the status."""

    count: int = 0
    applied: int = 0
    last: str | None = None  # applied, unchanged, refused, restart needed, failed
    problems: list[str] = field(default_factory=list)  # the last one's

    def as_dict(self) -> dict[str, object]:
        return {"count": self.count, "applied": self.applied, "last": self.last,
                "problems": list(self.problems)}  # fmt: skip


class Daemon:
    """Build with a checked configuration; `await run(stop)`; returns the exit status."""

    def __init__(self, loaded: Loaded, notifier: Notifier | None = None) -> None:
        cfg = loaded.config
        self.cfg = cfg
        self.config_path = loaded.path
        self._reload_from = loaded.given or loaded.path  # a symlink re-pointed: read anew
        self.plan = plan(cfg, loaded.base_dir)
        mode = "hybridd" if cfg.estimator.mode == "hybrid" else cfg.estimator.mode
        self.tracker = Tracker(
            self.plan.lasers,
            self.plan.objects,
            estimator_factory=lambda name, c: make_estimator(mode, name, c),
        )
        # (object, component) -> its poses of the last moments, its pose_at target, what it
        # has published; every object's, added and removed with it (`_track`, `_untrack`)
        self.histories: dict[tuple[str, str], PoseHistory] = {}
        self.pose_at_targets: list[Target] = []
        self.components: dict[tuple[str, str], ComponentState] = {}
        self._track(cfg, self.plan, [o.name for o in cfg.object])
        self.pipeline = PosePipeline(self.tracker, cfg.output.queue_size, self.histories)
        self.keys = Keys(cfg.zenoh.key_prefix, cfg.site.name)
        self.output = ZenohOutput(
            self.keys,
            list(self.components),
            cfg.output.encoding,
            cfg.output.express,
            zenoh_config(cfg.zenoh, loaded.base_dir),
            ros2=cfg.output.ros2,
        )
        self.notifier = notifier or Notifier()
        self.ports: dict[str, SerialPort] = {}
        for pp in self.plan.ports:
            self._add_port(pp)
        self.utc = UtcClock()
        self.pose_at = PoseAt(
            self.keys, self.pose_at_targets, self.histories, cfg.output.encoding, self.utc
        )
        self.publisher = PosePublisher(
            self.pipeline,
            self.output,
            self.components,
            cfg.site.name,
            cfg.output.encoding,
            self.utc,
        )
        self.t_start_ns = time.monotonic_ns()
        self.ready = False
        self._warned_lasers: set[tuple[str, str]] = set()  # (object, laser) warned of
        self.cpu = CpuMeter()
        self.gc_pauses = GcPauses()
        self._cpu_last = self._sample_cpu()
        self._kick = asyncio.Event()
        self.closed_cleanly = True
        # a capture's header, as at start (the files may change while it runs): for
        # --record's and the flight recorder's
        self.capture_header = (
            loaded.text or loaded.path.read_text(),
            loaded.base_dir,
            calibration_files(cfg, loaded.base_dir),
        )
        self.files = self.capture_header[2]  # the calibration files in force (a reload's)
        self.reloads = Reloads()
        self._tg: asyncio.TaskGroup | None = None  # the running daemon's
        self._port_tasks: dict[str, asyncio.Task] = {}
        self._applying: asyncio.Task | None = None  # a reload changing the objects
        self._reload_again = False  # a SIGHUP came meanwhile
        self._serves_pose_at = bool(self.pose_at_targets)  # the queryable, at start
        self._stop: asyncio.Event | None = None
        self._recorders: list[Recorder] = []
        self.flight: FlightRecorder | None = None
        if cfg.service.flight_recorder_s > 0:
            self.flight = FlightRecorder(
                round(cfg.service.flight_recorder_s * 1e9), self.utc.offset_ns
            )
            self._add_recorder(self.flight)
        self._dumping: set[asyncio.Task] = set()

    def record_to(self, writer: CaptureWriter) -> None:
        """`hybridd run --record`: every record, pose and byte on the wire into `writer`."""
        # first: a file can fail (a full disk); a reload it failed to record is then taken
        # by none, the flight recorder in memory included
        self._add_recorder(writer, first=True)

    def _add_recorder(self, recorder: Recorder, first: bool = False) -> None:
        self._recorders.insert(0 if first else len(self._recorders), recorder)
        tee = Tee(self._recorders)
        self.pipeline.recorder = tee
        for port in self.ports.values():
            port.on_bytes = tee.wire

    # ------------------------------------------------------------ objects (start, reload)

    def _track(self, cfg: HybriddConfig, specs: Plan, names: list[str]) -> None:
        """The components of objects `names` (of `cfg`, planned as `specs`): their states,
        the histories and pose_at targets `[output]` asks for."""
        out_cfg = cfg.output
        objs = [o for o in cfg.object if o.name in names]
        # the fixture's and receivers' components (not cameras)
        tracked = [(o.name, comp) for o in objs for comp in components_of(o, cameras=False)]
        cameras = [c for c in specs.cameras if c.object in names]
        self.histories.update(
            histories_for(cameras, tracked, round(out_cfg.pose_at_history_s * 1e9))
        )
        self.pose_at_targets += targets_for(
            cameras,
            tracked if out_cfg.pose_at_history_s > 0 else [],
            round(out_cfg.pose_at_max_gap_ms * 1e6),
        )
        for o in objs:
            for comp in components_of(o):
                self.components.setdefault((o.name, comp), ComponentState())

    def _untrack(self, names: list[str], keep: set[tuple[str, str]]) -> None:
        """Objects `names` tracked no more: their histories and targets go, and the states
        of their components not in `keep` (a remade object's same components publish on)."""
        for key in [k for k in self.histories if k[0] in names]:
            del self.histories[key]
        self.pose_at_targets[:] = [t for t in self.pose_at_targets if t.object not in names]
        for key in [k for k in self.components if k[0] in names and k not in keep]:
            del self.components[key]

    def _add_port(self, pp: PortPlan) -> SerialPort:
        driver = make_driver(pp.driver)
        name = pp.settings.name
        port = SerialPort(
            pp.settings,
            driver.decoder,
            driver.startup,
            self._on_event(name, driver.decoder.counters),
            shutdown=driver.shutdown,
            on_state=self._on_state,
        )
        if self.pipeline.recorder is not None:
            port.on_bytes = self.pipeline.recorder.wire
        self.ports[name] = port
        return port

    def _start_port(self, name: str) -> None:
        assert self._tg is not None
        self._port_tasks[name] = self._tg.create_task(self.ports[name].run(), name=f"port {name}")

    async def _stop_port(self, name: str) -> None:
        """Stop port `name` (its device's stop commands written as it closes)."""
        task = self._port_tasks.pop(name, None)
        if task is not None:
            task.cancel()
            await asyncio.wait([task])  # not `await task`: that would swallow our own cancel

    def dump_flight_recorder(self) -> None:
        """SIGUSR1: the flight recorder's window into a capture in `dump_dir`, written by a
        thread (the loop only copies the window's references)."""
        if self.flight is None:
            log.warning("SIGUSR1: the flight recorder is off ([service] flight_recorder_s = 0)")
            return
        flight = self.flight
        events = flight.window()
        try:
            path = _new_dump_file(dump_dir(self.cfg.service.dump_dir))
        except OSError as exc:
            self._dump_failed(f"cannot create a file in {exc.filename or 'dump_dir'}: {exc}")
            return
        text, base_dir, files = self.capture_header
        if flight.config_text is not None:  # a reload's, if one was in force at its start
            text, files = flight.config_text, flight.config_files or files
        offset = flight.utc_offset_ns  # in force at the window's start: the header's
        task = asyncio.get_running_loop().create_task(
            self._write_dump(path, events, text, base_dir, files, offset)
        )
        self._dumping.add(task)
        task.add_done_callback(self._dumping.discard)

    def _dump_failed(self, why: str) -> None:
        assert self.flight is not None
        self.flight.dump_errors += 1
        self.flight.last_error = why
        log.error("SIGUSR1: the flight recorder was not written: %s", why)
        self._kick.set()

    async def _write_dump(self, path: Path, events, text, base_dir, files, offset) -> None:
        flight = self.flight
        assert flight is not None
        try:
            n = await asyncio.to_thread(write_dump, path, events, text, base_dir, files, offset)
        except Exception as exc:  # a full disk, or a bug: said, and the daemon goes on
            self._dump_failed(f"{path}: {exc!r}")
            return
        flight.dumps += 1
        flight.last_dump = str(path)
        try:
            for old in prune_dumps(path.parent, self.cfg.service.dump_keep):
                log.info("removed the old flight recorder capture %s", old)
        except OSError as exc:
            log.warning("could not remove old flight recorder captures: %s", exc)
        span_s = (events[-1][0] - events[0][0]) / 1e9 if events else 0.0
        log.warning("SIGUSR1: the last %.1f s (%d events) written to %s", span_s, n, path)
        self._kick.set()  # the status says so at once

    # ------------------------------------------------------------ callbacks (loop)

    def _on_event(self, port: str, counters: object):
        on_record = self.pipeline.on_record

        def on_event(event: object) -> None:
            if isinstance(event, LaserCycle | MagneticRecord):
                on_record(port, event, counters.discarded_bytes)  # type: ignore[attr-defined]

        return on_event

    def _on_state(self, port: str, state: str) -> None:
        if state == "starting":
            self.pipeline.reset_port(port)
        self._kick.set()

    # ------------------------------------------------------------ tasks

    def status(self, *, sample_cpu: bool = False) -> dict[str, object]:
        if sample_cpu:
            self._cpu_last = self._sample_cpu()
        return status_document(self, time.monotonic_ns(), self._cpu_last)

    def _sample_cpu(self) -> dict[str, float]:
        """The status's `cpu` block since the previous sample: CPU use and collector pauses."""
        return {**self.cpu.sample(), **self.gc_pauses.sample()}

    async def _status(self) -> None:
        period_s = 1.0 / self.cfg.output.status_hz
        while True:
            # not wait_for: on 3.11 a cancel that meets the kick's wake-up is lost, and a
            # stop right after a reload (which kicks) never ended this loop
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(period_s):
                    await self._kick.wait()
            self._kick.clear()
            self._follow_wall_clock()
            doc = self.status(sample_cpu=True)
            self.output.put_status(_json(doc))
            if self.ready:
                self.notifier.status(self._status_line(doc))
            self._warn_disagreeing_lasers(doc)

    def _follow_wall_clock(self) -> None:
        """UTC stamps follow a step of the wall clock (NTP's first sync after boot)."""
        step_ns = self.utc.follow()
        if step_ns is not None:
            if self.pipeline.recorder is not None:
                assert self.utc.last_step_at_ns is not None
                self.pipeline.recorder.utc(self.utc.last_step_at_ns, self.utc.offset_ns)
            log.warning(
                "the wall clock stepped by %+.3f s (NTP, or set by hand): poses are stamped "
                "with the new UTC time from now on (t_mono_ns is unaffected)",
                step_ns / 1e9,
            )

    def _warn_disagreeing_lasers(self, doc: dict) -> None:
        """Once per object and laser: its fixes and another laser's disagree (the status's
        `laser_disagreement_mm`) by more than `LASER_DISAGREEMENT_WARN_MM`."""
        for name, obj in doc["objects"].items():
            for laser, mm in obj["estimator"].get("laser_disagreement_mm", {}).items():
                if mm > LASER_DISAGREEMENT_WARN_MM and (name, laser) not in self._warned_lasers:
                    self._warned_lasers.add((name, laser))
                    log.warning(
                        "%s: the fixes of %s are %.1f mm from those of the laser before it "
                        "where both see the object: their surveys (T_world_beacon) or "
                        "latencies disagree; run hybridd calibrate-beacons on a capture",
                        name, laser, mm,
                    )  # fmt: skip

    async def _ready(self) -> None:
        """READY=1 once every port streams and every object has a pose out, or at the latest
        after `[service] ready_timeout_s` with what runs by then: a tracker left unplugged
        over a restart must not keep every other worker untracked (systemd would kill a
        service that never gets ready, over and over); its port keeps being retried."""
        deadline_s = time.monotonic() + self.cfg.service.ready_timeout_s
        while (missing := self._missing()) and time.monotonic() < deadline_s:
            await asyncio.sleep(0.05)
        self.ready = True
        if missing:
            log.warning("ready after %.0f s without everything: %s (retrying)",
                        self.cfg.service.ready_timeout_s, missing)  # fmt: skip
        else:
            log.info("ready: every port streams, every object has a pose out")
        self.notifier.ready(self._status_line(self.status()))
        self._kick.set()

    def _missing(self) -> str:
        """What keeps the site from running whole: ports not streaming, objects without a
        pose out ("" when nothing)."""
        idle = [n for n, p in self.ports.items() if p.stats.state != "streaming"]
        with_pose = {o for (o, _), cs in self.components.items() if cs.last_payload}
        dark = [o.name for o in self.cfg.object if o.name not in with_pose]
        parts = [f"ports not streaming: {', '.join(idle)}"] if idle else []
        parts += [f"objects without a pose: {', '.join(dark)}"] if dark else []
        return "; ".join(parts)

    def _status_line(self, doc: dict[str, object]) -> str:
        """STATUS= for `systemctl status`: the summary, marked degraded while anything is
        missing."""
        missing = self._missing()
        return f"degraded ({missing}); {summary(doc)}" if missing else summary(doc)

    async def _watchdog(self) -> None:
        interval_s = watchdog_interval_s()
        if interval_s is None:
            return
        while True:
            self.notifier.watchdog()
            await asyncio.sleep(interval_s / 2)

    # ------------------------------------------------------------ queries (answered on the loop)

    def _state_bytes(self) -> bytes:
        doc = {
            "v": 1,
            "status": self.status(),
            "poses": {
                o: {
                    c: cs.last.to_dict()
                    for (oo, c), cs in self.components.items()
                    if oo == o and cs.last
                }
                for o in dict.fromkeys(o for o, _ in self.components)
            },
            "config_file": str(self.config_path),
            "config": self.cfg.model_dump(mode="json"),
        }
        return _json(doc)

    def _latest_poses(self, query_key: str) -> list[tuple[str, bytes]]:
        ke = zenoh.KeyExpr(query_key)
        out = []
        for (o, c), cs in self.components.items():
            k = self.keys.pose(o, c)
            if cs.last_payload and ke.intersects(k):
                out.append((k, cs.last_payload))
        return out

    def _pose_at(self, query_key: str, parameters: dict[str, str]) -> list[Reply]:
        return self.pose_at.answer(zenoh.KeyExpr(query_key).intersects, parameters)

    # ------------------------------------------------------------ run

    async def run(self, stop: asyncio.Event, *, reload_on_hup: bool = False) -> int:
        """Run until `stop`; the exit status. `reload_on_hup`: SIGHUP reloads the
        configuration (`hybridd run`; the demo, in a terminal, keeps SIGHUP's default)."""
        # SIGUSR1 dumps the flight recorder from here on (its default action would kill us)
        loop = asyncio.get_running_loop()
        self._stop = stop
        handled = [signal.SIGUSR1, *([signal.SIGHUP] if reload_on_hup else [])]
        loop.add_signal_handler(signal.SIGUSR1, self.dump_flight_recorder)
        if reload_on_hup:
            loop.add_signal_handler(signal.SIGHUP, self.reload)
        try:
            return await self._run(stop)
        finally:
            for sig in handled:
                with contextlib.suppress(RuntimeError, ValueError):  # the loop may be closing
                    loop.remove_signal_handler(sig)
                signal.signal(sig, signal.SIG_IGN)  # not the default: terminate

    def reload(self) -> None:
        """SIGHUP: the configuration file read again; its accuracy limits and distortion
        zones taken if nothing else changed (`hybridd.daemon.reload`), else nothing."""
        if self._stop is not None and self._stop.is_set():
            log.warning("reload ignored: the daemon is stopping")
            return
        if self._applying is not None:
            log.warning("reload: the previous one is still changing the objects; the file "
                        "is read again once it is done")  # fmt: skip
            self._reload_again = True
            return
        self.notifier.notify(RELOADING=1, MONOTONIC_USEC=time.monotonic_ns() // 1000)
        r = self.reloads
        r.count += 1
        r.problems = []
        try:
            r.last = self._reload()
        except Exception as exc:  # a bug, or the recording's disk full: said, nothing taken
            log.exception("reload failed, running on as before")
            r.last, r.problems = "failed", [repr(exc)]
        finally:
            if self.ready and self._applying is None:
                self.notifier.ready()
            self._kick.set()  # the status says so at once

    def _reload(self) -> str:
        """Try the reload; what came of it: applied, unchanged, refused, restart needed, or
        applying (objects are being added or removed: `_change_objects` says the rest).
        Nothing is taken unless it all is: the recording's `config` event is written
        before the estimators take it."""
        r = self.reloads
        try:
            loaded = load_config(self._reload_from, ports_must_exist=False)
        except ConfigError as exc:
            errors = [p for p in exc.problems if p.severity == "error"]
            for p in exc.problems:
                if p.severity != "error":
                    log.warning("reload: %s", p.line(exc.file))
            r.problems = [p.line(exc.file) for p in errors]
            for line in r.problems:
                log.error("reload refused, running on as before: %s", line)
            return "refused"
        for w in loaded.warnings:
            log.warning("reload: %s", w.line(str(self._reload_from)))
        restart: list[str] = []
        files = self.files
        if loaded.base_dir != self.config_path.parent:
            restart.append(
                f"(the file now lives in {loaded.base_dir}, not {self.config_path.parent})"
            )
        else:
            files = calibration_files(loaded.config, loaded.base_dir)
        change = plan_reload(self.cfg, loaded.config, recalibrated(self.cfg, self.files, files))
        restart += change.restart
        specs = None
        if change.objects_change and not restart:
            specs = plan(loaded.config, loaded.base_dir)
            new = set(change.added) | set(change.remade)
            # none at start: no component keeps poses (pose_at_history_s, read at start,
            # is 0), so only a camera would answer
            if not self._serves_pose_at and any(c.object in new for c in specs.cameras):
                restart.append("(pose_at: no queryable was declared at start)")
        if restart:
            r.problems = [f"needs a restart: {k}" for k in restart]
            log.warning("reload not applied, running on as before: these are read at "
                        "start, restart to take them: %s", named(restart))  # fmt: skip
            return "restart needed"
        if not change.live and not change.objects_change:
            log.info("reload: nothing changed")
            return "unchanged"
        if specs is not None:
            self._applying = asyncio.get_running_loop().create_task(
                self._change_objects(loaded, change, specs, files), name="reload"
            )
            return "applying"
        self._take(loaded, change, files)
        r.applied += 1
        log.warning("reload applied: %s", named(change.changes))
        return "applied"

    def _take(self, loaded: Loaded, change: ReloadPlan, files: dict[str, str],
              specs: Plan | None = None) -> None:  # fmt: skip
        """The commit: the recording's `config` event, then the tracker takes the new
        configuration (objects removed, remade and added: `specs`, then limits and zones)."""
        if self.pipeline.recorder is not None:  # a replay takes it at the same place
            self.pipeline.recorder.config(time.monotonic_ns(), loaded.text, files)
        if specs is not None:
            self.publisher.drain()  # the removed objects' queued poses still go out
            reconfigure(self.tracker, change, specs)
        retune(self.tracker, loaded.config)
        self.cfg = loaded.config
        self.files = files

    async def _change_objects(
        self, loaded: Loaded, change: ReloadPlan, specs: Plan, files: dict[str, str]
    ) -> None:
        """A reload that adds, removes or remakes objects: the new components' keys
        declared, the old objects' ports stopped, the tracker takes it (`_take`), then the
        gone components' keys undeclared and the new ports started; the other objects'
        tracks and ports run on throughout."""
        r = self.reloads
        cfg = loaded.config
        gone = set(change.removed) | set(change.remade)
        new = [*change.remade, *change.added]
        old_ports = {pp.settings.name: pp for pp in self.plan.ports}
        new_ports = {pp.settings.name: pp for pp in specs.ports}
        # a remade object keeps its port running if nothing of the port changed
        restart_ports = [
            n for n, pp in old_ports.items() if pp.object in gone and new_ports.get(n) != pp
        ]
        start_ports = [n for n in new_ports if n in restart_ports or n not in old_ports]
        before = set(self.components)
        wanted = {(o.name, comp) for o in cfg.object for comp in components_of(o)}
        declare = sorted(wanted - before)
        undeclare = sorted(before - wanted)
        try:
            await self.output.declare(declare)  # on failure it leaves nothing declared
            for name in restart_ports:
                await self._stop_port(name)
            try:
                self._take(loaded, change, files, specs)
            except Exception:  # the recording's disk full, or a bug: nothing was taken
                for name in restart_ports:
                    self._start_port(name)  # the old objects' ports again
                with contextlib.suppress(Exception):
                    await self.output.undeclare(declare)
                raise
            # taken: the objects' states, the plan, the ports follow
            self._untrack(sorted(gone), keep=wanted)
            for key in [k for k in self.components if k[0] in change.remade]:
                self.components[key].track_restarted()
            self._track(cfg, specs, new)
            self.pose_at.set_targets(self.pose_at_targets)
            self.plan = specs
            for name in restart_ports:
                del self.ports[name]
            for name in start_ports:
                self._add_port(new_ports[name])
                self._start_port(name)
            r.applied += 1
            r.last = "applied"
            try:
                await self.output.undeclare(undeclare)
            except Exception as exc:  # the change stands; its leftovers are said
                r.problems = [f"the removed components' keys may still be declared: {exc!r}"]
                log.warning("reload: %s", r.problems[0])
            log.warning("reload applied: %s", named(change.changes))
        except Exception as exc:  # Zenoh would not declare, or a bug: said
            log.exception("reload failed, running on as before")
            r.last, r.problems = "failed", [repr(exc)]
        finally:
            self._applying = None
            if self.ready:
                self.notifier.ready()
            self._kick.set()
            if self._reload_again and not (self._stop is not None and self._stop.is_set()):
                self._reload_again = False
                asyncio.get_running_loop().call_soon(self.reload)

    async def _run(self, stop: asyncio.Event) -> int:
        # compiled (or loaded from numba's cache) before any port opens: a cold start would
        # otherwise stall the first records for seconds while the serial buffers overflow;
        # the first compilation takes 20-35 s, which with `ready_timeout_s` could outlast
        # the unit's TimeoutStartSec: systemd is asked for the time it takes
        self.notifier.extend_timeout(KERNELS_TIMEOUT_S + self.cfg.service.ready_timeout_s)
        self.notifier.status("loading the estimator's compiled kernels")
        log.info("estimator kernels ready in %.1f s", warm_up())
        self.notifier.status("opening the Zenoh session")
        try:
            await self.output.open()
        except (TimeoutError, zenoh.ZError) as exc:
            log.error("cannot open the Zenoh session: %s", exc or "timed out")
            await self.output.close(CLOSE_TIMEOUT_S)
            return 1
        try:
            await self.output.serve(
                self._state_bytes,
                self._latest_poses,
                self._pose_at if self._serves_pose_at else None,
            )
            # the start-up heap out of the collector's way: a full collection of it would
            # stall the loop for tens of ms (hybridd.daemon.gc_pauses)
            log.info("start-up heap frozen: %d objects", freeze_startup_heap())
            self.gc_pauses.start()
            self.notifier.status("starting the devices")
            async with asyncio.TaskGroup() as tg:
                self._tg = tg
                for name in self.ports:
                    self._start_port(name)
                tg.create_task(self.publisher.run(), name="publisher")
                tg.create_task(self._status(), name="status")
                tg.create_task(self._ready(), name="ready")
                tg.create_task(self._watchdog(), name="watchdog")
                await stop.wait()
                raise _StopRequestedError
        except* _StopRequestedError:
            pass
        finally:
            if self._applying is not None:  # a reload changing the objects: given up
                self._applying.cancel()
                await asyncio.wait([self._applying])
            if self._dumping:  # a dump being written: let it finish, within systemd's patience
                _, pending = await asyncio.wait(self._dumping, timeout=DUMP_WAIT_S)
                if pending:
                    log.warning("stopping with the flight recorder's dump unfinished")
            self.gc_pauses.stop()
            self.notifier.stopping()
            self.closed_cleanly = await self.output.close(CLOSE_TIMEOUT_S)
        return 0
