"""The configuration file, as pydantic models that mirror it one to one.

One model per TOML table, one field per key, `extra="forbid"` everywhere so
that a misspelt key is an error that names it, never a silently ignored
line. Units are in the key names (`_m`, `_mm`, `_ms`, `_s`, `_deg`) and are
converted to SI only when the configuration is turned into the tracker's
specs (`hybridd.config.specs`). Field descriptions double as the JSON schema
(`hybridd config-schema`); `config/hybridd.example.toml` documents every key
again, with the example values of the emulated shop floor.

Checks that span several keys (unknown laser names, duplicate addresses,
files that must exist) are in `hybridd.config.checks`, where each problem
is reported with its own dotted key.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

# a name that is one Zenoh key chunk: no '/', no wildcards, no leading '@' (verbatim chunks)
Name = Annotated[
    str,
    Field(
        pattern=r"^[A-Za-z0-9_][A-Za-z0-9_.\-]*$",
        max_length=64,
        description="letters, digits, '_', '.', '-' (one Zenoh key chunk)",
    ),
]
KeyPrefix = Annotated[
    str,
    Field(
        pattern=r"^[A-Za-z0-9_][A-Za-z0-9_.\-]*(/[A-Za-z0-9_][A-Za-z0-9_.\-]*)*$",
        max_length=200,
        description="one or more key chunks separated by '/'",
    ),
]
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Quat = Annotated[list[float], Field(min_length=4, max_length=4)]
Baud = Literal[9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600]


class Strict(BaseModel):
    """Unknown keys are errors; values are not coerced from other types; a number is finite
    (TOML has nan and inf, which no key means)."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)


class Transform(Strict):
    """A rigid transform T_a_b: the pose of frame b in frame a."""

    translation_m: Vec3 = Field(description="position of b's origin in a, metres")
    quaternion_wxyz: Quat = Field(
        description="orientation of b in a, unit quaternion w x y z (normalised on load)"
    )


class Site(Strict):
    name: Name = Field(description="the site's name, a key chunk of every key expression")


class Laser(Strict):
    """One LBT-1 laser beacon controller (one beacon pair) on a serial port."""

    name: Name = Field(description="unique name, used in [[object]] lasers and in the status")
    port: str = Field(min_length=1, description="device path (/dev/serial/by-id/...) or URL")
    baud: Baud = Field(default=115200, description="line speed, bit/s (8N1)")
    latency_ms: float = Field(
        default=2.0, ge=0, le=100, description="cycle epoch to the first byte on the wire, ms"
    )
    silence_timeout_s: float = Field(
        default=1.0, gt=0, le=60, description="no record for this long: restart the device"
    )
    T_world_beacon: Transform = Field(description="site survey: beacon A's pose in the world")


class Fixture(Strict):
    """The transponder fixture (the head): PT ids and positions in the fixture frame."""

    component: Name = Field(default="head", description="component name of the fixture's pose")
    pt_ids: list[Annotated[int, Field(ge=1, le=9999)]] = Field(
        description="PT ids as the laser reports them, in the order of pts_m"
    )
    pts_m: list[Vec3] = Field(description="PT positions in the fixture frame, metres (>= 3)")
    accuracy_limit_mm: float = Field(
        default=10.0, gt=0, description="predicted RMS position error above which accuracy_ok=false"
    )
    accuracy_limit_deg: float = Field(
        default=2.0, gt=0, description="predicted RMS rotation error above which accuracy_ok=false"
    )


class Magnetic(Strict):
    """The object's Ascension-style magnetic tracker (one flock, group mode)."""

    port: str = Field(min_length=1, description="device path or URL")
    baud: Baud = Field(default=115200, description="line speed, bit/s (8N1)")
    addresses: list[Annotated[int, Field(ge=1, le=126)]] = Field(
        min_length=1, description="FBB addresses of every receiver, reference included"
    )
    reference_address: int = Field(
        default=1, ge=1, le=126, description="the receiver fixed to the PT fixture (refrx)"
    )
    hemisphere: Literal["front", "aft", "upper", "lower", "left", "right"] = Field(
        default="front", description="the transmitter hemisphere the receivers stay in"
    )
    latency_ms: float = Field(
        default=2.5, ge=0, le=100, description="measurement instant to the end of its slot, ms"
    )
    slot_ms: float = Field(
        default=5.0, gt=0, le=100, description="one receiver's measurement slot, ms"
    )
    silence_timeout_s: float = Field(
        default=1.0, gt=0, le=60, description="no record for this long: restart the device"
    )


class Component(Strict):
    """A tracked component carrying a magnetic receiver (a hand, a tool)."""

    name: Name = Field(description="component name, a key chunk")
    address: int = Field(ge=1, le=126, description="its receiver's FBB address")
    accuracy_limit_mm: float = Field(default=10.0, gt=0, description="see [object.fixture]")
    accuracy_limit_deg: float = Field(default=2.0, gt=0, description="see [object.fixture]")


