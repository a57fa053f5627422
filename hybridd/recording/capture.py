"""The capture file: every record the tracker was fed, and every pose it gave, in order.

JSON lines, `hybridd-capture/1`: a `header` (the configuration file's text
and, under `files`, the text of every calibration file it names, as the
path is written in it: a replay needs nothing else, and gives the live
poses even after a file has been recalibrated or moved), then in arrival order `laser` and
`magnetic` records exactly as decoded (with the port they came from and the
decoder's "bytes were lost" flag), `reset` when a port's device was
restarted (its clock mapping starts again), `pose` for every pose the
live tracker produced, `utc` where the wall clock was stepped (`t_ns`, and
the new `offset_ns` from host monotonic to UTC; the header's
`utc_offset_ns` is the one at the start), `config` where a reload took a
new configuration (`t_ns`, the file's text in `config` and its calibration
files in `files`: its accuracy limits and zones, objects added, removed or
tracked anew; `hybridd.daemon.reload`), and `bytes`: what went
over each port's wire, as it was read (`dir` "rx", with its arrival time)
or written ("tx", start-up
and stop commands), and "flush" where a start-up discarded the input and
reset the decoder (`data` base64). A replay uses the records (the same
numbers, so the same poses); `hybridd decode --port` decodes the bytes
again, to see what a device really sent, bad bytes included. Floats are
written with Python's shortest round-tripping repr, so a replay feeds the
tracker the very same numbers and must give the very same poses, bit for
bit (the estimator reads no clock).
"""

from __future__ import annotations

import base64
import functools
import hashlib
import json
import logging
import math
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO

import numpy as np

from hybridd import __version__
from hybridd.config.load import parse_config
from hybridd.config.model import HybriddConfig, Object
from hybridd.config.specs import Plan, plan
from hybridd.fusion.observations import PoseEstimate
from hybridd.records import LaserCycle, MagneticRecord, TransponderFix

FORMAT = "hybridd-capture/1"
# the code a replay's poses depend on: the estimator, the clock mappings, the configuration's
# plan; a capture's header names its fingerprint (`estimator_code`)
_ESTIMATOR_CODE = ("fusion", "timebase", "config")


@functools.cache
def estimator_code() -> str:
    """A fingerprint (12 hex digits) of the code that turns records into poses: two runs
    whose fingerprints differ may give other poses from the same records."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for sub in _ESTIMATOR_CODE:
        for f in sorted((root / sub).glob("*.py")):
            h.update(f"{sub}/{f.name}\0".encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:12]


log = logging.getLogger("hybridd.recording")


def record_json(port: str, rec: LaserCycle | MagneticRecord, lost: bool) -> dict[str, object]:
    if isinstance(rec, LaserCycle):
        return {
            "type": "laser",
            "port": port,
            "lost": lost,
            "seq": rec.seq,
            "t_us": rec.t_us,
            "t_device_us": rec.t_device_us,
            "t_rx_ns": rec.t_rx_ns,
            "lost_cycles": rec.lost_cycles,
            "wire_bytes": rec.wire_bytes,
            "fixes": [[f.pt_id, f.status, list(f.pos_m) if f.pos_m else None] for f in rec.fixes],
        }
    return {
        "type": "magnetic",
        "port": port,
        "lost": lost,
        "address": rec.address,
        "pos_m": list(rec.pos_m),
        "quat_wxyz": list(rec.quat_wxyz),
        "t_rx_ns": rec.t_rx_ns,
        "button": rec.button,
    }


def record_from_json(d: dict) -> LaserCycle | MagneticRecord:
    if d["type"] == "laser":
        fixes = tuple(
            TransponderFix(int(i), st, None if p is None else (p[0], p[1], p[2]))
            for i, st, p in d["fixes"]
        )
        return LaserCycle(
            d["seq"],
            d["t_us"],
            d["t_device_us"],
            fixes,
            d["t_rx_ns"],
            d["lost_cycles"],
            d["wire_bytes"],
        )
    p, q = d["pos_m"], d["quat_wxyz"]
    return MagneticRecord(
        d["address"], (p[0], p[1], p[2]), (q[0], q[1], q[2], q[3]), d["t_rx_ns"], d["button"]
    )


def pose_json(p: PoseEstimate) -> dict[str, object]:
    return {
        "type": "pose",
        "object": p.object,
        "component": p.component,
        "t_ns": p.t_ns,
        "R": p.R_world.ravel().tolist(),
        "p_m": p.p_world_m.tolist(),
        "cov": p.cov.ravel().tolist(),
        "v_m_s": p.v_world_m_s.tolist(),
        "w_rad_s": p.w_world_rad_s.tolist(),
        "source": p.source,
        "bridged_ms": p.bridged_ms if math.isfinite(p.bridged_ms) else None,  # never seen
        "accuracy_ok": p.accuracy_ok,
    }


def same_pose(p: PoseEstimate, d: dict) -> bool:
    """Is `p` the pose recorded as `d`, to the last bit?"""
    return (
        p.object == d["object"]
        and p.component == d["component"]
        and p.t_ns == d["t_ns"]
        and p.source == d["source"]
        and p.accuracy_ok == d["accuracy_ok"]
        and np.array_equal(p.R_world.ravel(), d["R"])
        and np.array_equal(p.p_world_m, d["p_m"])
        and np.array_equal(p.cov.ravel(), d["cov"])
    )


def referenced_files(config_paths: list[str], base_dir: Path) -> dict[str, str]:
    """The text of each file the configuration names (path as written), for the header."""
    out = {}
    for p in config_paths:
        f = Path(p) if Path(p).is_absolute() else base_dir / p
        out[p] = f.read_text(encoding="utf-8")
    return out


def calibration_paths(obj: Object) -> list[str]:
    """The calibration files an object names, as written: its own, its cameras'."""
    own = [obj.calibration] if obj.calibration is not None else []
    return [*own, *(c.calibration for c in obj.camera)]


