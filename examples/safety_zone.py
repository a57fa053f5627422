"""A robot cell's speed-and-separation monitor on hybridd's poses (an illustration only).

A robot stands at `--robot X Y` (world frame, m) and reaches `--reach R` m
around its vertical axis. Every tracked component of every object on the
site (heads, hands, a forklift) is held against it: its horizontal distance
from that axis, less the reach, less `--k` times its predicted position error
in the direction of the robot (from the covariance every pose carries), is
its clearance. The cell is

- STOP when any clearance is below 0;
- SLOW when any is below `--slow-margin`, when no pose at all has come for
  `--max-age-ms` (the tracker gone quiet), or when a pose within `--watch`
  m of the reach cannot be trusted: its accuracy flag is down, its source is
  `stale`, or it is older than `--max-age-ms` (a tracker gone quiet must not
  read as clear);
- CLEAR otherwise.

A state goes up at once and comes down only once the lower one has held for
`--hold-s` (0.5 s), so a hand flickering over its limit keeps the cell slow
instead of toggling it. It prints one line each time the state changes,
naming the component that decided it. This is what an honest covariance is
for: while a worker bends out of the laser's sight the poses are bridged,
their error grows, and the cell slows before it needs to stop. It is not a
safety function (those need certified sensors and logic); it shows how a
robot consumer reads the payload. Needs only `eclipse-zenoh`; the payloads
are read by `consumer.py` beside it. Ages are taken on UTC (`t_utc_ns`
against this host's clock), so the monitor may run on another host kept in
time by NTP.

    python examples/safety_zone.py --connect tcp/127.0.0.1:7447 --robot 20 5 --reach 1.2
    hybridd demo --listen tcp/127.0.0.1:7447    # in another terminal
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass

from consumer import add_zenoh_args, decode, zenoh_config

CLEAR, SLOW, STOP = "CLEAR", "SLOW", "STOP"
_STATES = (CLEAR, SLOW, STOP)
_RANK = {name: rank for rank, name in enumerate(_STATES)}


@dataclass(frozen=True)
class Cell:
    """The robot's axis (x, y), its reach, and how cautious the monitor is."""

    x_m: float
    y_m: float
    reach_m: float
    slow_margin_m: float = 0.5
    k: float = 3.0  # standard deviations of position error kept clear
    max_age_ms: float = 100.0
    watch_m: float = 3.0  # poses nearer the reach than this must be fresh and trusted


def clearance_m(pose: dict, cell: Cell) -> tuple[float, float]:
    """(clearance, distance beyond the reach): the horizontal distance from the robot's
    reach, less `k` standard deviations of the pose's position error along the line to
    the robot; and without them."""
    px, py = pose["pos_m"][0] - cell.x_m, pose["pos_m"][1] - cell.y_m
    d = math.hypot(px, py)
    cov = pose["cov"]  # 6x6 row by row: rotation rows 0-2, position rows 3-5
    if d > 0:
        ux, uy = px / d, py / d
    else:  # on the axis: any direction is towards it; take the worse of x and y
        ux, uy = (1.0, 0.0) if cov[21] >= cov[28] else (0.0, 1.0)
    var = ux * ux * cov[21] + 2 * ux * uy * cov[22] + uy * uy * cov[28]
    beyond = d - cell.reach_m
    return beyond - cell.k * math.sqrt(max(var, 0.0)), beyond