class Camera(Strict):
    """A camera rigidly mounted on the fixture: published as one more component of the object."""

    name: Name = Field(description="component name of the camera's pose, a key chunk")
    calibration: str = Field(
        min_length=1,
        description="camera calibration TOML (hybridd calibrate-camera) holding "
        "T_fixture_camera (relative to this file)",
    )
    accuracy_limit_mm: float = Field(default=10.0, gt=0, description="see [object.fixture]")
    accuracy_limit_deg: float = Field(default=2.0, gt=0, description="see [object.fixture]")
    history_s: float = Field(
        default=10.0,
        gt=0,
        le=600,
        description="fixture poses kept to answer pose_at queries (the camera's pose at an "
        "image's time stamp), s",
    )
    max_gap_ms: float = Field(
        default=50.0,
        gt=0,
        le=10_000,
        description="a pose_at instant between two fixture poses further apart than this "
        "(the tracker lost the fixture) gets an error, ms",
    )


class Object(Strict):
    """One tracked object (a worker): fixture, magnetic tracker, components, cameras."""

    name: Name = Field(description="unique object name, a key chunk")
    lasers: list[Name] | None = Field(
        default=None, description="names of the lasers that can see it (default: all)"
    )
    calibration: str | None = Field(
        default=None,
        description="calibration TOML holding X = T_fixture_refrx (relative to this file)",
    )
    X_fixture_refrx: Transform | None = Field(
        default=None, description="X inline instead of a calibration file (tests, bring-up)"
    )
    fixture: Fixture = Field(description="[object.fixture]: the laser-tracked fixture")
    magnetic: Magnetic = Field(description="[object.magnetic]: the object's magnetic tracker")
    component: list[Component] = Field(default_factory=list, description="[[object.component]]")
    camera: list[Camera] = Field(
        default_factory=list, description="[[object.camera]]: cameras mounted on the fixture"
    )


class MagneticNoise(Strict):
    """Magnetic reading noise versus range from the transmitter (see fusion.noise)."""

    pos_sigma_mm: float = Field(default=0.5, gt=0, description="per axis at ref_range_m")
    rot_sigma_deg: float = Field(default=0.1, gt=0, description="per axis at ref_range_m")
    ref_range_m: float = Field(default=0.5, gt=0, description="the range the sigmas are at, m")
    pos_exponent: float = Field(
        default=4.0, ge=0, le=8, description="position noise grows with (range/ref)^this"
    )
    rot_exponent: float = Field(
        default=3.0, ge=0, le=8, description="orientation noise grows with (range/ref)^this"
    )
    pos_floor_mm: float = Field(
        default=0.2, ge=0, description="position noise no range goes below (distortion, LSB)"
    )
    rot_floor_deg: float = Field(default=0.03, ge=0, description="the same for orientation")


class DistortionZone(Strict):
    """A place where metal near a machine bends the magnetic field (see fusion.distortion)."""

    centre_m: Vec3 = Field(description="its centre, world frame, metres")
    sigma_m: float = Field(
        gt=0,
        description="its falloff: at distance d the bias is exp(-d^2 / (2 sigma^2)) of its peak",
    )
    pos_mm: float = Field(ge=0, description="a reading's position bias at the centre, mm")
    rot_deg: float = Field(ge=0, le=90, description="a reading's orientation bias at the centre")


class Estimator(Strict):
    mode: Literal["hybrid", "paper", "hold"] = Field(
        default="hybrid",
        description="the fusion: 'hybrid' (hybridd's estimator), 'paper' (the seed paper's "
        "scheme, for comparison), 'hold' (hold the last laser pose through an outage)",
    )
    laser_sigma_mm: float = Field(default=0.2, gt=0, description="laser noise per axis per PT")
    laser_fresh_ms: float = Field(
        default=50.0, gt=0, description="the laser counts as seeing an object this long after a fix"
    )
    max_bridge_s: float = Field(
        default=30.0, gt=0, description="an outage longer than this makes poses 'magnetic-only'"
    )
    magnetic: MagneticNoise = Field(
        default_factory=MagneticNoise, description="[estimator.magnetic]: reading noise vs range"
    )
    distortion_zone: list[DistortionZone] = Field(
        default_factory=list,
        description="[[estimator.distortion_zone]]: where a survey found the field bent; "
        "components' published covariances grow there",
    )


class Tls(Strict):
    """Zenoh TLS (tls/... endpoints); paths to PEM files."""

    root_ca_certificate: str | None = Field(default=None, description="CA certificate, PEM")
    listen_certificate: str | None = Field(
        default=None, description="this peer's certificate for listen endpoints, PEM"
    )
    listen_private_key: str | None = Field(default=None, description="its private key, PEM")
    connect_certificate: str | None = Field(
        default=None, description="this peer's certificate for connect endpoints, PEM"
    )
    connect_private_key: str | None = Field(default=None, description="its private key, PEM")
    enable_mtls: bool = Field(default=False, description="require the other side's certificate")


