"""From the configuration file to what the daemon builds: tracker specs, drivers, ports.

This is the one edge where the file's units (mm, ms, degrees) become SI
(m, ns, rad), and where names become the port ids the tracker dispatches
on: a laser's port id is its name, an object's magnetic tracker's is
`<object>/magnetic` ('/' cannot occur in a name, so the two never clash).
A camera becomes a rigid mount on its object's fixture (the tracker derives
its poses) and a `CameraSpec` (the daemon keeps the fixture's recent poses
for its `pose_at` queries).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np

from hybridd.config.calibration import load_calibration
from hybridd.config.camera import load_camera_mount
from hybridd.config.checks import resolve
from hybridd.config.model import DistortionZone, HybriddConfig, Object, Transform
from hybridd.drivers import DriverOptions, record_bytes
from hybridd.fusion import distortion
from hybridd.fusion.estimator import AccuracyLimit, EstimatorConfig
from hybridd.fusion.noise import MagneticNoiseModel
from hybridd.fusion.rigid_mount import RigidMount
from hybridd.fusion.tracker import LaserSpec, ObjectSpec
from hybridd.geometry.fixture import FixtureGeometry
from hybridd.geometry.se3 import T_from_pose, pose_from_T
from hybridd.protocols.serial_line import byte_ns
from hybridd.transport.serial_port import PortSettings


@dataclass(frozen=True, slots=True)
class PortPlan:
    """One serial port to open: what is on it and who it serves."""

    role: Literal["laser", "magnetic"]
    object: str | None  # the object a magnetic tracker belongs to
    settings: PortSettings
    driver: DriverOptions


@dataclass(frozen=True, slots=True)
class CameraSpec:
    """One camera: its mount on the fixture and how far back `pose_at` reaches."""

    object: str
    mount: RigidMount  # name: the camera's component; parent: the fixture's component
    history_ns: int
    max_gap_ns: int

    @property
    def name(self) -> str:
        return self.mount.name


@dataclass(frozen=True, slots=True)
class Plan:
    lasers: list[LaserSpec]
    objects: list[ObjectSpec]
    ports: list[PortPlan]
    cameras: list[CameraSpec] = field(default_factory=list)


def magnetic_port_id(object_name: str) -> str:
    return f"{object_name}/magnetic"


def transform_table(T: np.ndarray, digits: int | None = None) -> dict[str, list[float]]:
    """A 4x4 transform as the configuration's table (`translation_m`, `quaternion_wxyz`), the
    inverse of `transform`; `digits`: the translation rounded to that many decimals (m),
    the quaternion to two more."""
    pos, q = pose_from_T(T)
    if digits is None:
        return {"translation_m": [float(x) for x in pos], "quaternion_wxyz": [float(x) for x in q]}
    return {
        "translation_m": [round(float(x), digits) for x in pos],
        "quaternion_wxyz": [round(float(x), digits + 2) for x in q],
    }


def transform(t: Transform) -> np.ndarray:
    q = np.asarray(t.quaternion_wxyz, float)
    return T_from_pose(t.translation_m, q / np.linalg.norm(q))


def X_of(obj: Object, base_dir: Path) -> np.ndarray:
    if obj.X_fixture_refrx is not None:
        return transform(obj.X_fixture_refrx)
    assert obj.calibration is not None
    return load_calibration(resolve(base_dir, obj.calibration)).X_fixture_refrx


def cameras_of(obj: Object, base_dir: Path) -> list[CameraSpec]:
    """The object's cameras, their calibration files read (CameraFileError if unusable)."""
    out = []
    for cam in obj.camera:
        m = load_camera_mount(resolve(base_dir, cam.calibration))
        mount = RigidMount(
            name=cam.name,
            parent=obj.fixture.component,
            T_parent_child=m.T_fixture_camera,
            cov_mount=m.cov,
            limit=AccuracyLimit(cam.accuracy_limit_mm / 1e3, math.radians(cam.accuracy_limit_deg)),
        )
        out.append(
            CameraSpec(obj.name, mount, round(cam.history_s * 1e9), round(cam.max_gap_ms * 1e6))
        )
    return out


