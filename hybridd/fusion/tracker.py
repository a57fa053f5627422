"""Every tracked object of a site: decoded records in, component poses out.

The one place where ports meet objects: a laser controller's cycles go to
every object whose PTs it serves (each controller with its own
`T_world_beacon`, so several beacon pairs can cover a long floor), a
magnetic tracker's readings to the one object that carries it. The daemon
feeds it live; replays and benchmarks feed it captures; both get the same
poses, because nothing here reads a clock. An object's rigid mounts (a
camera on the fixture, `ObjectSpec.mounts`) follow each pose of their
parent component with their own (`hybridd.fusion.rigid_mount`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from hybridd.fusion.distortion import DistortionZone
from hybridd.fusion.estimator import AccuracyLimit, EstimatorConfig, ObjectEstimator
from hybridd.fusion.feeds import LaserFeed, MagneticFeed
from hybridd.fusion.observations import Observation, PoseEstimate
from hybridd.fusion.rigid_mount import RigidMount
from hybridd.records import LaserCycle, MagneticRecord
from hybridd.timebase import LaserClock, SlotClock


@dataclass(frozen=True, slots=True)
class LaserSpec:
    """One laser controller (a beacon pair) and the site survey of its beacon A."""

    port: str
    T_world_beacon: np.ndarray
    latency_ns: int = 2_000_000
    byte_ns: int = 86806


@dataclass(frozen=True, slots=True)
class ObjectSpec:
    """One tracked object: its laser(s), its magnetic tracker, its estimator."""

    name: str
    magnetic_port: str
    addresses: tuple[int, ...]  # every receiver, reference included, in the tracker's order
    estimator: EstimatorConfig
    pt_ids: tuple[int, ...]
    lasers: tuple[str, ...] = ()  # laser ports that can see it (empty: all)
    slot_ns: int = 5_000_000
    latency_ns: int = 2_500_000
    byte_ns: int = 86806
    record_bytes: int = 15
    mounts: tuple[RigidMount, ...] = ()  # components rigidly fixed to another (cameras)


class Estimator(Protocol):
    """What the Tracker needs of an object's estimator (`ObjectEstimator`, a baseline of
    `hybridd.fusion.modes`, the smoother's `ObservationLog`)."""

    name: str
    config: EstimatorConfig

    def observe(self, obs: Observation) -> list[PoseEstimate]: ...


EstimatorFactory = Callable[[str, EstimatorConfig], Estimator]


class ObservationRecorder:
    """An estimator's stand-in that keeps its object's observations and gives no pose: the
    tracker's feeds still map the clocks and frames as live (`hybridd survey`)."""

    def __init__(self, name: str, config: EstimatorConfig) -> None:
        self.name, self.config = name, config
        self.observations: list[Observation] = []

    def observe(self, obs: Observation) -> list[PoseEstimate]:
        self.observations.append(obs)
        return []


class RecordSink(Protocol):
    """What takes a session's records: a `Tracker`, or the offline `SessionSmoother`."""

    def on_record(
        self, port: str, record: object, maybe_lost: bool = False
    ) -> list[PoseEstimate]: ...

    def reset_port(self, port: str) -> None: ...


@dataclass(slots=True)
class TrackerStats:
    records: int = 0
    unknown_port: int = 0
    bad_readings: int = 0  # magnetic readings whose quaternion is no rotation's (skipped)
    poses: int = 0
    per_object: dict[str, int] = field(default_factory=dict)


