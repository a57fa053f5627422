"""Checks that span keys or look outside the file: names, addresses, files, ports.

pydantic checks each key on its own (type, range, unknown keys); what needs
several keys at once or the file system is here, each problem with the
dotted key a user has to edit.

Ports that do not exist: an error for `hybridd check-config` (the usual
cause is a typo in a by-id path), but only a warning for `hybridd run`,
which waits for the device with back-off (a USB adapter unplugged at boot
is plugged in later; the status reports the port as disconnected until
then). `ports_must_exist` selects which.
"""

from __future__ import annotations

import math
import os
import re
import stat
from collections import Counter
from pathlib import Path

import numpy as np
import zenoh

from hybridd.config.calibration import CalibrationFileError, load_calibration
from hybridd.config.camera import CameraFileError, load_camera_mount
from hybridd.config.model import HybriddConfig, Transform
from hybridd.config.problems import Problem
from hybridd.drivers import DriverOptions, record_bytes
from hybridd.output.ros2 import name_token_problem
from hybridd.protocols.lbt1 import budget

# the link protocols of Zenoh 1.x (`PROTO/ADDRESS`); another fails only when the session opens
ZENOH_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "serial", "unixsock-stream", "unixpipe",
                   "vsock")  # fmt: skip
# a magnetic record's bytes in the format the daemon sets up
MAGNETIC_RECORD_BYTES = record_bytes(DriverOptions("ascension"))


def resolve(base_dir: Path, path: str) -> Path:
    """A path from the file, relative to the file's own folder."""
    p = Path(path).expanduser()
    return p if p.is_absolute() else base_dir / p


def is_device_path(port: str) -> bool:
    """A file-system path (not a pyserial URL such as socket://host:port)."""
    return "://" not in port


def _quaternion(key: str, t: Transform) -> list[Problem]:
    n = math.sqrt(sum(x * x for x in t.quaternion_wxyz))
    if abs(n - 1.0) > 1e-3:
        return [Problem(f"{key}.quaternion_wxyz", f"norm is {n:.6g}, not 1")]
    return []


def _duplicates(values: list) -> list:
    return [v for v, n in Counter(values).items() if n > 1]


def _duplicate_names(table: str, names: list[str]) -> list[Problem]:
    """Each repeated name, at the key of the entry that repeats it."""
    first: dict[str, int] = {}
    out = []
    for i, name in enumerate(names):
        j = first.setdefault(name, i)
        if j != i:
            out.append(Problem(f"{table}[{i}].name", f"{name!r} is also {table}[{j}]'s name"))
    return out


def _not_a_tty(port: str) -> str | None:
    """What a port path that exists is when it is not a character device, else None."""
    try:
        mode = os.stat(port).st_mode  # through symlinks, as /dev/serial/by-id's are
    except OSError:
        return None  # missing: said elsewhere
    if stat.S_ISCHR(mode):
        return None
    return "a folder" if stat.S_ISDIR(mode) else "a file" if stat.S_ISREG(mode) else "no tty"


def check(cfg: HybriddConfig, base_dir: Path, *, ports_must_exist: bool = True) -> list[Problem]:
    """Every cross-key and file-system problem of a configuration that parsed."""
    out: list[Problem] = []
    laser_names = [laser.name for laser in cfg.laser]
    out += _duplicate_names("laser", laser_names)
    ports: list[tuple[str, str]] = []  # (key, port)
    for i, laser in enumerate(cfg.laser):
        out += _quaternion(f"laser[{i}].T_world_beacon", laser.T_world_beacon)
        ports.append((f"laser[{i}].port", laser.port))
    out += _duplicate_names("object", [o.name for o in cfg.object])
    pt_owner: dict[tuple[str, int], str] = {}
    for i, obj in enumerate(cfg.object):
        key = f"object[{i}]"
        out += _object(cfg, key, obj, base_dir, laser_names)
        ports.append((f"{key}.magnetic.port", obj.magnetic.port))
        for laser in obj.lasers if obj.lasers is not None else laser_names:
            for pt in obj.fixture.pt_ids:
                other = pt_owner.setdefault((laser, pt), obj.name)
                if other != obj.name:
                    out.append(
                        Problem(
                            f"{key}.fixture.pt_ids",
                            f"PT {pt} on laser {laser!r} also belongs to object {other!r}",
                        )
                    )
    for i, laser in enumerate(cfg.laser):
        pts = sorted(pt for (name, pt) in pt_owner if name == laser.name)
        out += _laser_budget(f"laser[{i}]", laser.baud, pts)
    seen: dict[str, str] = {}
    for key, port in ports:
        if port in seen:
            out.append(Problem(key, f"port {port} is also used by {seen[port]}"))
        seen.setdefault(port, key)
        kind = _not_a_tty(port) if is_device_path(port) else None
        if kind:
            out.append(
                Problem(
                    key,
                    f"port {port} is {kind}, not a serial device (a tty such as "
                    "/dev/ttyUSB0 or /dev/serial/by-id/..., or a pyserial URL)",
                )
            )
        elif is_device_path(port) and not Path(port).exists():
            if ports_must_exist:
                out.append(
                    Problem(
                        key,
                        f"port {port} does not exist (a typo in the path? not plugged in: "
                        "--allow-missing-ports)",
                    )
                )
            else:
                out.append(
                    Problem(
                        key, f"port {port} does not exist yet; the daemon waits for it", "warning"
                    )
                )
    out += _zenoh(cfg, base_dir)
    out += _ros2(cfg)
    return out


