"""A ground-truth file's poses, asked for at any instant.

The file is JSON lines: the emulator's `truth.jsonl` (`hybridd simulate`),
or a reference system's poses (an optical motion-capture system, a robot's
own kinematics) written in the same form. Only two kinds of line matter
here, every other is skipped:

- `{"type": "header", ...}` (optional, first): the emulator's, whose
  `receivers` names the component on each magnetic receiver (and, for a
  crew, `workers` each worker's `body_prefix`);
- `{"type": "pose", "t_ns": NS, BODY: [x, y, z, qw, qx, qy, qz], ...}`:
  bodies' world poses at one instant (m; any bodies, any of them may be
  missing from a line where the reference lost it), `t_ns` on the host's
  monotonic clock, or on the reference's own, shifted onto it later
  (`Alignment.time_offset_ns`).

Truth is sampled (100 Hz from the emulator) and estimates are not stamped
on its samples, so it is interpolated at each estimate's instant: position
by a cubic spline (scipy's `CubicSpline`), orientation by scipy's
`RotationSpline` (continuous angular rate and acceleration). For the
emulator's walking, turning worker sampled at 100 Hz that is 2 um RMS and
0.0003 deg RMS from its analytic truth, 0.07 mm and 0.01 deg at worst
(where its tabulated timeline has corners; tests). An instant is
refused unless it lies between two samples at most `max_gap_ns` apart (or
on a sample): truth is never extrapolated, nor bridged over a stretch where
the reference lost the body.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, RotationSpline

from hybridd.jsonlines import json_lines

DEFAULT_MAX_GAP_NS = 50_000_000  # 5 samples of the emulator's truth; a mocap dropout


# (first index, last index + 1, position spline, rotation spline; None for one sample)
_Segment = tuple[int, int, CubicSpline | None, RotationSpline | None]


class TruthFileError(ValueError):
    """A ground-truth file that cannot be read; the message names the file and line."""


@dataclass
class TruthTrack:
    """One body's samples, in time order, and its splines (built when first asked)."""

    body: str
    t_ns: np.ndarray  # (N,) int64, strictly increasing
    pos_m: np.ndarray  # (N, 3)
    quat_wxyz: np.ndarray  # (N, 4)
    _segments: list[_Segment] | None = field(default=None, repr=False)
    _gap_ns: int = field(default=-1, repr=False)

    def segments(self, max_gap_ns: int) -> list[_Segment]:
        """(first index, last index + 1, position spline, rotation spline) of each run of
        samples without a gap above `max_gap_ns` (None, None for a single sample)."""
        if self._segments is None or self._gap_ns != max_gap_ns:
            breaks = np.flatnonzero(np.diff(self.t_ns) > max_gap_ns) + 1
            bounds = zip([0, *breaks.tolist()], [*breaks.tolist(), len(self.t_ns)], strict=True)
            self._segments = [self._segment(a, b) for a, b in bounds]
            self._gap_ns = max_gap_ns
        return self._segments

    def _segment(self, a: int, b: int) -> _Segment:
        if b - a < 2:
            return a, b, None, None
        t_s = (self.t_ns[a:b] - self.t_ns[a]) * 1e-9
        rot = Rotation.from_quat(self.quat_wxyz[a:b], scalar_first=True)
        return a, b, CubicSpline(t_s, self.pos_m[a:b]), RotationSpline(t_s, rot)

    def at(
        self, t_ns: np.ndarray, max_gap_ns: int, rotation: bool = True
    ) -> tuple[np.ndarray, np.ndarray]:
        """(T_world_body (M, 4, 4), known (M,) bool) at instants `t_ns`; unknown ones are
        identity. `rotation` False: positions only (the rotation left identity), for a fit
        that evaluates them hundreds of times."""
        t = np.asarray(t_ns, dtype=np.int64)
        T = np.tile(np.eye(4), (len(t), 1, 1))
        known = np.zeros(len(t), dtype=bool)
        for a, b, pos, rot in self.segments(max_gap_ns):
            t0, t1 = self.t_ns[a], self.t_ns[b - 1]
            m = (t >= t0) & (t <= t1)
            if not m.any():
                continue
            if pos is None or rot is None:  # one lone sample: truth only at its own instant
                m &= t == t0
                T[m, :3, :3] = Rotation.from_quat(self.quat_wxyz[a], scalar_first=True).as_matrix()
                T[m, :3, 3] = self.pos_m[a]
            else:
                s = (t[m] - t0) * 1e-9
                T[m, :3, 3] = pos(s)
                if rotation:
                    T[m, :3, :3] = rot(s).as_matrix()
            known |= m
        return T, known