class Zenoh(Strict):
    mode: Literal["peer", "client", "router"] = Field(
        default="peer", description="embedded peer (no router needed), client of a router, router"
    )
    listen: list[str] = Field(default_factory=list, description="endpoints, e.g. tcp/0.0.0.0:7447")
    connect: list[str] = Field(default_factory=list, description="endpoints to connect to")
    scouting: bool = Field(default=True, description="multicast and gossip scouting")
    key_prefix: KeyPrefix = Field(default="hybridd", description="first chunk(s) of every key")
    config_file: str | None = Field(
        default=None, description="a Zenoh JSON5 config applied first (the keys here override it)"
    )
    tx_queue_size: int | None = Field(
        default=None,
        ge=1,
        le=16,  # Zenoh's maximum: a larger value panics in its transport
        description="batches in Zenoh's transmission queue of the poses' priority (data) per "
        "link; unset: Zenoh's (2) or config_file's. 16 keeps express puts from waiting and "
        "dropping in bursts, but costs the batching of non-express puts",
    )
    tls: Tls = Field(default_factory=Tls, description="[zenoh.tls]: for tls/... endpoints")


class Ros2(Strict):
    """[output.ros2]: every pose also as a geometry_msgs/msg/PoseStamped for ROS 2."""

    enabled: bool = Field(default=False, description="publish the PoseStamped copies")
    style: Literal["rmw_zenoh", "bridge"] = Field(
        default="rmw_zenoh",
        description="rmw_zenoh: key and attachment for ROS 2 nodes on rmw_zenoh; "
        "bridge: plain CDR on the topic name, for zenoh-bridge-ros2dds",
    )
    domain_id: int = Field(
        default=0, ge=0, le=232, description="ROS_DOMAIN_ID (rmw_zenoh style only)"
    )
    topic_prefix: str = Field(
        default="hybridd",
        pattern=r"^[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$",
        max_length=200,
        description="topics are /<topic_prefix>/<object>/<component>/pose; "
        "ROS 2 name tokens separated by '/'",
    )
    frame_id: str = Field(
        default="world", min_length=1, max_length=256, description="header.frame_id"
    )
    node_name: str = Field(
        default="hybridd",
        pattern=r"^[A-Za-z_][A-Za-z0-9_]*$",
        max_length=64,
        description="the ROS 2 node the topics belong to in the graph (rmw_zenoh style)",
    )
    tf: bool = Field(
        default=False,
        description="also every pose on /tf (tf2_msgs/msg/TFMessage), frame_id -> "
        "<object>/<component>",
    )


class Output(Strict):
    encoding: Literal["json", "binary"] = Field(default="json", description="pose payloads")
    status_hz: float = Field(default=1.0, gt=0, le=50, description="status publications per s")
    queue_size: int = Field(
        default=4096,
        ge=16,
        le=1_000_000,
        description="poses waiting for the publisher; oldest drop",
    )
    express: bool = Field(default=True, description="send each pose at once, not batched")
    pose_at_history_s: float = Field(
        default=2.0,
        ge=0,
        le=600,
        description="every component's poses kept this long to answer its pose_at queries "
        "(its pose at a sensor's time stamp), s; 0: only cameras answer pose_at",
    )
    pose_at_max_gap_ms: float = Field(
        default=100.0,
        gt=0,
        le=10_000,
        description="a component's pose_at instant between two of its poses further apart "
        "than this (the tracker lost it) gets an error, ms",
    )
    ros2: Ros2 = Field(default_factory=Ros2, description="[output.ros2]")


class Service(Strict):
    ready_timeout_s: float = Field(
        default=20.0,
        gt=0,
        le=3600,
        description="READY=1 at the latest this long after the ports were opened, with "
        "whatever streams by then (the rest named in STATUS= and the log, and retried); "
        "the daemon asks systemd for this much more than the unit's TimeoutStartSec "
        "(EXTEND_TIMEOUT_USEC)",
    )
    flight_recorder_s: float = Field(
        default=30.0,
        ge=0,
        le=600,
        description="the last this many seconds of records, wire bytes and poses kept in "
        "memory and written as a capture on SIGUSR1; 0: off",
    )
    dump_dir: str = Field(
        default="",
        description="where SIGUSR1 writes the flight recorder's capture; empty: systemd's "
        "StateDirectory ($STATE_DIRECTORY), else the daemon's working directory",
    )
    dump_keep: int = Field(
        default=20,
        ge=1,
        le=10_000,
        description="flight recorder captures kept in dump_dir; older ones are removed",
    )


class HybriddConfig(Strict):
    """The whole file."""

    site: Site = Field(description="[site]")
    laser: list[Laser] = Field(min_length=1, description="[[laser]]: one per controller")
    object: list[Object] = Field(min_length=1, description="[[object]]: one per tracked object")
    estimator: Estimator = Field(default_factory=Estimator, description="[estimator]")
    zenoh: Zenoh = Field(default_factory=Zenoh, description="[zenoh]")
    output: Output = Field(default_factory=Output, description="[output]")
    service: Service = Field(default_factory=Service, description="[service]")
