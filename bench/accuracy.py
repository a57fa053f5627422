"""Benchmark: pose accuracy of hybridd against the paper's scheme, "hold" and the oracle.

Offline, on the emulator's default scenario (virtual time, every byte on the
real wire format through the real decoders), for several seeds: RMS and
95th-percentile position (mm) and orientation (deg) errors of the head (the
fixture) and the hands, against the ground truth evaluated at each pose's
own time stamp (`hybridd.evaluation.metrics`), with the laser visible,
during partial occlusions, just after reacquisition (informative), and over
the last 50 ms of full outages of 0.5, 1, 2, 5 and 10 s (the timeline
repeats every 100 s: 120 s hold each length once and a second 0.5 s
outage); the head's NEES inside the two-sided 95 % band for 6 dof; the
accuracy flag's timing (`hybridd.evaluation.flags`). Goals (issue 4) are
printed next to the figures, PASS or FAIL. Beside them, not a goal: the
offline smoother (`hybridd replay --smooth`) on the same sessions, against
the live estimator, over whole outages as well as at their ends.

    .venv/bin/python bench/accuracy.py [--seeds 1 2 3] [--seconds 120] [--jobs 2]
                                       [--laser-baud 460800]

Defaults take about a minute on two cores (one worker process per seed).
The last line is a one-line summary.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from hybridd.emulator.scenario import DEFAULT_OUTAGES_S
from hybridd.evaluation.accuracy import (
    MODES,
    SMOOTHED,
    TX_TRUTH,
    UNSURVEYED,
    SeedRun,
    at_laser_epoch,
    ends,
    flagged_while_visible,
    flags,
    pooled,
    run_seed,
)
from hybridd.evaluation.flags import summarise
from hybridd.evaluation.metrics import NEES_BAND_6, Stat, in_band, nees, outage_end_stats, stat
from hybridd.evaluation.metrics import phase_stats as _phase_stats
from hybridd.fusion.estimator import AccuracyLimit
from hybridd.fusion.paper import PaperOptions

GROUPS = ("head", "hands")
VIS_GOAL = {"head": (0.5, 0.1), "hands": (1.5, 0.3)}  # RMS mm, deg
PARTIAL_FACTOR = 2.0
ORACLE_FACTOR, ORACLE_MM = 1.1, 1.0
NEES_GOAL = 0.90
FLAG_GOAL = 0.95
NEES_MEDIAN_6 = float(chi2.median(6))  # a consistent filter's: 5.35 (the mean is 6)
METAL_WEIGHT = 0.3
PROBE_LIMIT = AccuracyLimit(pos_m=0.005, rot_rad=math.radians(1.0))  # informative only


@dataclass(frozen=True, slots=True)
class Goal:
    name: str
    value: str
    target: str
    passed: bool


def phase_stats(runs: Sequence[SeedRun], mode: str, group: str, phase: str) -> tuple[Stat, Stat]:
    return _phase_stats(pooled(runs, mode, group), phase)


def end_stats(runs: Sequence[SeedRun], mode: str, group: str, length: float) -> tuple[Stat, Stat]:
    return outage_end_stats(ends(runs, mode, group), length)


def fmt(x: float, digits: int) -> str:
    return "    -" if not math.isfinite(x) else f"{x:{digits + 4}.{digits}f}"


def print_table(runs: Sequence[SeedRun]) -> None:
    head = f"{'':29s}" + "".join(f"{m:>18s}" for m in MODES)
    sub = f"{'phase':11s}{'group':7s}{'error':11s}" + "      RMS      p95" * len(MODES)
    print(head)
    print(sub)
    rows: list[tuple[str, callable]] = [
        (p, lambda m, g, p=p: phase_stats(runs, m, g, p))
        for p in ("visible", "partial", "reacquire")
    ]
    rows += [
        (f"end {L:g} s", lambda m, g, L=L: end_stats(runs, m, g, L)) for L in DEFAULT_OUTAGES_S
    ]
    for label, fn in rows:
        for g in GROUPS:
            stats = {m: fn(m, g) for m in MODES}
            for q, unit, digits in ((0, "pos mm", 2), (1, "rot deg", 3)):
                cells = "".join(
                    f"{fmt(stats[m][q].rms, digits):>9s}{fmt(stats[m][q].p95, digits):>9s}"
                    for m in MODES
                )
                first = label if (g == "head" and q == 0) else ""
                print(f"{first:11s}{g if q == 0 else '':7s}{unit:11s}{cells}")
    fp, fr = hands_distortion(runs)
    print(
        f"(floor for hands with the laser visible: their readings' static distortion, "
        f"RMS {fp:.2f} mm / {fr:.3f} deg, "
        "which no estimator can see; the oracle's readings are free of it)"
    )
    tp, tr = phase_stats(runs, TX_TRUTH, "hands", "visible")
    print(
        f"(hands from the TRUE transmitter pose and the raw readings, laser visible: "
        f"{tp.rms:.2f} mm / {tr.rms:.3f} deg RMS: the rest of hybridd's hand error is its "
        "transmitter estimate's)"
    )
    parts = []
    for r in runs:
        s = r.runs["hybridd"].series[r.head]
        at = at_laser_epoch(r, s)
        vis = s.phase == "visible"
        parts.append((s.where(vis & at), s.where(vis & ~at)))
    a_p, a_r = _phase_stats([a for a, _ in parts], "visible")
    b_p, b_r = _phase_stats([b for _, b in parts], "visible")
    print(
        f"(hybridd head, laser visible: stamped at a laser epoch {a_p.rms:.2f} mm / "
        f"{a_r.rms:.3f} deg (n {a_p.n}), between epochs {b_p.rms:.2f} mm / {b_r.rms:.3f} deg "
        f"(n {b_p.n}))"
    )
    lb = head_laser_baseline(runs)
    print(
        f"(head, laser visible, on the same stamps (n {lb['n']}; the reference's first second "
        f"left out): hybridd {lb['hybridd'][0]:.2f} mm / {lb['hybridd'][1]:.3f} deg; a "
        f"laser-only constant-acceleration Kalman filter tuned with the truth, with the cycles "
        f"that had arrived {lb['latency'][0]:.2f} mm / {lb['latency'][1]:.3f} deg, had the "
        f"laser no latency {lb['none'][0]:.2f} mm / {lb['none'][1]:.3f} deg)"
    )
    ps = partial_split(runs)
    print(
        "(hybridd head, partial occlusion: "
        + ", ".join(
            f"{k} PT{'s' if k > 1 else ''} in sight {p:.2f} mm / {r:.3f} deg (n {n})"
            for k, (p, r, n) in sorted(ps["by_pts"].items())
        )
        + f"; with one PT the rotation about it is pinned only by the transmitter's "
        f"orientation relative to its walk, whose sway there is {ps['sway_deg']:.3f} deg RMS)"
    )
    n = {p: phase_stats(runs, "hybridd", "head", p)[0].n for p in ("visible", "partial")}
    n_end = sum(e.pos_mm.size for e in ends(runs, "hybridd", "head"))
    print(
        f"(hybridd head samples: visible {n['visible']}, partial {n['partial']}, "
        f"outage-end windows {n_end}; 'reacquire' = first 100 ms after any PT was hidden; "
        "oracle and paper use eq. (6) during partial occlusions, where the worker walks)"
    )


def hands_distortion(runs: Sequence[SeedRun]) -> tuple[float, float]:
    """RMS (mm, deg) of the hands' static distortion at their visible-laser poses."""
    fp = np.concatenate([d for r in runs for d, _ in r.floor.values()])
    fr = np.concatenate([d for r in runs for _, d in r.floor.values()])
    return stat(fp).rms, stat(fr).rms