def calibration_files(cfg: HybriddConfig, base_dir: Path) -> dict[str, str]:
    """The text of every calibration file a configuration names (objects', cameras')."""
    return referenced_files([p for o in cfg.object for p in calibration_paths(o)], base_dir)


def materialise_files(files: dict[str, str], config_dir: Path, into: Path) -> Path:
    """A configuration directory for a replay: the recorded files at their relative paths
    under `into`; returns `into`, or `config_dir` when the header has none or a path cannot
    be placed there (absolute, or outside it), in which case the files on disk are used."""
    if not files or any(Path(p).is_absolute() or ".." in Path(p).parts for p in files):
        return config_dir
    for p, text in files.items():
        target = into / p
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(text, encoding="utf-8")
    return into


class CaptureConfigError(ValueError):
    """The capture's configuration does not parse, or names a file that is not there."""

    def __init__(self, lines: list[str]) -> None:
        super().__init__("\n".join(lines))
        self.lines = lines


def plan_of(header: dict, where: str) -> tuple[HybriddConfig, Plan]:
    """The configuration a capture was recorded with, and its plan (ports, objects), with
    the calibration files as they were then; `where` names the capture in errors."""
    text = header.get("config")
    if not isinstance(text, str):
        raise CaptureConfigError([f"{where}: the header holds no configuration"])
    cfg, problems = parse_config(text)
    if cfg is None:
        raise CaptureConfigError([p.line(f"{where} (configuration)") for p in problems])
    # older captures hold no files: those on disk, where the configuration was
    config_dir = Path(header.get("config_dir", "."))
    return cfg, plan_with_files(cfg, header.get("files", {}), config_dir, where)


def plan_with_files(
    cfg: HybriddConfig, files: dict[str, str], config_dir: Path, where: str
) -> Plan:
    """`cfg`'s plan with the calibration files recorded (`files`), or those on disk in
    `config_dir` when there are none (older captures)."""
    with tempfile.TemporaryDirectory(prefix="hybridd-capture-") as tmp:
        base = materialise_files(files, config_dir, Path(tmp))
        try:
            return plan(cfg, base)
        except (OSError, ValueError) as exc:
            raise CaptureConfigError([f"{where}: {exc}"]) from None  # names the missing file


def reloaded_plans(header: dict, events: Iterator[dict], where: str) -> Iterator[Plan]:
    """The plan of each configuration a reload brought into the capture (its `config`
    events, with their calibration files): the ports and objects that joined later."""
    config_dir = Path(header.get("config_dir", "."))
    files = header.get("files", {})
    for n, ev in enumerate(events, 1):
        if ev.get("type") != "config":
            continue
        cfg, problems = parse_config(ev["config"])
        if cfg is None:
            raise CaptureConfigError(
                [p.line(f"{where}: event {n} (configuration)") for p in problems]
            )
        files = ev.get("files", files)
        yield plan_with_files(cfg, files, config_dir, f"{where}: event {n}")