def assess(poses: dict[str, dict], now_utc_ns: int, cell: Cell) -> tuple[str, str, str]:
    """(state, the component that decided it or "", why) for the latest pose of each."""
    if not poses:
        return SLOW, "", "nothing tracked yet"
    newest_ms = min(now_utc_ns - p["t_utc_ns"] for p in poses.values()) / 1e6
    if newest_ms > cell.max_age_ms:  # the tracker itself gone quiet: the cell is blind
        return SLOW, "", f"no pose from the tracker for {newest_ms:.0f} ms"
    worst: tuple[str, str, str] = (CLEAR, "", "every component clear")
    for name, p in sorted(poses.items()):
        c, beyond = clearance_m(p, cell)
        age_ms = (now_utc_ns - p["t_utc_ns"]) / 1e6
        watched = beyond < cell.watch_m
        if c < 0:
            verdict = (STOP, name, f"clearance {c:+.2f} m, within k sigma of the reach "
                       f"({p['source']})")  # fmt: skip
        elif c < cell.slow_margin_m:
            verdict = (SLOW, name, f"{c:.2f} m from the reach ({p['source']})")
        elif watched and age_ms > cell.max_age_ms:
            verdict = (SLOW, name, f"no pose for {age_ms:.0f} ms, {beyond:.1f} m from the reach")
        elif watched and not (p["accuracy_ok"] and p["source"] != "stale"):
            verdict = (SLOW, name, f"{p['source']}, over its accuracy limit, near the cell")
        else:
            continue
        if _RANK[verdict[0]] > _RANK[worst[0]]:
            worst = verdict
    return worst


class Latch:
    """The worst state seen over the last `hold_s`: up at once, and down to a lower one
    only once nothing worse has been seen for `hold_s`."""

    def __init__(self, hold_s: float) -> None:
        self.hold_s = hold_s
        self._seen: deque[tuple[float, int]] = deque()  # (t_s, rank), ranks falling

    def step(self, state: str, t_s: float) -> str:
        rank = _RANK[state]
        seen = self._seen
        while seen and seen[-1][1] <= rank:  # outranked (or equalled) by the newer one
            seen.pop()
        seen.append((t_s, rank))
        while t_s - seen[0][0] > self.hold_s and len(seen) > 1:
            seen.popleft()
        return _STATES[seen[0][1]]


def main(argv: list[str] | None = None) -> int:
    import zenoh

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_zenoh_args(ap)
    ap.add_argument("--robot", nargs=2, type=float, required=True, metavar=("X", "Y"))
    ap.add_argument("--reach", type=float, required=True, help="m around the robot's axis")
    ap.add_argument("--slow-margin", type=float, default=0.5, help="m beyond the reach")
    ap.add_argument("--k", type=float, default=3.0, help="sigmas of position error kept clear")
    ap.add_argument("--max-age-ms", type=float, default=100.0)
    ap.add_argument("--watch", type=float, default=3.0, help="m beyond the reach: checked")
    ap.add_argument("--hold-s", type=float, default=0.5, help="a lower state must hold this long")
    ap.add_argument("--seconds", type=float, default=None, help="stop after S s")
    args = ap.parse_args(argv)
    x, y = args.robot
    cell = Cell(x, y, args.reach, args.slow_margin, args.k, args.max_age_ms, args.watch)

    conf = zenoh_config(args.connect, args.no_scouting)
    poses: dict[str, dict] = {}
    lock = threading.Lock()

    def on_pose(sample: zenoh.Sample) -> None:
        obj, component = str(sample.key_expr).split("/")[-3:-1]
        with lock:
            poses[f"{obj}/{component}"] = decode(sample.payload.to_bytes())

    session = zenoh.open(conf)
    try:
        session.declare_subscriber(f"{args.prefix}/{args.site}/*/*/pose", on_pose)
        latch, shown = Latch(args.hold_s), None
        t_end = None if args.seconds is None else time.monotonic() + args.seconds
        while t_end is None or time.monotonic() < t_end:
            time.sleep(0.01)  # the monitor's cycle, 100 Hz
            with lock:
                snapshot = dict(poses)
            verdict, name, why = assess(snapshot, time.time_ns(), cell)
            state = latch.step(verdict, time.monotonic())
            if state != shown and state == verdict:  # say why with the state it explains
                shown = state
                stamp = time.strftime("%H:%M:%S")
                print(f"{stamp} {state:5s} {name or '-'}: {why}", flush=True)
        return 0
    except KeyboardInterrupt:
        return 0
    finally:
        session.close()  # always: an open session with a callback hangs exit


if __name__ == "__main__":
    sys.exit(main())