def accuracy_limits(obj: Object) -> dict[str, AccuracyLimit]:
    """Each of an object's components' accuracy limit, in the estimator's units."""
    fx = obj.fixture
    limits = {
        fx.component: AccuracyLimit(fx.accuracy_limit_mm / 1e3, math.radians(fx.accuracy_limit_deg))
    }
    for c in obj.component:
        limits[c.name] = AccuracyLimit(
            c.accuracy_limit_mm / 1e3, math.radians(c.accuracy_limit_deg)
        )
    return limits


def distortion_zones(cfg: HybriddConfig) -> tuple[distortion.DistortionZone, ...]:
    """The site's surveyed distortion zones, in the estimator's units."""
    return tuple(distortion_zone(z) for z in cfg.estimator.distortion_zone)


def estimator_config(cfg: HybriddConfig, obj: Object, base_dir: Path) -> EstimatorConfig:
    est = cfg.estimator
    m = est.magnetic
    fx = obj.fixture
    base = EstimatorConfig(
        X_fixture_refrx=X_of(obj, base_dir),
        fixture=FixtureGeometry(np.asarray(fx.pts_m, float), tuple(fx.pt_ids)),
    )
    return replace(
        base,
        reference_address=obj.magnetic.reference_address,
        components={c.address: c.name for c in obj.component},
        head_name=fx.component,
        laser_sigma_m=est.laser_sigma_mm / 1e3,
        magnetic=MagneticNoiseModel(
            pos_sigma_m=m.pos_sigma_mm / 1e3,
            rot_sigma_rad=math.radians(m.rot_sigma_deg),
            ref_range_m=m.ref_range_m,
            pos_exponent=m.pos_exponent,
            rot_exponent=m.rot_exponent,
            pos_floor_m=m.pos_floor_mm / 1e3,
            rot_floor_rad=math.radians(m.rot_floor_deg),
        ),
        limits=accuracy_limits(obj),
        laser_fresh_ns=round(est.laser_fresh_ms * 1e6),
        max_bridge_s=est.max_bridge_s,
        distortion_zones=distortion_zones(cfg),
    )


def distortion_zone(z: DistortionZone) -> distortion.DistortionZone:
    """A configured zone in the estimator's units."""
    c = z.centre_m
    return distortion.DistortionZone(
        (c[0], c[1], c[2]), z.sigma_m, z.pos_mm / 1e3, math.radians(z.rot_deg)
    )


def plan(cfg: HybriddConfig, base_dir: Path) -> Plan:
    """Tracker specs and ports of a checked configuration."""
    lasers = [
        LaserSpec(
            port=laser.name,
            T_world_beacon=transform(laser.T_world_beacon),
            latency_ns=round(laser.latency_ms * 1e6),
            byte_ns=byte_ns(laser.baud),
        )
        for laser in cfg.laser
    ]
    ports = [
        PortPlan(
            "laser",
            None,
            PortSettings(laser.name, laser.port, laser.baud, laser.silence_timeout_s),
            DriverOptions("lbt1", baudrate=laser.baud),
        )
        for laser in cfg.laser
    ]
    objects = []
    cameras: list[CameraSpec] = []
    for obj in cfg.object:
        mag = obj.magnetic
        pid = magnetic_port_id(obj.name)
        obj_cameras = cameras_of(obj, base_dir)
        cameras += obj_cameras
        driver = DriverOptions(
            "ascension",
            baudrate=mag.baud,
            addresses=tuple(mag.addresses),
            hemisphere=mag.hemisphere,
        )
        objects.append(
            ObjectSpec(
                name=obj.name,
                magnetic_port=pid,
                addresses=tuple(mag.addresses),
                estimator=estimator_config(cfg, obj, base_dir),
                pt_ids=tuple(obj.fixture.pt_ids),
                lasers=tuple(obj.lasers or ()),
                slot_ns=round(mag.slot_ms * 1e6),
                latency_ns=round(mag.latency_ms * 1e6),
                byte_ns=byte_ns(mag.baud),
                record_bytes=record_bytes(driver),
                mounts=tuple(c.mount for c in obj_cameras),
            )
        )
        ports.append(
            PortPlan(
                "magnetic",
                obj.name,
                PortSettings(pid, mag.port, mag.baud, mag.silence_timeout_s),
                driver,
            )
        )
    return Plan(lasers, objects, ports, cameras)
