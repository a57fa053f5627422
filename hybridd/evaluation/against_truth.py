"""How far a session's published poses were from a reference's truth, by where they came from.

What a user holding a recording against a reference system asks: per
component, how large the error was while the laser saw the object and
after each length of outage the magnetic trackers bridged; whether the
published covariance told the truth about it (NEES, 6 degrees of freedom,
against chi-square's two-sided 95 % band); and whether the accuracy flag
was down when the error was over the component's limit (the missed
flag: a pose a consumer trusted and should not have).

Each pose is compared with the truth interpolated at its own time stamp
(`truth_file`): a pose stamped t claims to be the pose at t, so time-stamp
errors count, as a consumer feels them. The error vector is the
covariance's layout (`observations.COV_LAYOUT`): `[Log(R_true R_est^T),
p_true - p_est]`, world frame, as in `hybridd.evaluation.metrics`.

A reference system has a clock and a frame of its own. `Alignment` shifts
the truth's time stamps onto the host clock (`time_offset_ns`: the truth
stamp of the instant a pose stamps t is t + offset) and maps hybridd's
world into the truth's frame (`T_truth_world`). Both can be given or fitted
(`fit_alignment`) on the fixtures' poses the laser constrained (a hand is
`laser` whenever its fixture is seen, with an error of its own that a fit
would spread over the offset): the offset by a grid
then a bounded scalar search of the position RMS (scipy's
`minimize_scalar`), the frame by a weighted Kabsch fit (scipy's
`Rotation.align_vectors`, each pose weighed by its predicted position
variance). The emulator's truth needs neither: it is on the host clock, in
the world frame. A fitted frame also absorbs the beacon survey's error (and
a fitted offset any constant latency), so the `laser` figures are then those
of the tracking, not of the site. A reference's body frame is taken to be
the component's (a motion-capture rigid body defined elsewhere on the head
would add its own offset: not fitted).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.spatial.transform import Rotation

from hybridd.evaluation.metrics import (
    NEES_BAND_6,
    ErrorSeries,
    error_series,
    in_band,
    nees,
    stat,
)
from hybridd.evaluation.poses_file import PosesFile, PoseTrack
from hybridd.evaluation.truth import FIXTURE
from hybridd.evaluation.truth_file import DEFAULT_MAX_GAP_NS, Truth, TruthTrack
from hybridd.fusion.estimator import HEAD, AccuracyLimit

MAX_SEARCH_NS = 10_000_000_000  # a time offset is looked for within 10 s at most
# the bridged poses' bins, by how long the laser had been out (upper bounds, s)
BRIDGED_BINS_S = (0.5, 1.0, 2.0, 5.0, 10.0)


def group_labels() -> list[str]:
    """Every group a pose can fall in, in the order reports list them."""
    lows = (0.0, *BRIDGED_BINS_S[:-1])
    bins = [f"bridged {a:g}-{b:g} s" for a, b in zip(lows, BRIDGED_BINS_S, strict=True)]
    return ["laser", *bins, f"bridged > {BRIDGED_BINS_S[-1]:g} s", "magnetic-only", "stale"]


def groups_of(source: np.ndarray, bridged_ms: np.ndarray) -> np.ndarray:
    """Each pose's group: its source, a bridged one by the outage's length so far."""
    labels = group_labels()
    out = np.array(source, dtype=object)
    bridged = out == "bridged"
    k = np.searchsorted(np.array(BRIDGED_BINS_S) * 1e3, bridged_ms[bridged], side="left")
    out[bridged] = np.array(labels[1 : len(BRIDGED_BINS_S) + 2], dtype=object)[k]
    return out


@dataclass(frozen=True)
class Alignment:
    """The truth's clock and frame against hybridd's (see the module docstring)."""

    time_offset_ns: int = 0
    T_truth_world: np.ndarray = field(default_factory=lambda: np.eye(4))
    fitted_time: bool = False
    fitted_frame: bool = False
    fit_rms_mm: float | None = None  # the fit's residual position RMS (laser poses)
    fit_poses: int = 0

    def truth_in_world(self, T_truth_body: np.ndarray) -> np.ndarray:
        """Truth poses (N, 4, 4) in the truth's frame -> hybridd's world."""
        return np.linalg.inv(self.T_truth_world) @ T_truth_body

    def truth_on_host(self, truth: Truth) -> Truth:
        """The whole truth on the host's clock and in hybridd's world frame: each sample
        stamped t_truth - offset, its pose mapped by T_world_truth (what `hybridd export
        --align` writes beside the poses)."""
        R_world_truth = Rotation.from_matrix(self.T_truth_world[:3, :3]).inv()
        p_world_truth = -R_world_truth.apply(self.T_truth_world[:3, 3])
        tracks = {}
        for body, tr in truth.tracks.items():
            R = R_world_truth * Rotation.from_quat(tr.quat_wxyz, scalar_first=True)
            tracks[body] = TruthTrack(
                body,
                tr.t_ns - self.time_offset_ns,
                R_world_truth.apply(tr.pos_m) + p_world_truth,
                R.as_quat(scalar_first=True),
            )
        return replace(truth, tracks=tracks)


def read_alignment(path: Path) -> Alignment:
    """The alignment a `hybridd evaluate --json` report holds; ValueError naming the file
    and what is wrong."""
    try:
        doc = json.loads(path.read_text())
        a = doc["alignment"]
        T = np.array(a["T_truth_world"], dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError("T_truth_world is not a 4x4 transform")
        R = T[:3, :3]
        rigid = np.allclose(R @ R.T, np.eye(3), atol=1e-6) and np.linalg.det(R) > 0
        if not rigid or not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0]):
            raise ValueError("T_truth_world is not a rigid transform")
        return Alignment(
            time_offset_ns=int(a["time_offset_ns"]),
            T_truth_world=T,
            fitted_time=bool(a.get("fitted_time", False)),
            fitted_frame=bool(a.get("fitted_frame", False)),
        )
    except OSError as exc:
        raise ValueError(f"{path}: {exc.strerror or exc}") from None
    except (ValueError, KeyError, TypeError) as exc:
        what = f"no {exc}" if isinstance(exc, KeyError) else str(exc)
        raise ValueError(f"{path}: not a `hybridd evaluate --json` report ({what})") from None


def bodies_for(
    poses: PosesFile,
    truth: Truth,
    overrides: Mapping[str, str],
    fixture_components: Mapping[str, str],
    receivers: Mapping[str, Mapping[int, str]],
) -> dict[tuple[str, str], str]:
    """Which truth body each (object, component) is compared with.

    In order: `overrides` (`COMPONENT=BODY` or `OBJECT/COMPONENT=BODY`), a body
    named `OBJECT/COMPONENT`, one named as the component, the object's fixture
    component (`fixture_components`: object -> component) as the emulator's
    `fixture`, and a receiver's component (`receivers`: object -> address ->
    component; else the truth header's names) as the emulator's `rx<address>`
    (for a crew, the emulator's bodies of the worker the object is named after,
    `worker2/fixture`, ...). A component with none of them is left out
    (`unmatched`).
    """
    out = {}
    for obj, comp in poses.tracks:
        body = overrides.get(f"{obj}/{comp}") or overrides.get(comp)
        if body is None:
            rx = receivers.get(obj) or truth.receivers
            crew = truth.body_prefixes  # a crew's truth: each object's bodies are prefixed
            prefix = crew.get(obj, "")
            by_rx = {name: f"{prefix}rx{a}" for a, name in rx.items()}
            candidates = [f"{obj}/{comp}", comp]
            if obj in crew or not crew:  # not another worker's body under a missing prefix
                if fixture_components.get(obj, HEAD) == comp:
                    candidates.append(prefix + FIXTURE)
                if comp in by_rx:
                    candidates.append(by_rx[comp])
            body = next((b for b in candidates if b in truth.tracks), None)
        if body is not None:
            out[(obj, comp)] = body
    return out


@dataclass(frozen=True)
class ComponentErrors:
    """One component's poses that have truth, and their errors (`series`: as the accuracy
    bench's, its `phase` the poses' group, `groups_of`)."""

    object: str
    component: str
    body: str
    t_ns: np.ndarray
    series: ErrorSeries
    without_truth: int  # poses at instants the truth does not cover

    @property
    def group(self) -> np.ndarray:
        return self.series.phase

    @property
    def pos_mm(self) -> np.ndarray:
        return self.series.pos_mm

    @property
    def rot_deg(self) -> np.ndarray:
        return self.series.rot_deg

    @property
    def predicted_pos_mm(self) -> np.ndarray:
        """sqrt(trace) of each pose's position covariance: its predicted RMS error."""
        cov = self.series.cov
        return 1e3 * np.sqrt(np.maximum(np.trace(cov[:, 3:, 3:], axis1=1, axis2=2), 0.0))

    def nees(self) -> np.ndarray:
        """Each pose's normalised estimation error squared (6 dof)."""
        return nees(self.series)