def head_laser_baseline(runs: Sequence[SeedRun]) -> dict:
    """RMS (mm, deg) of the head's laser-only reference, with and without the laser's
    latency, and of hybridd's head, all on the same visible stamps (those where both
    references are past their first second)."""
    parts: dict[str, tuple[list, list]] = {k: ([], []) for k in ("latency", "none", "hybridd")}
    for r in runs:
        s = r.runs["hybridd"].series[r.head]
        s = s.where(s.phase == "visible")
        base = r.head_laser_baseline
        ok = np.isfinite(base["latency"][0]) & np.isfinite(base["none"][0])
        for key, (pos, rot) in (*base.items(), ("hybridd", (s.pos_mm, s.rot_deg))):
            parts[key][0].append(pos[ok])
            parts[key][1].append(rot[ok])
    out: dict = {
        k: (stat(np.concatenate(p)).rms, stat(np.concatenate(q)).rms) for k, (p, q) in parts.items()
    }
    out["n"] = sum(len(v) for v in parts["hybridd"][0])
    return out


def partial_split(runs: Sequence[SeedRun]) -> dict:
    """hybridd's head in partial occlusions by PTs in sight (RMS mm, deg, n), and the
    transmitter's sway RMS (deg) where one PT is in sight."""
    pos, rot, pts, sway = [], [], [], []
    for r in runs:
        s = r.runs["hybridd"].series[r.head]
        s = s.where(s.phase == "partial")
        pos.append(s.pos_mm)
        rot.append(s.rot_deg)
        pts.append(r.partial_pts)
        sway.append(r.partial_sway_deg)
    pos, rot, pts, sway = (np.concatenate(v) for v in (pos, rot, pts, sway))
    by_pts = {
        int(k): (stat(pos[pts == k]).rms, stat(rot[pts == k]).rms, int(np.sum(pts == k)))
        for k in np.unique(pts)
    }
    return {"by_pts": by_pts, "sway_deg": stat(sway[pts == 1]).rms}


