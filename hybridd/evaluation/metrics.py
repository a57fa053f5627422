"""Errors of published poses against ground truth, by phase, and their consistency.

Where the truth is taken: at each estimate's own time stamp, `t_ns`, by
evaluating the scenario (`Scenario.body`) there. The emulator's truth is an
analytic function of time, so this is exact, where interpolating the
estimates at truth sample times would add the interpolation's own error
(a head turning at 300 deg/s moves 0.1 deg between two poses 0.3 ms apart)
and would invent poses the estimator never published. It also charges an
estimator with its time-stamp errors, as a consumer would feel them: a pose
stamped t claims to be the pose at t. Nothing is aligned or fitted: the
poses are absolute.

Error vector, as the covariance layout (`observations.COV_LAYOUT`):
`[Log(R_true @ R_est^T) (world, rad), p_true - p_est (world, m)]`.

Phases, from the truth's PT status at the estimate's instant:
`visible` (every PT seen, and for at least `settle_s`), `reacquire` (every PT
seen again, less than `settle_s` after something was hidden: a pose there
belongs to the outage's recovery, not to the laser's steady accuracy),
`partial` (one or two PTs hidden), `outage` (every PT hidden).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from hybridd.emulator.scenario import Outage, Scenario
from hybridd.evaluation.truth import scenario_s, truth_bodies
from hybridd.fusion.estimator import EstimatorConfig
from hybridd.fusion.observations import PoseEstimate

PHASES = ("visible", "partial", "outage", "reacquire")
SETTLE_S = 0.1
END_WINDOW_S = 0.05
NEES_BAND_6 = (float(chi2.ppf(0.025, 6)), float(chi2.ppf(0.975, 6)))  # (1.237, 14.45)


@dataclass(frozen=True, slots=True)
class ErrorSeries:
    """One component's published poses against the truth, in publication-time order."""

    component: str
    t_s: np.ndarray  # (N,) scenario seconds of each pose's time stamp
    err_rot_rad: np.ndarray  # (N, 3) Log(R_true R_est^T), world frame
    err_pos_m: np.ndarray  # (N, 3) p_true - p_est, world frame
    cov: np.ndarray  # (N, 6, 6) as published
    accuracy_ok: np.ndarray  # (N,) bool, as published
    phase: np.ndarray  # (N,) one of PHASES

    @property
    def pos_mm(self) -> np.ndarray:
        return 1000.0 * np.linalg.norm(self.err_pos_m, axis=1)

    @property
    def rot_deg(self) -> np.ndarray:
        return np.degrees(np.linalg.norm(self.err_rot_rad, axis=1))

    def where(self, mask: np.ndarray) -> ErrorSeries:
        """The samples selected by a boolean mask."""
        return ErrorSeries(
            self.component,
            self.t_s[mask],
            self.err_rot_rad[mask],
            self.err_pos_m[mask],
            self.cov[mask],
            self.accuracy_ok[mask],
            self.phase[mask],
        )


def phases(scenario: Scenario, t_s: np.ndarray, settle_s: float = SETTLE_S) -> np.ndarray:
    """The phase (see the module docstring) of each scenario time."""
    t = np.asarray(t_s, float)
    hidden = np.sum(scenario.pt_status(t) != "V", axis=1)
    n_pts = len(scenario.fixture_pts_m)
    out = np.full(len(t), "visible", dtype="<U9")
    out[(hidden > 0) & (hidden < n_pts)] = "partial"
    out[hidden == n_pts] = "outage"
    ends = np.sort([o.end_s for o in scenario.outages] + [p.end_s for p in scenario.partials])
    if len(ends):
        k = np.searchsorted(ends, t, side="right") - 1
        since = np.where(k >= 0, t - ends[np.maximum(k, 0)], np.inf)
        out[(hidden == 0) & (since < settle_s)] = "reacquire"
    return out


def error_series(
    component: str,
    t_s: np.ndarray,
    T_world_est: np.ndarray,
    T_world_true: np.ndarray,
    cov: np.ndarray,
    accuracy_ok: np.ndarray,
    phase: np.ndarray,
) -> ErrorSeries:
    """Errors of estimated poses (N, 4, 4) against true ones at the same instants."""
    R_err = T_world_true[:, :3, :3] @ np.transpose(T_world_est[:, :3, :3], (0, 2, 1))
    err_rot = Rotation.from_matrix(R_err).as_rotvec() if len(t_s) else np.zeros((0, 3))
    err_pos = T_world_true[:, :3, 3] - T_world_est[:, :3, 3]
    return ErrorSeries(component, np.asarray(t_s, float), err_rot, err_pos, cov, accuracy_ok, phase)