class CaptureWriter:
    """Appends a session to a capture file."""

    def __init__(
        self,
        path: str | Path,
        config_text: str,
        config_dir: str | Path = ".",
        files: dict[str, str] | None = None,
        utc_offset_ns: int | None = None,
    ) -> None:
        """`files`: the calibration files the configuration names, path as written -> text;
        `utc_offset_ns`: UTC minus host monotonic ns at the start (`UtcClock.offset_ns`)."""
        self.path = Path(path)
        self._fh: IO[str] = open(self.path, "w", buffering=1 << 16)  # noqa: SIM115
        self._write(
            {
                "type": "header",
                "format": FORMAT,
                "config": config_text,
                "config_dir": str(Path(config_dir).resolve()),
                "files": dict(files or {}),
                "utc_offset_ns": utc_offset_ns,
                "recorded_by": f"hybridd {__version__}",
                "estimator_code": estimator_code(),
            }
        )
        self.records = 0

    def _write(self, d: dict[str, object]) -> None:
        self._fh.write(json.dumps(d, separators=(",", ":")))
        self._fh.write("\n")

    def record(self, port: str, rec: LaserCycle | MagneticRecord, lost: bool) -> None:
        self._write(record_json(port, rec, lost))
        self.records += 1

    def wire(self, port: str, t_ns: int, direction: str, data: bytes) -> None:
        """Bytes that went over `port`'s wire (`SerialPort.on_bytes`)."""
        self._write(
            {
                "type": "bytes",
                "port": port,
                "dir": direction,
                "t_ns": t_ns,
                "data": base64.b64encode(data).decode("ascii"),
            }
        )

    def reset(self, port: str) -> None:
        self._write({"type": "reset", "port": port})

    def utc(self, t_ns: int, offset_ns: int) -> None:
        """The wall clock was stepped: UTC is host monotonic + `offset_ns` from `t_ns` on."""
        self._write({"type": "utc", "t_ns": t_ns, "offset_ns": offset_ns})

    def config(self, t_ns: int, text: str, files: dict[str, str]) -> None:
        """A reload took a new configuration at host time `t_ns` (`files`: its calibration
        files, as the header's): a replay takes it at the same place among the records."""
        self._write({"type": "config", "t_ns": t_ns, "config": text, "files": files})

    def poses(self, poses: list[PoseEstimate]) -> None:
        for p in poses:
            self._write(pose_json(p))

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()


class CaptureError(ValueError):
    """A capture that cannot be read on: a line that is not an event (other than a last
    one cut short), or an event whose fields are missing or wrong; says where."""


def read_capture(path: str | Path) -> tuple[dict, Iterator[dict]]:
    """The header and an iterator over the rest of a capture. A last line cut short (the
    daemon was killed while its buffer was being written) ends the capture there, with a
    warning; any other line that is not JSON raises `CaptureError` naming it."""
    fh = open(path, "rb")  # noqa: SIM115 (closed by the iterator; lines decoded one by one)
    try:
        header = json.loads(fh.readline().decode("utf-8") or "{}")
    except (UnicodeDecodeError, json.JSONDecodeError):
        header = {}
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        fh.close()
        raise ValueError(f"{path}: not a {FORMAT} capture")

    def events() -> Iterator[dict]:
        with fh:
            for lineno, raw in enumerate(fh, 2):
                try:
                    line = raw.decode("utf-8")
                except UnicodeDecodeError:
                    raise CaptureError(f"{path}:{lineno}: not UTF-8 text") from None
                if not line.strip():
                    continue
                try:
                    event = json.loads(line)
                except json.JSONDecodeError:
                    if not line.endswith("\n") and not fh.read(1):
                        log.warning("%s:%d: the capture ends in a line cut short", path, lineno)
                        return
                    raise CaptureError(f"{path}:{lineno}: not a JSON line") from None
                if not isinstance(event, dict) or not isinstance(event.get("type"), str):
                    raise CaptureError(f"{path}:{lineno}: not an event (a JSON object "
                                       "with a type)")  # fmt: skip
                yield event

    return header, events()