def head_nees_values(runs: Sequence[SeedRun], mode: str, phase: str | None = None) -> np.ndarray:
    vals = []
    for s in pooled(runs, mode, "head"):
        v = nees(s)
        vals.append(v if phase is None else v[s.phase == phase])
    return np.concatenate(vals)


def head_nees(runs: Sequence[SeedRun], mode: str, phase: str | None = None) -> float:
    return in_band(head_nees_values(runs, mode, phase))


def print_consistency(runs: Sequence[SeedRun]) -> None:
    lo, hi = NEES_BAND_6
    print(f"\nhead NEES inside [{lo:.3f}, {hi:.2f}] (6 dof, two-sided 95 %):")
    for m in MODES[:-1]:
        parts = " ".join(
            f"{p} {head_nees(runs, m, p) * 100:5.1f}%" for p in ("visible", "partial", "outage")
        )
        v = head_nees_values(runs, m)
        print(
            f"  {m:8s} all {in_band(v) * 100:5.1f}% (below {np.mean(v < lo) * 100:4.1f}%, "
            f"above {np.mean(v > hi) * 100:4.1f}%, median {np.median(v):5.2f}, "
            f"consistent {NEES_MEDIAN_6:.2f})   "
            f"{parts}"
        )
    lim = runs[0].limits[runs[0].head]
    print(
        f"\naccuracy flag vs true error crossing the limit, per outage and component "
        f"(configured limit {lim.pos_m * 1e3:g} mm / {math.degrees(lim.rot_rad):g} deg; "
        "success = flagged <= 100 ms after the crossing, or neither):"
    )
    for m in MODES[:-1]:
        s = summarise(flags(runs, m))
        print(
            f"  {m:8s} {s.describe()}  median delay {s.median_delay_s * 1e3:+.0f} ms; "
            f"flag up while visible {flagged_while_visible(runs, m) * 100:.1f}% of poses"
        )
    cases = flags(runs, "hybridd")
    by_len = " ".join(
        f"{L:g} s: "
        + "/".join(
            str(sum(c.outcome == k for c in cases if abs(c.outage_s - L) < 1e-6))
            for k in ("hit", "late", "miss")
        )
        for L in DEFAULT_OUTAGES_S
    )
    print(f"  hybridd by outage length, hit/late/miss: {by_len}")
    print(
        f"  informative, flags recomputed from the covariances for "
        f"{PROBE_LIMIT.pos_m * 1e3:g} mm / {math.degrees(PROBE_LIMIT.rot_rad):g} deg:"
    )
    for m in MODES[:-1]:
        s = summarise(flags(runs, m, PROBE_LIMIT))
        print(f"  {m:8s} {s.describe()}  median delay {s.median_delay_s * 1e3:+.0f} ms")