@dataclass
class Truth:
    """Every body of a ground-truth file."""

    path: str
    header: dict | None
    tracks: dict[str, TruthTrack]
    duplicates: int = 0  # samples of a body at an instant it already had (the first kept)

    @property
    def receivers(self) -> dict[int, str]:
        """The emulator's header: magnetic receiver address -> component name."""
        rx = (self.header or {}).get("receivers") or {}
        return {int(a): str(n) for a, n in rx.items()} if isinstance(rx, dict) else {}

    @property
    def body_prefixes(self) -> dict[str, str]:
        """The emulator's header of a crew: worker (object) name -> the prefix of their
        bodies' names (`worker2/`; worker 1's are unprefixed). Empty for one worker."""
        crew = (self.header or {}).get("workers") or []
        if not isinstance(crew, list):
            return {}
        return {
            str(w["name"]): str(w.get("body_prefix", ""))
            for w in crew
            if isinstance(w, dict) and "name" in w
        }


def read_truth_file(path: str | Path) -> Truth:
    """Read a ground-truth file (see the module docstring); `TruthFileError` names the line
    of anything that is not one."""
    header: dict | None = None
    samples: dict[str, tuple[list[int], list[list[float]]]] = {}
    for lineno, d in json_lines(path, TruthFileError):
        if not isinstance(d, dict):
            raise TruthFileError(f"{path}:{lineno}: not a JSON object")
        kind = d.get("type")
        if kind == "header" and header is None and not samples:
            header = d
        elif kind == "pose":
            _add_pose_line(d, samples, f"{path}:{lineno}")
    if not samples:
        raise TruthFileError(f'{path}: no pose lines ({{"type": "pose", "t_ns": ...}})')
    tracks, duplicates = {}, 0
    for body, (ts, poses) in samples.items():
        t = np.array(ts, dtype=np.int64)
        order = np.argsort(t, kind="stable")
        t, arr = t[order], np.array(poses, float)[order]
        keep = np.concatenate([[True], np.diff(t) > 0])
        duplicates += int((~keep).sum())
        t, arr = t[keep], arr[keep]
        tracks[body] = TruthTrack(body, t, arr[:, :3], arr[:, 3:])
    return Truth(str(path), header, tracks, duplicates)


def _add_pose_line(
    d: dict, samples: dict[str, tuple[list[int], list[list[float]]]], where: str
) -> None:
    t = d.get("t_ns")
    if not isinstance(t, int) or isinstance(t, bool):
        raise TruthFileError(f"{where}: a pose line needs an integer t_ns")
    for body, v in d.items():
        if body in ("type", "t_ns"):
            continue
        ok = isinstance(v, list) and len(v) == 7
        ok = ok and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)
        if not ok or not all(math.isfinite(x) for x in v):
            raise TruthFileError(f"{where}: {body} is not [x, y, z, qw, qx, qy, qz]")
        if not 0.5 < math.hypot(*v[3:]) < 1.5:
            raise TruthFileError(f"{where}: {body}'s quaternion is not a unit quaternion")
        ts, poses = samples.setdefault(body, ([], []))
        ts.append(t)
        poses.append(v)
