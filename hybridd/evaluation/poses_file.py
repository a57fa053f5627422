"""Published poses read back from any of hybridd's outputs, to be held against the truth.

Three forms, told apart line by line:

- a capture (`hybridd run --record`): the poses the live run published,
  and in its header the configuration (which component is whose fixture,
  which receiver, which accuracy limit);
- `hybridd replay` (`--smooth`, `--mode`) output: the capture's pose lines
  (`"type": "pose"`, `R`, `p_m`, `cov`);
- `hybridd echo` output: the Zenoh payload's JSON (`t_mono_ns`, `pos_m`,
  `quat_wxyz`, `cov`); status lines and anything else that is not a pose
  are skipped.

One (object, component)'s poses become a `PoseTrack` of arrays, in time
order. A pose with a null where a number belongs (how JSON carries a NaN or
an infinity: a pose the estimator could not make) is left out and counted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from hybridd.jsonlines import json_lines
from hybridd.recording.capture import FORMAT as CAPTURE_FORMAT
from hybridd.recording.capture import CaptureError, read_capture


class PoseFileError(ValueError):
    """A poses file that cannot be read; the message names the file and line."""


@dataclass(frozen=True)
class PoseTrack:
    """One component's poses, in time-stamp order."""

    object: str
    component: str
    t_ns: np.ndarray  # (N,) int64
    R_world: np.ndarray  # (N, 3, 3)
    p_world_m: np.ndarray  # (N, 3)
    cov: np.ndarray  # (N, 6, 6), observations.COV_LAYOUT
    source: np.ndarray  # (N,) str
    bridged_ms: np.ndarray  # (N,) inf: never seen by the laser
    accuracy_ok: np.ndarray  # (N,) bool


@dataclass(frozen=True)
class PosesFile:
    """Every pose of a file, by (object, component)."""

    path: str
    capture_header: dict | None  # a capture's header (its configuration), else None
    tracks: dict[tuple[str, str], PoseTrack]
    not_finite: int = 0  # poses left out: a null (NaN, infinity) among their numbers


class _Rows:
    """One component's poses as read, before they become arrays."""

    def __init__(self) -> None:
        self.t: list[int] = []
        self.rot: list[list[float]] = []  # 9 (matrix) or 4 (quaternion w x y z)
        self.p: list[list[float]] = []
        self.cov: list[list[float]] = []
        self.source: list[str] = []
        self.bridged: list[float] = []
        self.ok: list[bool] = []


def read_poses_file(path: str | Path) -> PosesFile:
    """Every pose of a capture, a replay's output or `hybridd echo`'s (module docstring)."""
    rows: dict[tuple[str, str], _Rows] = {}
    header = None
    skipped = [0]
    try:
        with open(path, "rb") as fh:
            first = fh.readline()
    except OSError as exc:
        raise PoseFileError(f"{path}: {exc.strerror or exc}") from None
    if CAPTURE_FORMAT.encode() in first:
        try:
            header, events = read_capture(path)
            for n, ev in enumerate(events, 2):
                if ev["type"] == "pose":
                    _add(rows, ev, f"{path}: event {n} (pose)", skipped)
        except (CaptureError, ValueError) as exc:
            raise PoseFileError(str(exc)) from None
    else:
        for lineno, d in json_lines(path, PoseFileError):
            if isinstance(d, dict) and "image" in d and "t_ns" in d:
                raise PoseFileError(
                    f"{path}:{lineno}: a camera's poses file (one pose per image, "
                    "`replay --at`): evaluate the poses it was made from"
                )
            if isinstance(d, dict) and (d.get("type") == "pose" or "quat_wxyz" in d):
                _add(rows, d, f"{path}:{lineno}", skipped)
    if not rows:
        raise PoseFileError(f"{path}: no poses in it")
    tracks = {k: _track(k, r, str(path)) for k, r in rows.items()}
    return PosesFile(str(path), header, tracks, skipped[0])


def _add(rows: dict[tuple[str, str], _Rows], d: dict, where: str, skipped: list[int]) -> None:
    """One pose line into its component's rows (`skipped[0]` counts those left out)."""
    try:
        key = (str(d["object"]), str(d["component"]))
        if "R" in d:  # a capture's or a replay's line
            t, rot, p = d["t_ns"], d["R"], d["p_m"]
            n_rot = 9
        else:  # the Zenoh payload
            t, rot, p = d["t_mono_ns"], d["quat_wxyz"], d["pos_m"]
            n_rot = 4
        cov = d["cov"]
        bridged = d["bridged_ms"]
        ok = d["accuracy_ok"]
        source = d["source"]
        if any(x is None for v in (rot, p, cov) if isinstance(v, list) for x in v):
            skipped[0] += 1  # a NaN or an infinity, as JSON writes them
            return
        valid = (
            isinstance(t, int)
            and not isinstance(t, bool)
            and _floats(rot, n_rot)
            and _floats(p, 3)
            and _floats(cov, 36)
            and isinstance(ok, bool)
            and isinstance(source, str)
            and (bridged is None or isinstance(bridged, int | float))
        )
    except KeyError as exc:
        raise PoseFileError(f"{where}: not a pose, no {exc.args[0]!r}") from None
    except TypeError as exc:
        raise PoseFileError(f"{where}: not a pose ({exc})") from None
    if not valid:
        raise PoseFileError(f"{where}: a pose with a field of the wrong type or length")
    r = rows.setdefault(key, _Rows())
    r.t.append(t)
    r.rot.append(rot)
    r.p.append(p)
    r.cov.append(cov)
    r.source.append(source)
    r.bridged.append(math.inf if bridged is None else float(bridged))
    r.ok.append(ok)


def _floats(v: object, n: int) -> bool:
    """Is `v` a list of `n` numbers?"""
    return (
        isinstance(v, list)
        and len(v) == n
        and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)
    )


def _track(key: tuple[str, str], r: _Rows, path: str) -> PoseTrack:
    """A component's rows as arrays, in time-stamp order."""
    if len({len(x) for x in r.rot}) > 1:
        raise PoseFileError(f"{path}: {key[0]}/{key[1]} has poses of two forms (R and quat_wxyz)")
    t = np.array(r.t, dtype=np.int64)
    order = np.argsort(t, kind="stable")
    rot = np.array(r.rot, float)[order]
    if rot.shape[1] == 4:
        R = Rotation.from_quat(rot, scalar_first=True).as_matrix()
    else:
        R = rot.reshape(-1, 3, 3)
    return PoseTrack(
        key[0],
        key[1],
        t[order],
        R,
        np.array(r.p, float)[order],
        np.array(r.cov, float)[order].reshape(-1, 6, 6),
        np.array(r.source)[order],
        np.array(r.bridged, float)[order],
        np.array(r.ok, dtype=bool)[order],
    )
