"""Benchmark: the estimator's cost per measurement, and a one-object replay's speed.

A 60 s session of the emulator's default scenario (one worker: laser and
three magnetic receivers) is captured in virtual time, then replayed through
the real decoders into the tracker:

- per measurement: every `observe()` call of the object's estimator timed
  with `time.perf_counter_ns`, laser cycles and magnetic readings apart
  (the reference receiver and the components also apart) and together,
  median and 99th percentile in µs;
- the estimator's compiled kernels are loaded first (`kernels.warm_up`),
  as the daemon does before it opens its ports, and their load time printed;
- whole replay: decode + clock mapping + estimator for the 60 s, as a
  multiple of real time (median of `--runs` untimed replays), with the
  decoders alone for comparison.

Goals (issue 4): median at most 50 µs per measurement, replay at least 100x
real time.

    .venv/bin/python bench/fusion_speed.py [--seconds 60] [--seed 1] [--mode hybridd] [--runs 3]

The last line is a one-line summary.
"""

from __future__ import annotations

import argparse
import heapq
import time

import numpy as np

from hybridd.drivers import make_driver
from hybridd.evaluation.replay import (
    Session,
    emulated_session,
    estimator_config_for_truth,
    replay,
    tracker_for_truth,
)
from hybridd.fusion import kernels
from hybridd.fusion.observations import LaserObservation, Observation, PoseEstimate

MEDIAN_GOAL_US = 50.0
SPEED_GOAL = 100.0


class TimedEstimator:
    """Wraps an estimator; records the cost of every `observe()` by kind of observation."""

    def __init__(self, inner: object, reference_address: int) -> None:
        self.inner = inner
        self.ref = reference_address
        self.ns: dict[str, list[int]] = {"laser": [], "reference": [], "component": []}

    def observe(self, obs: Observation) -> list[PoseEstimate]:
        t0 = time.perf_counter_ns()
        out = self.inner.observe(obs)  # type: ignore[attr-defined]
        dt = time.perf_counter_ns() - t0
        if isinstance(obs, LaserObservation):
            kind = "laser"
        else:
            kind = "reference" if obs.address == self.ref else "component"
        self.ns[kind].append(dt)
        return out


def per_measurement(session: Session, mode: str) -> dict[str, np.ndarray]:
    cfg = estimator_config_for_truth(session.header)
    tracker = tracker_for_truth(session.header, cfg, mode)
    timed = {n: TimedEstimator(e, cfg.reference_address) for n, e in tracker.estimators.items()}
    for n, t in timed.items():
        tracker.set_estimator(n, t)  # type: ignore[arg-type]
    replay(session, tracker)
    (t,) = timed.values()
    us = {k: np.array(v, float) / 1e3 for k, v in t.ns.items()}
    us["magnetic"] = np.concatenate([us["reference"], us["component"]])
    us["all"] = np.concatenate([us["laser"], us["magnetic"]])
    return us


def replay_wall_s(session: Session, mode: str, runs: int) -> float:
    cfg = estimator_config_for_truth(session.header)
    walls = []
    for _ in range(runs):
        tracker = tracker_for_truth(session.header, cfg, mode)
        t0 = time.perf_counter()
        replay(session, tracker)
        walls.append(time.perf_counter() - t0)
    return float(np.median(walls))


def decode_wall_s(session: Session, runs: int) -> float:
    """The decoders alone over the same chunks, in the same merged order."""
    walls = []
    for _ in range(runs):
        decoders = {n: make_driver(o).decoder for n, o in session.driver_options.items()}
        streams = [[(t, n, d) for t, d in ch] for n, ch in session.capture.chunks.items()]
        t0 = time.perf_counter()
        for t, name, data in heapq.merge(*streams):
            dec = decoders[name]
            dec.receive_data(data, t)
            dec.drain()
        walls.append(time.perf_counter() - t0)
    return float(np.median(walls))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--mode", default="hybridd", choices=["hybridd", "paper", "hold"])
    parser.add_argument("--runs", type=int, default=3)
    args = parser.parse_args()

    load_s = kernels.warm_up()  # compiled kernels loaded (or compiled) before timing
    session = emulated_session(seconds=args.seconds, seed=args.seed)
    us = per_measurement(session, args.mode)
    print(f"{args.mode} estimator, {args.seconds:g} s one-object replay, seed {args.seed}")
    print(f"compiled kernels ready in {load_s:.2f} s (from numba's cache; ~20 s when cold)")
    print(f"{'observations':14s}{'count':>8s}{'median us':>11s}{'p99 us':>9s}{'mean us':>9s}")
    for kind in ("laser", "reference", "component", "magnetic", "all"):
        v = us[kind]
        print(
            f"{kind:14s}{len(v):8d}{np.median(v):11.1f}{np.percentile(v, 99):9.1f}{v.mean():9.1f}"
        )
    wall = replay_wall_s(session, args.mode, args.runs)
    dec = decode_wall_s(session, args.runs)
    est_s = us["all"].sum() / 1e6
    speed = args.seconds / wall
    print(
        f"replay {wall:.2f} s for {args.seconds:g} s: {speed:.0f}x real time "
        f"(decoders alone {dec:.2f} s; estimator {est_s:.2f} s of the timed run; "
        f"median of {args.runs})"
    )
    med = float(np.median(us["all"]))
    ok_med, ok_speed = med <= MEDIAN_GOAL_US, speed >= SPEED_GOAL
    print(
        f"fusion speed: median {med:.1f} us/measurement (laser {np.median(us['laser']):.0f}, "
        f"magnetic {np.median(us['magnetic']):.0f}; p99 {np.percentile(us['all'], 99):.0f}) "
        f"goal <= {MEDIAN_GOAL_US:g} {'PASS' if ok_med else 'FAIL'}; replay {speed:.0f}x real "
        f"time goal >= {SPEED_GOAL:g}x {'PASS' if ok_speed else 'FAIL'}"
    )


if __name__ == "__main__":
    main()