def print_metal_zone(runs: Sequence[SeedRun]) -> None:
    """Informative: the hands where the emulated press bends the field (its weight over
    `METAL_WEIGHT` at the hand), laser in sight, with the floor's distortion zone surveyed
    in its configuration and without: does their covariance say their error there?"""
    print(
        f"\nhands in the metal zone (its bias over {METAL_WEIGHT:g} of its peak at the hand, "
        "laser in sight):"
    )
    for mode, label in (("hybridd", "zone surveyed"), (UNSURVEYED, "not surveyed")):
        if mode not in runs[0].runs:
            continue
        err, pred, over, flagged = [], [], 0, 0
        for r in runs:
            for c in r.components:
                s = r.runs[mode].series[c]
                m = (s.phase == "visible") & (r.metal_weight[c] > METAL_WEIGHT)
                e_mm = s.pos_mm[m]
                err.append(e_mm)
                pred.append(1e3 * np.sqrt(np.trace(s.cov[m][:, 3:, 3:], axis1=1, axis2=2)))
                beyond = e_mm > r.limits[c].pos_m * 1e3
                over += int(beyond.sum())
                flagged += int((~s.accuracy_ok[m][beyond]).sum())
        e, p = np.concatenate(err), np.concatenate(pred)
        print(
            f"  {label:14s} error RMS {np.sqrt(np.mean(e**2)):5.1f} mm, predicted RMS "
            f"{np.sqrt(np.mean(p**2)):5.1f} mm (n {len(e)}); {over} poses over the limit, "
            f"{flagged} of them flagged ({100 * flagged / max(over, 1):.0f} %)"
        )


def print_smoother(runs: Sequence[SeedRun]) -> None:
    """The offline smoother against the live estimator: RMS over each phase and at the
    outages' ends, and the head's NEES."""
    print(
        "\noffline smoother (hybridd replay --smooth: forward and backward passes fused), "
        "the same sessions; RMS, live -> smoothed:"
    )
    phases = ("visible", "partial", "outage")
    rows = [(p, lambda m, g, p=p: phase_stats(runs, m, g, p)) for p in phases]
    rows += [(f"end {L:g} s", lambda m, g, L=L: end_stats(runs, m, g, L)) for L in (1.0, 10.0)]
    for label, fn in rows:
        cells = []
        for g in GROUPS:
            (lp, lr), (sp, sr) = fn("hybridd", g), fn(SMOOTHED, g)
            pos = f"{lp.rms:6.2f} -> {sp.rms:5.2f} mm"
            cells.append(f"{g} {pos} {lr.rms:6.3f} -> {sr.rms:5.3f} deg")
        print(f"  {label:9s} " + "   ".join(cells))
    v = head_nees_values(runs, SMOOTHED)
    print(
        f"  head NEES in band {in_band(v) * 100:.1f}% (median {np.median(v):.2f}, consistent "
        f"{NEES_MEDIAN_6:.2f})"
    )


