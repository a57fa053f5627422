"""Precalibration accuracy: hybridd's solver against every OpenCV hand-eye method.

Median rotation (deg) and translation (mm) error of X = T_fixture_refrx over
200 trials of 10 stations each (rotations of 20-60 deg about random axes,
positions in a 0.5 m cube; `hybridd.calibration.synthetic`), three rows:

  (a) 0.1 deg / 0.1 mm on every pose;
  (b) laser 0.01 deg / 0.05 mm, magnetic 0.15 deg / 0.8 mm;
  (c) row (a) (the same stations and noise) with one station in ten given a
      gross 2-5 deg / 10-30 mm error on its magnetic pose.

hybridd is told the sensors' sigmas (that is what its weighting is for);
OpenCV is unweighted by design. Noise: a body-frame random rotation vector
and a parent-frame random translation per pose. Fixed seeds.

Usage: python bench/calibration.py [--trials 200]
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time

import numpy as np

from hybridd.calibration.errors import CalibrationError
from hybridd.calibration.handeye import calibrate
from hybridd.calibration.noise import SensorNoise
from hybridd.calibration.opencv import ALL_METHODS, opencv_X
from hybridd.calibration.synthetic import gross_error, perturb, random_stations
from hybridd.geometry.metrics import pose_error

N_STATIONS = 10
ROWS = {
    "a": ("0.1 deg / 0.1 mm every pose", SensorNoise(0.1, 0.1), SensorNoise(0.1, 0.1), False),
    "b": (
        "laser 0.01/0.05, magnetic 0.15/0.8",
        SensorNoise(0.01, 0.05),
        SensorNoise(0.15, 0.8),
        False,
    ),
    "c": ("(a) + 10% outlier stations", SensorNoise(0.1, 0.1), SensorNoise(0.1, 0.1), True),
}
GOAL_A = (0.072, 0.33)
OUTLIER_GOAL = 1.2  # row (c) within 20 % of row (a)


def run_row(key: str, trials: int, seed: int) -> dict[str, np.ndarray]:
    """Per method: (trials, 2) errors [deg, mm]; NaN where a method failed."""
    _, laser, magnetic, outliers = ROWS[key]
    rng = np.random.default_rng(seed)
    rng_outlier = np.random.default_rng(seed + 1)
    names = ["hybridd", *ALL_METHODS]
    errs = {m: np.full((trials, 2), np.nan) for m in names}
    for k in range(trials):
        st = random_stations(N_STATIONS, rng)
        T_bf = perturb(st.T_beacon_fixture, laser.rot_deg, laser.trans_mm, rng)
        T_tr = perturb(st.T_transmitter_refrx, magnetic.rot_deg, magnetic.trans_mm, rng)
        if outliers:
            i = int(rng_outlier.integers(N_STATIONS))
            T_tr[i] = gross_error(T_tr[i], rng_outlier)
        with contextlib.suppress(CalibrationError):
            X = calibrate(T_bf, T_tr, laser=laser, magnetic=magnetic).X_fixture_refrx
            errs["hybridd"][k] = pose_error(X, st.X_fixture_refrx)
        for m in ALL_METHODS:
            with contextlib.suppress(CalibrationError):  # a failed method counts as missing
                errs[m][k] = pose_error(opencv_X(T_bf, T_tr, m), st.X_fixture_refrx)
    return errs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    # rows (a) and (c) share stations and noise: (c) differs only by its outliers
    seeds = {"a": 1000, "b": 2000, "c": 1000}
    results = {key: run_row(key, args.trials, seeds[key]) for key in ROWS}
    names = list(results["a"])
    print(f"X error, median of {args.trials} trials, {N_STATIONS} stations: deg / mm")
    for k in ROWS:
        print(f"  ({k}) {ROWS[k][0]}")
    print(f"{'method':<12}" + "".join(f"{'(' + k + ') deg / mm':>26}" for k in ROWS))
    med = {k: {m: np.nanmedian(v, axis=0) for m, v in r.items()} for k, r in results.items()}
    for m in names:
        cells = []
        for k in ROWS:
            fails = int(np.isnan(results[k][m][:, 0]).sum())
            d, mm = med[k][m]
            cells.append(f"{d:.4f} / {mm:.3f}" + (f" ({fails} failed)" if fails else ""))
        print(f"{m:<12}" + "".join(f"{c:>26}" for c in cells))
    best = {
        k: all(med[k]["hybridd"][j] <= med[k][m][j] for m in names[1:] for j in (0, 1))
        for k in ROWS
    }
    a, c = med["a"]["hybridd"], med["c"]["hybridd"]
    goal_a = a[0] <= GOAL_A[0] and a[1] <= GOAL_A[1]
    goal_c = c[0] <= OUTLIER_GOAL * a[0] and c[1] <= OUTLIER_GOAL * a[1]
    print(
        f"summary: hybridd best in rows {''.join(k for k in ROWS if best[k]) or 'none'} of abc; "
        f"(a) {a[0]:.4f} deg / {a[1]:.3f} mm (goal {GOAL_A[0]} / {GOAL_A[1]}: "
        f"{'met' if goal_a else 'MISSED'}); (c)/(a) {c[0] / a[0]:.2f} / {c[1] / a[1]:.2f} "
        f"(goal <= {OUTLIER_GOAL}: {'met' if goal_c else 'MISSED'}); "
        f"{time.perf_counter() - t0:.0f} s"
    )
    return 0 if all(best.values()) and goal_a and goal_c else 1


if __name__ == "__main__":
    sys.exit(main())