def errors_of(
    track: PoseTrack, truth: TruthTrack, alignment: Alignment, max_gap_ns: int
) -> ComponentErrors:
    """A component's errors against its truth body, at every pose the truth covers."""
    T_truth, known = truth.at(track.t_ns + alignment.time_offset_ns, max_gap_ns)
    T_est = np.zeros((int(known.sum()), 4, 4))
    T_est[:, :3, :3] = track.R_world[known]
    T_est[:, :3, 3] = track.p_world_m[known]
    T_est[:, 3, 3] = 1.0
    series = error_series(
        track.component,
        track.t_ns[known] * 1e-9,
        T_est,
        alignment.truth_in_world(T_truth[known]),
        track.cov[known],
        track.accuracy_ok[known],
        groups_of(track.source[known], track.bridged_ms[known]),
    )
    return ComponentErrors(
        track.object, track.component, truth.body, track.t_ns[known], series, int((~known).sum())
    )


# ------------------------------------------------------------ alignment


def fit_alignment(
    pairs: list[tuple[PoseTrack, TruthTrack]],
    time_offset_ns: int = 0,
    T_truth_world: np.ndarray | None = None,
    fit_time: bool = False,
    fit_frame: bool = False,
    search_ns: int = 200_000_000,
    max_gap_ns: int = DEFAULT_MAX_GAP_NS,
) -> Alignment:
    """The alignment, with the asked-for parts fitted, starting from the given ones.

    `pairs`: the fixtures' poses and their truth (the caller's choice: a hand's pose is
    `laser` whenever its object's fixture is seen, with its own error, which a fit on it
    would spread over the offset). Fitted on the poses the laser constrained, on every
    pose only if none was (a bridged pose's error would be fitted away). The offset is
    looked for within +- `search_ns` of `time_offset_ns` (at most `MAX_SEARCH_NS`).
    """
    T0 = np.eye(4) if T_truth_world is None else np.asarray(T_truth_world, float)
    fixed = Alignment(time_offset_ns, T0)
    if not (fit_time or fit_frame):
        return fixed
    if not 0 < search_ns <= MAX_SEARCH_NS:
        raise ValueError(f"the time offset's search window must be within 0-{MAX_SEARCH_NS} ns")
    any_laser = any((tr.source == "laser").any() for tr, _ in pairs)
    sel = [_fit_subset(tr, any_laser) for tr, _ in pairs]

    def residual(offset_ns: int, frame: bool) -> tuple[float, np.ndarray, int]:
        """(position RMS m, T_truth_world, poses) at an offset, the frame fitted or kept."""
        p_world, p_truth, w = [], [], []
        for (t_ns, p_world_m, var), (_, truth) in zip(sel, pairs, strict=True):
            T, known = truth.at(t_ns + offset_ns, max_gap_ns, rotation=False)
            p_world.append(p_world_m[known])
            p_truth.append(T[known, :3, 3])
            w.append(1.0 / np.maximum(var[known], 1e-12))
        a, b, wt = np.concatenate(p_truth), np.concatenate(p_world), np.concatenate(w)
        if len(a) < 3:
            return math.inf, T0, len(a)
        T = _kabsch(a, b, wt) if frame else T0
        d = a - (b @ T[:3, :3].T + T[:3, 3])
        return float(np.sqrt(np.mean(np.sum(d * d, axis=1)))), T, len(a)

    offset = time_offset_ns
    if fit_time:
        # a grid (1 ms steps, finer for a narrow window) finds the basin (a walking worker's
        # motion repeats only at the step period, ~0.5 s), then a bounded search its
        # bottom, both inside the window
        step = min(1_000_000, max(search_ns // 10, 1000))
        n = search_ns // step
        grid = time_offset_ns + step * np.arange(-n, n + 1)
        coarse = [residual(int(o), fit_frame)[0] for o in grid]
        best = int(grid[int(np.argmin(coarse))])
        lo = max(best - 1.5 * step, time_offset_ns - search_ns) - best
        hi = min(best + 1.5 * step, time_offset_ns + search_ns) - best
        res = minimize_scalar(
            lambda d_ns: residual(best + round(d_ns), fit_frame)[0],
            bounds=(lo, hi),
            method="bounded",
            options={"xatol": 1000.0},  # 1 us
        )
        offset = best + round(float(res.x))
    rms, T, n_fit = residual(offset, fit_frame)
    if n_fit < 3:
        raise ValueError("too few poses with truth to fit the alignment (3 or more needed)")
    return Alignment(offset, T, fit_time, fit_frame, 1e3 * rms, n_fit)


def _fit_subset(track: PoseTrack, laser_only: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t_ns, positions, predicted position variance) of the poses to fit on: those the laser
    constrained, or all (`laser_only` False: no track has one)."""
    m = track.source == "laser" if laser_only else np.ones(len(track.t_ns), dtype=bool)
    var = np.trace(track.cov[m, 3:, 3:], axis1=1, axis2=2)
    return track.t_ns[m], track.p_world_m[m], var


def _kabsch(p_truth_m: np.ndarray, p_world_m: np.ndarray, w: np.ndarray) -> np.ndarray:
    """T_truth_world minimising sum w |p_truth - (R p_world + t)|^2 (weighted Kabsch)."""
    wn = w / w.sum()
    c_truth, c_world = wn @ p_truth_m, wn @ p_world_m
    R, _ = Rotation.align_vectors(p_truth_m - c_truth, p_world_m - c_world, weights=wn)
    T = np.eye(4)
    T[:3, :3] = R.as_matrix()
    T[:3, 3] = c_truth - T[:3, :3] @ c_world
    return T


# ------------------------------------------------------------ summaries


@dataclass(frozen=True)
class GroupStats:
    """One component's errors over one group of its poses."""

    object: str
    component: str
    group: str
    n: int
    pos_rms_mm: float
    pos_p95_mm: float
    pos_max_mm: float
    rot_rms_deg: float
    rot_p95_deg: float
    rot_max_deg: float
    predicted_pos_rms_mm: float  # what the covariances said, RMS over the group
    nees_in_band: float  # fraction inside chi-square(6)'s two-sided 95 % band
    nees_median: float  # chi-square(6)'s median is 5.35
    over_limit: int  # poses whose true error was over the component's limit
    missed_flags: int  # ... and were published as within it
    false_flags: int  # within the limit, published as over it

    def to_dict(self) -> dict[str, object]:
        return {k: _json_number(getattr(self, k)) for k in self.__dataclass_fields__}


def summarise(e: ComponentErrors, limit: AccuracyLimit) -> list[GroupStats]:
    """`e`'s statistics over all its poses, then per group (those with poses)."""
    pos, rot, nees_6 = e.pos_mm, e.rot_deg, e.nees()
    pred = e.predicted_pos_mm
    over = (pos > limit.pos_m * 1e3) | (rot > math.degrees(limit.rot_rad))
    out = []
    for group in ["all", *group_labels()]:
        m = np.ones(len(pos), dtype=bool) if group == "all" else e.group == group
        if not m.any():
            continue
        out.append(
            GroupStats(
                e.object,
                e.component,
                group,
                int(m.sum()),
                *_rms_p95_max(pos[m]),
                *_rms_p95_max(rot[m]),
                float(np.sqrt(np.mean(pred[m] ** 2))),
                in_band(nees_6[m], NEES_BAND_6),
                float(np.median(nees_6[m])),
                int(over[m].sum()),
                int((over & e.series.accuracy_ok)[m].sum()),
                int((~over & ~e.series.accuracy_ok)[m].sum()),
            )
        )
    return out


def _rms_p95_max(v: np.ndarray) -> tuple[float, float, float]:
    s = stat(v)
    return s.rms, s.p95, float(np.max(v))


def _json_number(v: object) -> object:
    """JSON has no NaN or infinity: null."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v