def goals(runs: Sequence[SeedRun]) -> list[Goal]:
    out = []
    vis = {g: phase_stats(runs, "hybridd", g, "visible") for g in GROUPS}
    lb = head_laser_baseline(runs)
    hand_p, hand_r = hands_distortion(runs)
    floors = {
        ("hands", 0): f"; static distortion floor {hand_p:.2f}",
        ("hands", 1): f"; static distortion floor {hand_r:.3f}",
        ("head", 0): f"; same stamps: hybridd {lb['hybridd'][0]:.2f}, laser-only reference "
        f"{lb['latency'][0]:.2f}, {lb['none'][0]:.2f} unlagged",
        ("head", 1): f"; same stamps: hybridd {lb['hybridd'][1]:.3f}, laser-only reference "
        f"{lb['latency'][1]:.3f}, {lb['none'][1]:.3f} unlagged",
    }
    for g in GROUPS:
        gp, gr = VIS_GOAL[g]
        p, r = vis[g]
        fp, fr = floors.get((g, 0), ""), floors.get((g, 1), "")
        out.append(Goal(f"visible {g} pos", f"{p.rms:.2f} mm", f"<= {gp} mm{fp}", p.rms <= gp))
        out.append(Goal(f"visible {g} rot", f"{r.rms:.3f} deg", f"<= {gr} deg{fr}", r.rms <= gr))
    sway = f"; transmitter sway where one PT is seen {partial_split(runs)['sway_deg']:.2f} deg"
    for g in GROUPS:
        p, r = phase_stats(runs, "hybridd", g, "partial")
        vp, vr = vis[g]
        out.append(
            Goal(
                f"partial {g} pos",
                f"{p.rms:.2f} mm",
                f"<= {PARTIAL_FACTOR:g} x {vp.rms:.2f}",
                p.rms <= PARTIAL_FACTOR * vp.rms,
            )
        )
        out.append(
            Goal(
                f"partial {g} rot",
                f"{r.rms:.3f} deg",
                f"<= {PARTIAL_FACTOR:g} x {vr.rms:.3f}{sway if g == 'head' else ''}",
                r.rms <= PARTIAL_FACTOR * vr.rms,
            )
        )
    for L in DEFAULT_OUTAGES_S:
        s = {(m, g): end_stats(runs, m, g, L) for m in MODES for g in GROUPS}
        for other in ("paper", "hold"):
            ok = all(s["hybridd", g][q].rms < s[other, g][q].rms for g in GROUPS for q in (0, 1))
            val = ", ".join(
                f"{g} {s['hybridd', g][0].rms:.1f}/{s[other, g][0].rms:.1f} mm "
                f"{s['hybridd', g][1].rms:.2f}/{s[other, g][1].rms:.2f} deg"
                for g in GROUPS
            )
            out.append(Goal(f"outage {L:g} s beats {other}", val, "lower pos & rot RMS", ok))
        bound = {g: ORACLE_FACTOR * s["oracle", g][0].rms + ORACLE_MM for g in GROUPS}
        ok = all(s["hybridd", g][0].rms <= bound[g] for g in GROUPS)
        val = ", ".join(f"{g} {s['hybridd', g][0].rms:.1f} mm vs {bound[g]:.1f}" for g in GROUPS)
        out.append(
            Goal(f"outage {L:g} s vs oracle", val, f"<= {ORACLE_FACTOR} x oracle + 1 mm", ok)
        )
    frac = head_nees(runs, "hybridd")
    out.append(Goal("head NEES in band", f"{frac * 100:.1f}%", ">= 90%", frac >= NEES_GOAL))
    fs = summarise(flags(runs, "hybridd"))
    out.append(Goal("flag within 100 ms", fs.describe(), ">= 95%", fs.success_rate >= FLAG_GOAL))
    return out