def errors_against_truth(
    estimates: Iterable[PoseEstimate],
    scenario: Scenario,
    header: dict,
    config: EstimatorConfig,
    settle_s: float = SETTLE_S,
) -> dict[str, ErrorSeries]:
    """Every component's errors, the truth evaluated at each pose's own time stamp."""
    bodies = truth_bodies(config)
    by_comp: dict[str, list[PoseEstimate]] = {}
    for p in estimates:
        if p.component in bodies:
            by_comp.setdefault(p.component, []).append(p)
    out = {}
    for name, poses in by_comp.items():
        poses.sort(key=lambda p: p.t_ns)
        t = scenario_s(np.array([p.t_ns for p in poses], dtype=np.int64), header)
        T_est = np.array([p.T_world() for p in poses])
        T_true = scenario.body(t)[bodies[name]]
        out[name] = error_series(
            name,
            t,
            T_est,
            T_true,
            np.array([p.cov for p in poses]),
            np.array([p.accuracy_ok for p in poses], dtype=bool),
            phases(scenario, t, settle_s),
        )
    return out


# ------------------------------------------------------------ summaries


@dataclass(frozen=True, slots=True)
class Stat:
    """RMS and 95th percentile of a set of errors (NaN when empty)."""

    rms: float
    p95: float
    n: int


def stat(values: np.ndarray) -> Stat:
    v = np.asarray(values, float)
    if v.size == 0:
        return Stat(float("nan"), float("nan"), 0)
    return Stat(float(np.sqrt(np.mean(v * v))), float(np.percentile(v, 95)), int(v.size))


def phase_stats(series: Sequence[ErrorSeries], phase: str) -> tuple[Stat, Stat]:
    """(position mm, orientation deg) over every sample of `phase`, pooled over `series`."""
    pos = [s.pos_mm[s.phase == phase] for s in series]
    rot = [s.rot_deg[s.phase == phase] for s in series]
    return stat(np.concatenate(pos or [[]])), stat(np.concatenate(rot or [[]]))


@dataclass(frozen=True, slots=True)
class OutageEnd:
    """A component's errors over the last `END_WINDOW_S` of one full outage."""

    component: str
    length_s: float
    start_s: float
    end_s: float
    pos_mm: np.ndarray
    rot_deg: np.ndarray

    @property
    def mean_pos_mm(self) -> float:
        return float(np.mean(self.pos_mm)) if self.pos_mm.size else float("nan")

    @property
    def mean_rot_deg(self) -> float:
        return float(np.mean(self.rot_deg)) if self.rot_deg.size else float("nan")


def outage_ends(
    series: ErrorSeries, outages: Sequence[Outage], window_s: float = END_WINDOW_S
) -> list[OutageEnd]:
    """The samples in [end - window, end) of each outage."""
    out = []
    for o in outages:
        m = (series.t_s >= o.end_s - window_s) & (series.t_s < o.end_s)
        out.append(
            OutageEnd(
                series.component,
                round(o.seconds, 3),
                o.start_s,
                o.end_s,
                series.pos_mm[m],
                series.rot_deg[m],
            )
        )
    return out


def outage_end_stats(ends: Sequence[OutageEnd], length_s: float) -> tuple[Stat, Stat]:
    """(position mm, orientation deg) pooled over the end windows of outages of one length."""
    sel = [e for e in ends if abs(e.length_s - length_s) < 1e-6]
    pos = np.concatenate([e.pos_mm for e in sel] or [[]])
    rot = np.concatenate([e.rot_deg for e in sel] or [[]])
    return stat(pos), stat(rot)


def nees(series: ErrorSeries) -> np.ndarray:
    """Normalised estimation error squared of each pose, e^T P^-1 e (6 dof)."""
    e = np.concatenate([series.err_rot_rad, series.err_pos_m], axis=1)
    if not len(e):
        return np.zeros(0)
    sol = np.linalg.solve(series.cov, e[:, :, None])[:, :, 0]
    return np.einsum("ni,ni->n", e, sol)


def in_band(values: np.ndarray, band: tuple[float, float] = NEES_BAND_6) -> float:
    """Fraction of NEES values inside the two-sided band (NaN when empty)."""
    v = np.asarray(values, float)
    if v.size == 0:
        return float("nan")
    return float(np.mean((v >= band[0]) & (v <= band[1])))