def _laser_budget(key: str, baud: int, pt_ids: list[int]) -> list[Problem]:
    """Can the controller carry every PT of the objects it serves (`lbt1.budget`)?"""
    n = len(pt_ids)
    if n > budget.MAX_GROUPS:
        why = (
            f"an LBT-1 sentence holds at most {budget.MAX_GROUPS}: "
            "serve some objects from another laser (object.lasers)"
        )
        return [Problem(key, f"{n} PTs on this controller; {why}")]
    out: list[Problem] = []
    if n > budget.ALWAYS_FITS:
        out.append(
            Problem(
                key,
                f"{n} PTs on this controller: far from beacon A their sentence can pass the "
                f"LBT-1's {budget.MAX_SENTENCE_BYTES} bytes ({budget.ALWAYS_FITS} always fit)",
                "warning",
            )
        )
    if n and not budget.fits_period(pt_ids, baud):
        size = budget.sentence_bytes_max(pt_ids)
        faster = next((b for b in budget.CONTROLLER_BAUDS if budget.fits_period(pt_ids, b)), None)
        out.append(
            Problem(
                f"{key}.baud",
                f"{n} PTs make sentences of up to {size} bytes, "
                f"{budget.wire_ms(size, baud):.1f} ms at {baud} baud, longer than the "
                f"{budget.PERIOD_US / 1000:g} ms period: the controller drops cycles "
                f"(LBERR 3) when the PTs are far out"
                + (f"; {faster} baud carries them" if faster else ""),
                "warning",
            )
        )
    return out


def _ros2(cfg: HybriddConfig) -> list[Problem]:
    """With the ROS 2 output on, object and component names are chunks of topic names."""
    r = cfg.output.ros2
    out: list[Problem] = []
    if not r.enabled:
        if r.tf:
            out.append(Problem("output.ros2.tf", "has no effect: enabled is false", "warning"))
        return out
    if r.tf and r.frame_id.startswith("/"):
        out.append(Problem("output.ros2.frame_id", "tf2 frame ids do not start with '/'"))
    for key in ("topic_prefix", "node_name"):
        if "__" in getattr(r, key):
            out.append(Problem(f"output.ros2.{key}", "a ROS 2 name may not contain '__'"))
    for i, obj in enumerate(cfg.object):
        names = [("name", obj.name), ("fixture.component", obj.fixture.component)]
        names += [(f"component[{j}].name", c.name) for j, c in enumerate(obj.component)]
        names += [(f"camera[{j}].name", c.name) for j, c in enumerate(obj.camera)]
        for sub, name in names:
            why = name_token_problem(name)
            if why:
                out.append(Problem(f"object[{i}].{sub}", f"{name!r}: {why} (output.ros2)"))
    return out


