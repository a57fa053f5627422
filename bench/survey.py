"""Benchmark: does a survey's zone make the hands' accuracy flags right near the press?

Per seed, two emulated sessions in virtual time:

1. the survey (`Scenario("survey")`: the transmitter on a stand at four places
   beside the emulated press, the fixture carried round it, 120 s), fitted by
   `hybridd.calibration.survey` as `hybridd survey` fits a capture: the
   zone's centre, falloff and peaks against the emulator's truth;
2. the default scenario's worker walking past the press, replayed three times
   with the floor's configuration: the zone as surveyed here, the true zone,
   and no zone. Where the press bends the field (its weight over 0.3 at the
   hand) with the laser in sight: the hands' error RMS, what their covariance
   predicts, and of the poses over their limit, how many are flagged.

    .venv/bin/python bench/survey.py [--seeds 1 2 3] [--seconds 120]

About 40 s a seed. The last line is a one-line summary.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import replace

import numpy as np

from hybridd.calibration.survey import readings_in_sight, stands_of, survey
from hybridd.config.emulated import emulated_distortion_zone
from hybridd.config.model import DistortionZone
from hybridd.config.specs import distortion_zone
from hybridd.evaluation.metrics import errors_against_truth
from hybridd.evaluation.replay import (
    emulated_session,
    estimator_config_for_truth,
    observations,
    replay,
    tracker_for_truth,
)
from hybridd.evaluation.truth import scenario_for
from hybridd.fusion.estimator import AccuracyLimit
from hybridd.fusion.kernels import warm_up

METAL_WEIGHT = 0.3  # as bench/accuracy.py: the press's bend over this share of its peak


def hands_near_press(session, config) -> tuple[float, float, int, int]:
    """(error RMS mm, predicted RMS mm, poses over the limit, of them flagged) of the hands
    where the press bends the field, laser in sight."""
    header = session.header
    scenario = scenario_for(header)
    series = errors_against_truth(replay(session, tracker_for_truth(header, config)),
                                  scenario, header, config)  # fmt: skip
    err, pred, over, flagged = [], [], 0, 0
    for a, name in config.components.items():
        s = series[name]
        w = scenario.metal_weight(scenario.body(s.t_s)[f"rx{a}"][:, :3, 3])
        m = (s.phase == "visible") & (w > METAL_WEIGHT)
        err.append(s.pos_mm[m])
        pred.append(1e3 * np.sqrt(np.trace(s.cov[m][:, 3:, 3:], axis1=1, axis2=2)))
        beyond = s.pos_mm[m] > config.limits.get(name, AccuracyLimit()).pos_m * 1e3
        over += int(beyond.sum())
        flagged += int((~s.accuracy_ok[m][beyond]).sum())
    e, p = np.concatenate(err), np.concatenate(pred)
    return float(np.sqrt(np.mean(e**2))), float(np.sqrt(np.mean(p**2))), over, flagged


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--seconds", type=float, default=120.0)
    args = ap.parse_args()
    warm_up()
    true = emulated_distortion_zone()
    print(f"the emulated press: centre {true['centre_m']} m, sigma {true['sigma_m']} m, peak "
          f"{true['pos_mm']:g} mm / {true['rot_deg']:g} deg")  # fmt: skip
    centre_off, sigma_ratio, pos_ratio, rot_ratio = [], [], [], []
    flags: dict[str, list[tuple[int, int]]] = {"surveyed": [], "true zone": [], "none": []}
    for seed in args.seeds:
        survey_session = emulated_session(seconds=args.seconds, seed=seed, scenario="survey")
        cfg = estimator_config_for_truth(survey_session.header)
        readings, stands = stands_of([readings_in_sight(observations(survey_session, cfg), cfg)])
        fit = survey(readings, stands)
        if not fit.zones:
            print(f"seed {seed}: no zone found ({'; '.join(fit.rejected)})")
            continue
        z = max(fit.zones, key=lambda z: z.pos_mm)
        centre_off.append(math.dist(z.centre_m, true["centre_m"]))
        sigma_ratio.append(z.sigma_m / true["sigma_m"])
        pos_ratio.append(z.pos_mm / true["pos_mm"])
        rot_ratio.append(z.rot_deg / true["rot_deg"])
        print(f"seed {seed}: {len(fit.zones)} zone(s) from {len(stands)} stands; the largest at "
              f"{np.round(z.centre_m, 2).tolist()} m ({centre_off[-1]:.2f} m off), sigma "
              f"{z.sigma_m:.2f} m, peak {z.pos_mm:.1f} mm / {z.rot_deg:.2f} deg")  # fmt: skip
        walk = emulated_session(seconds=args.seconds, seed=seed)
        base = estimator_config_for_truth(walk.header)
        surveyed = tuple(distortion_zone(DistortionZone(**t.table())) for t in fit.zones)
        for label, zones in (("surveyed", surveyed), ("true zone", base.distortion_zones),
                             ("none", ())):  # fmt: skip
            e, p, over, flagged = hands_near_press(walk, replace(base, distortion_zones=zones))
            flags[label].append((over, flagged))
            print(f"  hands by the press, {label:9s}: error {e:5.1f} mm RMS, predicted "
                  f"{p:5.1f} mm; {flagged} of {over} poses over the limit flagged")  # fmt: skip
    if not centre_off:
        print("survey: no zone found on any seed")
        return
    share = {k: 100 * sum(f for _, f in v) / max(sum(o for o, _ in v), 1) for k, v in flags.items()}
    print(f"medians over {len(centre_off)} seeds: centre {np.median(centre_off):.2f} m off, "
          f"sigma x{np.median(sigma_ratio):.2f}, peak x{np.median(pos_ratio):.2f} (position) "
          f"x{np.median(rot_ratio):.2f} (rotation) of the truth")  # fmt: skip
    print(f"survey: centre {np.median(centre_off):.2f} m off, peak x{np.median(pos_ratio):.2f} / "
          f"x{np.median(rot_ratio):.2f}; hands over their limit by the press flagged "
          f"{share['surveyed']:.0f} % surveyed, {share['true zone']:.0f} % with the true zone, "
          f"{share['none']:.0f} % without")  # fmt: skip


if __name__ == "__main__":
    main()
