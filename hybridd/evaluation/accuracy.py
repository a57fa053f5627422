"""One seed of the accuracy benchmark: a session, every estimator on it, their errors.

`run_seed` emulates the default scenario in virtual time, replays its bytes
through the real decoders into a tracker per mode (the main estimator and
the baselines) and into the offline smoother, builds the oracle from the
truth, and returns each mode's
per-component `ErrorSeries` with the scenario's outages and the configured
accuracy limits. Results are plain data (picklable), so seeds can run in
worker processes; `pooled`, `ends` and `flags` gather them across seeds for
a group of components (the head; the hands).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from hybridd.emulator.scenario import Outage
from hybridd.evaluation.flags import FlagCase, flag_cases, flag_from_cov
from hybridd.evaluation.laser_baseline import baseline_errors, laser_fixes
from hybridd.evaluation.metrics import ErrorSeries, OutageEnd, errors_against_truth, outage_ends
from hybridd.evaluation.oracle import oracle_estimates, true_transmitter_estimates
from hybridd.evaluation.replay import (
    emulated_session,
    estimator_config_for_truth,
    replay,
    smoothed,
    tracker_for_truth,
)
from hybridd.evaluation.truth import (
    scenario_for,
    scenario_s,
    static_distortion,
    transmitter_sway_rad,
)
from hybridd.fusion.estimator import AccuracyLimit
from hybridd.fusion.observations import PoseEstimate

MODES = ("hybridd", "paper", "hold", "oracle")
TX_TRUTH = "tx-truth"  # not an estimator: components from the true transmitter, raw readings
# not live: the offline smoother on the whole session (replay --smooth), at the main mode's
# stamps only (it also has the head at every laser epoch, where poses are more accurate)
SMOOTHED = "smoothed"
# the main mode without the floor's surveyed distortion zones: what the survey changes
UNSURVEYED = "unsurveyed"


@dataclass(frozen=True, slots=True)
class ModeRun:
    mode: str
    series: dict[str, ErrorSeries]  # per published component
    wall_s: float  # replay (decode + tracker) or oracle build time


@dataclass(frozen=True, slots=True)
class SeedRun:
    seed: int
    seconds: float
    outages: tuple[Outage, ...]
    head: str
    components: tuple[str, ...]
    limits: dict[str, AccuracyLimit]
    runs: dict[str, ModeRun]
    capture_s: float
    floor: dict[str, tuple[np.ndarray, np.ndarray]]  # component: static distortion (mm, deg)
    laser_epochs_s: np.ndarray  # every laser cycle's epoch sent, scenario seconds
    # the head's laser-only reference (`hybridd.evaluation.laser_baseline`) at the main
    # mode's visible head poses: {"latency": ..., "none": ...} -> (pos mm, rot deg), NaN in
    # its first second
    head_laser_baseline: dict[str, tuple[np.ndarray, np.ndarray]]
    # at the main mode's partial-occlusion head poses: how many PTs were in sight, and the
    # transmitter's sway about its walking direction (deg, `truth.transmitter_sway_rad`)
    partial_pts: np.ndarray
    partial_sway_deg: np.ndarray
    # per component, at each of the main mode's poses: the emulated metal zone's weight
    # where the component truly is (`Scenario.metal_weight`)
    metal_weight: dict[str, np.ndarray]


def run_seed(
    seed: int,
    seconds: float = 120.0,
    modes: Sequence[str] = MODES,
    options: dict[str, object] | None = None,
    overrides: dict[str, object] | None = None,
    laser_baud: int = 115200,
) -> SeedRun:
    """Every mode on one emulated session; `options[mode]` goes to that baseline,
    `overrides` replace fields of the `EstimatorConfig` (tuning experiments), `laser_baud`
    is the controller's line speed (the default scenario's: 115200)."""
    t0 = time.perf_counter()
    session = emulated_session(seconds=seconds, seed=seed, laser_baud=laser_baud)
    capture_s = time.perf_counter() - t0
    header = session.header
    scenario = scenario_for(header)
    config = estimator_config_for_truth(header, **(overrides or {}))
    runs = {}
    head_published_s = np.zeros(0)  # the main mode's head poses: when each was published
    for mode in modes:
        t0 = time.perf_counter()
        if mode == "oracle":
            poses = oracle_estimates(session, scenario, config)
        else:
            opts = (options or {}).get(mode)
            published: list[int] = []
            poses = replay(session, tracker_for_truth(header, config, mode, opts), None, published)
            if mode == modes[0]:
                head_published_s = _head_published_s(poses, published, config.head_name, header)
        wall = time.perf_counter() - t0
        runs[mode] = ModeRun(mode, errors_against_truth(poses, scenario, header, config), wall)
    if config.distortion_zones and modes[0] == "hybridd":
        t0 = time.perf_counter()
        bare = replace(config, distortion_zones=())
        poses = replay(session, tracker_for_truth(header, bare))
        runs[UNSURVEYED] = ModeRun(
            UNSURVEYED,
            errors_against_truth(poses, scenario, header, bare),
            time.perf_counter() - t0,
        )
    t0 = time.perf_counter()
    poses = true_transmitter_estimates(session, scenario, config)
    runs[TX_TRUTH] = ModeRun(
        TX_TRUTH,
        errors_against_truth(poses, scenario, header, config),
        time.perf_counter() - t0,
    )
    t0 = time.perf_counter()
    poses = smoothed(session, config)
    main = runs[modes[0]].series
    runs[SMOOTHED] = ModeRun(
        SMOOTHED,
        {
            c: s.where(np.isin(s.t_s, main[c].t_s))
            for c, s in errors_against_truth(poses, scenario, header, config).items()
        },
        time.perf_counter() - t0,
    )
    comps = tuple(config.components.values())
    names = (config.head_name, *comps)
    limits = {n: config.limits.get(n, AccuracyLimit()) for n in names}
    floor = {}
    for a, n in config.components.items():  # at the visible-laser samples of the first mode
        s = runs[modes[0]].series[n]
        d_p, d_r = static_distortion(scenario, a, s.t_s[s.phase == "visible"])
        floor[n] = (1e3 * d_p, np.degrees(d_r))
    epochs = np.array([e["t_ns"] for e in session.capture.truth if e["type"] == "laser"])
    head = runs[modes[0]].series[config.head_name]
    visible = head.phase == "visible"
    stamps = head.t_s[visible]
    fixes = laser_fixes(session.capture.truth, header, scenario)
    variants = {"latency": head_published_s[visible], "none": None}
    head_laser_baseline = {
        key: (be.pos_mm, be.rot_deg)
        for key, be in baseline_errors(fixes, scenario, stamps, variants).items()
    }
    metal_weight = {
        n: scenario.metal_weight(scenario.body(runs[modes[0]].series[n].t_s)[f"rx{a}"][:, :3, 3])
        for a, n in config.components.items()
    }
    t_partial = head.t_s[head.phase == "partial"]
    partial_pts = np.sum(scenario.pt_status(t_partial) == "V", axis=1)
    partial_sway = np.degrees(transmitter_sway_rad(scenario, t_partial))
    return SeedRun(
        seed,
        seconds,
        scenario.outages,
        config.head_name,
        comps,
        limits,
        runs,
        capture_s,
        floor,
        scenario_s(epochs, header),
        head_laser_baseline,
        partial_pts,
        partial_sway,
        metal_weight,
    )


def _head_published_s(
    poses: Sequence[PoseEstimate], published_ns: Sequence[int], head: str, header: dict
) -> np.ndarray:
    """The head poses' publication times, scenario s, in the order of their error series
    (`errors_against_truth` sorts a component's poses by time stamp, stably)."""
    rows = sorted(
        ((p.t_ns, t) for p, t in zip(poses, published_ns, strict=True) if p.component == head),
        key=lambda row: row[0],
    )
    return scenario_s(np.array([t for _, t in rows], dtype=np.int64), header)


def group_names(run: SeedRun, group: str) -> tuple[str, ...]:
    """Group "head" is the fixture's component; "hands" every other component."""
    return (run.head,) if group == "head" else run.components


def at_laser_epoch(run: SeedRun, series: ErrorSeries, tol_s: float = 1e-5) -> np.ndarray:
    """Which poses are stamped at a laser epoch (the others lie between two epochs)."""
    ep = np.sort(run.laser_epochs_s)
    if not ep.size:
        return np.zeros(len(series.t_s), bool)
    k = np.clip(np.searchsorted(ep, series.t_s), 1, len(ep) - 1)
    d = np.minimum(np.abs(series.t_s - ep[k - 1]), np.abs(series.t_s - ep[k]))
    return d <= tol_s


def pooled(runs: Sequence[SeedRun], mode: str, group: str) -> list[ErrorSeries]:
    """A group's error series over every seed."""
    return [r.runs[mode].series[n] for r in runs for n in group_names(r, group)]


def ends(runs: Sequence[SeedRun], mode: str, group: str) -> list[OutageEnd]:
    """End-of-outage windows of a group over every seed."""
    return [
        e
        for r in runs
        for n in group_names(r, group)
        for e in outage_ends(r.runs[mode].series[n], r.outages)
    ]


def flagged_while_visible(runs: Sequence[SeedRun], mode: str) -> float:
    """Fraction of visible-laser poses (every component) published with the flag up."""
    ok = [
        r.runs[mode].series[n].accuracy_ok[r.runs[mode].series[n].phase == "visible"]
        for r in runs
        for n in (r.head, *r.components)
    ]
    v = np.concatenate(ok)
    return float(np.mean(~v)) if v.size else float("nan")


def flags(runs: Sequence[SeedRun], mode: str, limit: AccuracyLimit | None = None) -> list[FlagCase]:
    """Flag-timing cases of every outage and component over every seed.

    With `limit`, the flag is recomputed from the covariances for that limit
    (the estimator's rule), instead of the published `accuracy_ok`.
    """
    out = []
    for r in runs:
        for n in (r.head, *r.components):
            s = r.runs[mode].series[n]
            lim = limit or r.limits[n]
            flag = None if limit is None else flag_from_cov(s, limit)
            out.extend(flag_cases(s, r.outages, lim, flag))
    return out
