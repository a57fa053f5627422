"""A small hybridd consumer: follow one worker's head and hands as a text avatar.

Subscribes to `<prefix>/<site>/<object>/*/pose` and draws, every 0.2 s, a
top view (1 character = 5 cm) and a side view (10 cm) of the worker around the head,
with the source of each pose (laser / bridged / magnetic-only), the
outage timer, and each part whose predicted error is over its accuracy
limit drawn in lower case (an avatar would fade that hand, a robot would
not reach for it). It needs only the `eclipse-zenoh` package: the payloads,
JSON or binary, are read by `consumer.py` beside it.

    python examples/avatar.py --connect tcp/127.0.0.1:7447 [--object worker1]
    hybridd demo --listen tcp/127.0.0.1:7447    # in another terminal, for something to see

`--once` prints a single frame as soon as the head and both hands are known
(for scripts and tests).
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time

from consumer import add_zenoh_args, decode, zenoh_config

HALF_W, HALF_H = 16, 10  # characters either side of the head


def heading_rad(q: list[float]) -> float:
    """Yaw of a (w, x, y, z) orientation about the world's z axis."""
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def render(parts: dict[str, dict], head: str = "head") -> str:
    """Top view (x right, y up) and side view (x right, z up) around the head."""
    h = parts[head]["pos_m"]
    marks = {head: "H", "left_hand": "L", "right_hand": "R"}
    lines = []
    for title, axes, cell_m in (
        ("top view (x, y)", (0, 1), 0.05),
        ("side view (x, z)", (0, 2), 0.1),
    ):
        grid = [[" "] * (2 * HALF_W + 1) for _ in range(2 * HALF_H + 1)]
        grid[HALF_H][HALF_W] = "+"
        for name, part in parts.items():
            p = part["pos_m"]
            col = HALF_W + round((p[axes[0]] - h[axes[0]]) / cell_m)
            row = HALF_H - round((p[axes[1]] - h[axes[1]]) / cell_m)
            if 0 <= row < len(grid) and 0 <= col < len(grid[0]):
                mark = marks.get(name, "O")
                grid[row][col] = mark if part["accuracy_ok"] else mark.lower()
        if axes == (0, 1):  # the head's facing direction
            yaw = heading_rad(parts[head]["quat_wxyz"])
            col = HALF_W + round(3 * math.cos(yaw))
            row = HALF_H - round(3 * math.sin(yaw))
            if grid[row][col] == " ":
                grid[row][col] = "*"
        lines.append(f"  {title}, 1 char = {cell_m * 100:.0f} cm")
        lines += ["  |" + "".join(r) + "|" for r in grid]
    for name, part in sorted(parts.items()):
        p = part["pos_m"]
        b = part["bridged_ms"]
        outage = "never seen by the laser" if b is None else f"outage {b:7.0f} ms"
        lines.append(
            f"  {name:>11}: ({p[0]:8.3f}, {p[1]:8.3f}, {p[2]:6.3f}) m  "
            f"{part['source']:<13} {outage}  seq {part['seq']}"
            + ("" if part["accuracy_ok"] else "  over its accuracy limit")
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    import zenoh

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_zenoh_args(ap)
    ap.add_argument("--object", default="worker1")
    ap.add_argument("--once", action="store_true", help="print one frame and exit")
    ap.add_argument("--timeout", type=float, default=30.0, help="--once: give up after S s")
    args = ap.parse_args(argv)

    conf = zenoh_config(args.connect, args.no_scouting)
    parts: dict[str, dict] = {}
    lock = threading.Lock()

    def on_pose(sample: zenoh.Sample) -> None:
        component = str(sample.key_expr).split("/")[-2]
        with lock:
            parts[component] = decode(sample.payload.to_bytes())

    session = zenoh.open(conf)
    try:
        key = f"{args.prefix}/{args.site}/{args.object}/*/pose"
        session.declare_subscriber(key, on_pose)
        t_end = time.monotonic() + args.timeout
        while True:
            time.sleep(0.2)  # the frame rate
            with lock:
                snapshot = dict(parts)
            ready = {"head", "left_hand", "right_hand"} <= snapshot.keys()
            if args.once:
                if ready:
                    print(render(snapshot))
                    return 0
                if time.monotonic() > t_end:
                    print(f"no poses on {key} within {args.timeout} s", file=sys.stderr)
                    return 1
                continue
            if "head" in snapshot:
                sys.stdout.write("\x1b[H\x1b[2J" + f"{key}\n" + render(snapshot) + "\n")
                sys.stdout.flush()
    except KeyboardInterrupt:
        return 0
    finally:
        session.close()  # always: an open session with a callback hangs exit


if __name__ == "__main__":
    sys.exit(main())