def summary_line(runs: Sequence[SeedRun], gl: list[Goal]) -> str:
    vp, vr = phase_stats(runs, "hybridd", "head", "visible")
    hp, hr = phase_stats(runs, "hybridd", "hands", "visible")
    pp, _ = phase_stats(runs, "hybridd", "head", "partial")
    e10, _ = end_stats(runs, "hybridd", "head", 10.0)
    o10, _ = end_stats(runs, "oracle", "head", 10.0)
    by = {g.name: g.passed for g in gl}

    def pf(*names: str) -> str:
        return "PASS" if all(by[n] for n in names) else "FAIL"

    outage_ok = sum(g.passed for g in gl if g.name.startswith("outage"))
    outage_n = sum(g.name.startswith("outage") for g in gl)
    nees_g = next(g for g in gl if g.name == "head NEES in band")
    flag_rate = summarise(flags(runs, "hybridd")).success_rate
    return (
        f"accuracy: head vis {vp.rms:.2f} mm/{vr.rms:.3f} deg (goal 0.5/0.1 "
        f"{pf('visible head pos', 'visible head rot')}), hands vis {hp.rms:.2f} mm/"
        f"{hr.rms:.3f} deg (goal 1.5/0.3 {pf('visible hands pos', 'visible hands rot')}), "
        f"head partial {pp.rms:.2f} mm ({pf('partial head pos', 'partial head rot')}), "
        f"10 s outage end head {e10.rms:.1f} mm vs oracle {o10.rms:.1f}, "
        f"outage goals {outage_ok}/{outage_n}, NEES {nees_g.value} "
        f"({'PASS' if nees_g.passed else 'FAIL'}), flag {flag_rate * 100:.0f}% "
        f"({pf('flag within 100 ms')}); {sum(g.passed for g in gl)} of {len(gl)} goals met"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--seconds", type=float, default=120.0)
    parser.add_argument("--jobs", type=int, default=2, help="worker processes (seeds in parallel)")
    parser.add_argument(
        "--paper-los-scale",
        type=float,
        default=PaperOptions().los_noise_scale,
        help="the paper scheme's measurement-noise sigma factor during a LOS violation",
    )
    parser.add_argument(
        "--laser-baud",
        type=int,
        default=115200,
        choices=(115200, 230400, 460800),
        help="the laser controller's line speed (a sentence's wire time is the head's lag)",
    )
    args = parser.parse_args()
    options = {"paper": PaperOptions(los_noise_scale=args.paper_los_scale)}
    job = (args.seconds, MODES, options, None, args.laser_baud)
    t0 = time.perf_counter()
    if args.jobs > 1 and len(args.seeds) > 1:
        with ProcessPoolExecutor(min(args.jobs, len(args.seeds))) as pool:
            futures = [pool.submit(run_seed, s, *job) for s in args.seeds]
            runs = [f.result() for f in futures]
    else:
        runs = [run_seed(s, *job) for s in args.seeds]
    wall = time.perf_counter() - t0
    seeds = " ".join(str(s) for s in args.seeds)
    print(
        f"default scenario, {args.seconds:g} s, seeds {seeds}; errors against the truth at each "
        f"pose's time stamp; paper LOS noise scale {args.paper_los_scale:g}; laser at "
        f"{args.laser_baud} baud\n"
    )
    print_table(runs)
    print_consistency(runs)
    print_metal_zone(runs)
    print_smoother(runs)
    gl = goals(runs)
    print("\ngoals (hybridd):")
    for g in gl:
        print(f"  {'PASS' if g.passed else 'FAIL'}  {g.name:26s} {g.value}  (goal {g.target})")
    sim_s = args.seconds * len(runs)
    times = " ".join(f"{m} {sim_s / sum(r.runs[m].wall_s for r in runs):.0f}x" for m in MODES[:-1])
    print(
        f"\nspeed: replay (decode + tracker) vs real time: {times}; "
        f"capture {sum(r.capture_s for r in runs):.1f} s; wall {wall:.1f} s on {args.jobs} jobs"
    )
    print(summary_line(runs, gl))


if __name__ == "__main__":
    main()