class Tracker:
    """Dispatch records to objects; collect their poses."""

    def __init__(
        self,
        lasers: Sequence[LaserSpec],
        objects: Sequence[ObjectSpec],
        estimator_factory: EstimatorFactory = ObjectEstimator,
    ) -> None:
        self.estimator_factory = estimator_factory
        self.estimators: dict[str, Estimator] = {}
        self.laser_feeds: dict[str, LaserFeed] = {}
        for spec in lasers:
            clock = LaserClock(spec.latency_ns, spec.byte_ns)
            self.laser_feeds[spec.port] = LaserFeed(spec.T_world_beacon, clock, {}, spec.port)
        # port -> (object, its feed, its estimator): one look-up per reading
        self.magnetic_feeds: dict[str, tuple[str, MagneticFeed, Estimator]] = {}
        self.stats = TrackerStats()
        self.mounts: dict[tuple[str, str], tuple[RigidMount, ...]] = {}
        for o in objects:
            self.add_object(o)

    def add_object(self, o: ObjectSpec) -> None:
        """Track `o` from the next record on, with a new estimator (at start, and when a
        reloaded configuration adds it): its lasers' cycles and its magnetic port's
        readings reach it; the other objects' tracks carry on."""
        if o.name in self.estimators:
            raise ValueError(f"object {o.name!r} is already tracked")
        self.estimators[o.name] = estimator = self.estimator_factory(o.name, o.estimator)
        for port, feed in self.laser_feeds.items():
            if not o.lasers or port in o.lasers:
                feed.objects[o.name] = frozenset(o.pt_ids)
        clock = SlotClock(o.addresses, o.slot_ns, o.latency_ns, o.byte_ns, o.record_bytes)
        self.magnetic_feeds[o.magnetic_port] = (o.name, MagneticFeed(clock, o.addresses), estimator)
        self.stats.per_object[o.name] = 0
        for m in o.mounts:
            self.mounts[(o.name, m.parent)] = (*self.mounts.get((o.name, m.parent), ()), m)

    def remove_object(self, name: str) -> None:
        """Track object `name` no more (a reloaded configuration removed it): its records
        are records of a port the tracker does not have from now on."""
        del self.estimators[name]
        for feed in self.laser_feeds.values():
            feed.objects.pop(name, None)
        for port in [p for p, (obj, _, _) in self.magnetic_feeds.items() if obj == name]:
            del self.magnetic_feeds[port]
        self.stats.per_object.pop(name, None)
        for key in [k for k in self.mounts if k[0] == name]:
            del self.mounts[key]

    def on_record(self, port: str, record: object, maybe_lost: bool = False) -> list[PoseEstimate]:
        """One decoded record from `port`; the poses it produced."""
        stats = self.stats
        stats.records += 1
        out: list[PoseEstimate]
        if isinstance(record, MagneticRecord):  # first: several readings come per laser cycle
            entry = self.magnetic_feeds.get(port)
            if entry is None:
                stats.unknown_port += 1
                return []
            name, mfeed, estimator = entry
            obs = mfeed.observation(record, maybe_lost)
            if obs is None:
                stats.bad_readings += 1
                return []
            out = estimator.observe(obs)  # a new list
            if not out:
                return out
            if self.mounts:
                out = self.with_mounts(out)
            n = len(out)
            stats.poses += n
            stats.per_object[name] += n  # all of them poses of this object
            return out
        if isinstance(record, LaserCycle):  # one cycle can give poses of several objects
            feed = self.laser_feeds.get(port)
            if feed is None:
                stats.unknown_port += 1
                return []
            out = []
            for name, obs in feed.observations(record).items():
                out.extend(self.estimators[name].observe(obs))
        else:
            return []
        if not out:
            return out
        if self.mounts:
            out = self.with_mounts(out)
        stats.poses += len(out)
        for p in out:
            stats.per_object[p.object] += 1
        return out

    def with_mounts(self, poses: list[PoseEstimate]) -> list[PoseEstimate]:
        """Each pose followed by the poses of the components mounted on it."""
        out: list[PoseEstimate] = []
        for p in poses:
            out.append(p)
            for m in self.mounts.get((p.object, p.component), ()):
                out.append(m.apply(p))
        return out

    def retune(
        self, name: str, limits: dict[str, AccuracyLimit], zones: tuple[DistortionZone, ...]
    ) -> None:
        """Object `name`'s accuracy limits and the distortion zones, from the next
        observation on (a reloaded configuration); its estimator's track carries on."""
        est = self.estimators[name]
        retune = getattr(est, "retune", None)
        if retune is not None:
            retune(limits, zones)
        else:  # the baselines read their configuration as they go
            est.config = replace(est.config, limits=dict(limits), distortion_zones=tuple(zones))

    def set_estimator(self, name: str, estimator: Estimator) -> None:
        """Put `estimator` in place of object `name`'s (an instrumented one, in a benchmark)
        everywhere records reach it."""
        self.estimators[name] = estimator
        for port, (obj, feed, _) in self.magnetic_feeds.items():
            if obj == name:
                self.magnetic_feeds[port] = (obj, feed, estimator)

    def reset_port(self, port: str) -> None:
        """The device on `port` was restarted: its clock mapping starts again."""
        if port in self.laser_feeds:
            self.laser_feeds[port].clock.reset()
        if port in self.magnetic_feeds:
            self.magnetic_feeds[port][1].clock.reset()