def _object(
    cfg: HybriddConfig, key: str, obj, base_dir: Path, laser_names: list[str]
) -> list[Problem]:
    out: list[Problem] = []
    if obj.lasers is not None:
        if not obj.lasers:
            out.append(Problem(f"{key}.lasers", "empty: leave the key out to mean all lasers"))
        for j, name in enumerate(obj.lasers):
            if name not in laser_names:
                out.append(
                    Problem(
                        f"{key}.lasers[{j}]",
                        f"unknown laser {name!r} (known: {', '.join(laser_names)})",
                    )
                )
    if (obj.calibration is None) == (obj.X_fixture_refrx is None):
        out.append(
            Problem(key, "give exactly one of calibration (a file) and X_fixture_refrx (inline)")
        )
    elif obj.calibration is not None:
        path = resolve(base_dir, obj.calibration)
        if not path.exists():
            out.append(Problem(f"{key}.calibration", f"calibration file {path} does not exist"))
        else:
            try:
                load_calibration(path)
            except CalibrationFileError as exc:
                out.append(Problem(f"{key}.calibration", str(exc)))
    else:
        out += _quaternion(f"{key}.X_fixture_refrx", obj.X_fixture_refrx)
    fx = obj.fixture
    if len(fx.pt_ids) < 3:
        out.append(
            Problem(
                f"{key}.fixture.pt_ids", f"a fixture needs at least 3 PTs, got {len(fx.pt_ids)}"
            )
        )
    if len(fx.pts_m) != len(fx.pt_ids):
        out.append(
            Problem(
                f"{key}.fixture.pts_m",
                f"{len(fx.pts_m)} positions for {len(fx.pt_ids)} pt_ids: give one per PT",
            )
        )
    elif len(fx.pts_m) >= 3:
        pts = np.asarray(fx.pts_m, float)
        if np.linalg.matrix_rank(pts - pts.mean(axis=0), tol=1e-6) < 2:
            out.append(Problem(f"{key}.fixture.pts_m", "the PTs are collinear: no orientation"))
    for pt in _duplicates(fx.pt_ids):
        out.append(Problem(f"{key}.fixture.pt_ids", f"duplicate PT id {pt}"))
    mag = obj.magnetic
    for a in _duplicates(mag.addresses):
        out.append(Problem(f"{key}.magnetic.addresses", f"duplicate receiver address {a}"))
    if mag.reference_address not in mag.addresses:
        out.append(
            Problem(
                f"{key}.magnetic.reference_address",
                f"address {mag.reference_address} is not in magnetic.addresses {mag.addresses}",
            )
        )
    record_ms = MAGNETIC_RECORD_BYTES * 10 / mag.baud * 1e3  # 8N1: 10 bits a byte
    if record_ms > mag.slot_ms:
        out.append(
            Problem(
                f"{key}.magnetic.baud",
                f"a record takes {record_ms:.1f} ms on the wire at {mag.baud} baud, longer "
                f"than the {mag.slot_ms:g} ms slot: the tracker skips records, their readings "
                "are lost (set the tracker's and this baud higher, 115200 carries them)",
                "warning",
            )
        )
    for name in _duplicates([c.name for c in obj.component] + [fx.component]):
        out.append(Problem(f"{key}.component", f"duplicate component name {name!r}"))
    for a in _duplicates([c.address for c in obj.component]):
        out.append(Problem(f"{key}.component", f"two components on receiver address {a}"))
    for j, comp in enumerate(obj.component):
        ck = f"{key}.component[{j}].address"
        if comp.address == mag.reference_address:
            out.append(
                Problem(ck, f"address {comp.address} is the reference receiver (on the fixture)")
            )
        elif comp.address not in mag.addresses:
            out.append(Problem(ck, f"address {comp.address} is not in magnetic.addresses"))
    out += _cameras(key, obj, base_dir)
    return out


def _cameras(key: str, obj, base_dir: Path) -> list[Problem]:
    """[[object.camera]]: names free among the object's components, calibration files usable."""
    out: list[Problem] = []
    taken = {obj.fixture.component: "the fixture's component"}
    taken |= {c.name: f"component[{j}]" for j, c in enumerate(obj.component)}
    for j, cam in enumerate(obj.camera):
        ck = f"{key}.camera[{j}]"
        if cam.name in taken:
            out.append(
                Problem(
                    f"{ck}.name",
                    f"{cam.name!r} is already {taken[cam.name]} of object {obj.name!r}: "
                    "a camera is a component and needs its own name",
                )
            )
        taken.setdefault(cam.name, f"camera[{j}]")
        try:
            load_camera_mount(resolve(base_dir, cam.calibration))
        except CameraFileError as exc:
            out.append(Problem(f"{ck}.calibration", str(exc)))
    return out


def _zenoh(cfg: HybriddConfig, base_dir: Path) -> list[Problem]:
    z = cfg.zenoh
    out: list[Problem] = []
    if z.mode == "client" and not z.connect and not z.scouting:
        out.append(Problem("zenoh.connect", "a client needs connect endpoints (or scouting on)"))
    for k, e in [*(("listen", e) for e in z.listen), *(("connect", e) for e in z.connect)]:
        proto = e.split("/", 1)[0]
        if "/" not in e:
            out.append(Problem(f"zenoh.{k}", f"endpoint {e!r} is not PROTO/ADDRESS (tcp/...)"))
        elif proto not in ZENOH_PROTOCOLS:
            known = ", ".join(ZENOH_PROTOCOLS)
            out.append(Problem(f"zenoh.{k}", f"endpoint {e!r}: no protocol {proto!r} ({known})"))
    paths = {"zenoh.config_file": z.config_file}
    paths |= {f"zenoh.tls.{k}": v for k, v in z.tls.model_dump().items() if isinstance(v, str)}
    for k, v in paths.items():
        if v is not None and not resolve(base_dir, v).exists():
            out.append(Problem(k, f"file {resolve(base_dir, v)} does not exist"))
        elif v is not None and k == "zenoh.config_file":
            try:  # Zenoh's own reading of it: the JSON5 and its keys
                zenoh.Config.from_file(str(resolve(base_dir, v)))
            except Exception as exc:  # zenoh.ZError, and what its parser raises
                # one line, without the Rust source location Zenoh appends
                why = re.sub(r"\s+at \S+\.rs:\d+\.?$", "", " ".join(str(exc).split()))
                path = resolve(base_dir, v)
                out.append(Problem(k, f"{path} is not a Zenoh configuration: {why}"))
    return out
