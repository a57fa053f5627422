"""`hybridd replay CAPTURE`: a recorded session through the tracker again, offline.

A capture (`hybridd run --record FILE`) holds the configuration and every
record the live tracker was fed. The replay feeds them to a new tracker and
writes its poses as JSON lines (`--out`, default stdout). `--check` compares
them with the poses the live run recorded: the estimator reads no clock, so
they must be the same to the last bit (exit 1 if not). `--mode` replays with
another estimator (the seed paper's scheme, or hold) for comparison.

`--smooth` writes, instead, every pose estimated from the whole session: the
estimator run forward and backward in time and the two fused
(`hybridd.fusion.smoother`). Not what the live run could know, and better
for it: in a laser outage the error peaks mid-outage instead of growing to
its end, and head poses between laser cycles are interpolated rather than
extrapolated. For work done after the recording: 3-D reconstruction from
camera images, motion analysis. The poses come out once the capture has
been read, in time-stamp order.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections import deque
from collections.abc import Iterator
from pathlib import Path

from hybridd.config.load import parse_config
from hybridd.config.specs import plan
from hybridd.fusion.modes import make_estimator
from hybridd.fusion.smoother import SessionSmoother
from hybridd.fusion.tracker import Tracker
from hybridd.recording.capture import (
    materialise_files,
    pose_json,
    read_capture,
    record_from_json,
    same_pose,
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "replay",
        help="replay a capture through the tracker",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("capture", type=Path)
    p.add_argument("--out", default="-", help="poses as JSON lines (default: stdout)")
    p.add_argument(
        "--check",
        action="store_true",
        help="compare with the poses the live run recorded; exit 1 on a difference",
    )
    p.add_argument(
        "--mode",
        choices=["hybrid", "paper", "hold"],
        default=None,
        help="estimator (default: the capture's configuration)",
    )
    p.add_argument(
        "--smooth",
        action="store_true",
        help="offline smoother: every pose from the whole session (forward and backward)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.smooth and (args.check or args.mode not in (None, "hybrid")):
        print(
            "hybridd replay: --smooth gives other poses than the live run's, with the main "
            "estimator: it takes neither --check nor --mode paper/hold",
            file=sys.stderr,
        )
        return 2
    try:
        header, events = read_capture(args.capture)
    except (OSError, ValueError) as exc:
        print(f"hybridd replay: {exc}", file=sys.stderr)
        return 2
    cfg, problems = parse_config(header["config"])
    if cfg is None:
        for p in problems:
            print(p.line(f"{args.capture} (configuration)"), file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="hybridd-replay-") as tmp:
        # the calibration files as they were when recorded (older captures: those on disk)
        base = materialise_files(
            header.get("files", {}), Path(header.get("config_dir", ".")), Path(tmp)
        )
        try:
            specs = plan(cfg, base)
        except (OSError, ValueError) as exc:
            print(f"hybridd replay: {args.capture}: {exc}", file=sys.stderr)
            return 2
    if args.smooth:
        return _smooth(args, events, SessionSmoother(specs.lasers, specs.objects))
    mode = args.mode or cfg.estimator.mode
    mode = "hybridd" if mode == "hybrid" else mode
    tracker = Tracker(
        specs.lasers, specs.objects, estimator_factory=lambda n, c: make_estimator(mode, n, c)
    )  # type: ignore[arg-type,return-value]
    out = sys.stdout if args.out == "-" else open(args.out, "w")  # noqa: SIM115
    pending: deque = deque()
    n_records = n_poses = checked = mismatches = 0
    try:
        for ev in events:
            kind = ev["type"]
            if kind in ("laser", "magnetic"):
                n_records += 1
                poses = tracker.on_record(ev["port"], record_from_json(ev), maybe_lost=ev["lost"])
                for p in poses:
                    out.write(json.dumps(pose_json(p), separators=(",", ":")) + "\n")
                n_poses += len(poses)
                if args.check:
                    pending.extend(poses)
            elif kind == "reset":
                tracker.reset_port(ev["port"])
            elif kind == "pose" and args.check:
                checked += 1
                if not pending or not same_pose(pending.popleft(), ev):
                    mismatches += 1
    finally:
        if out is not sys.stdout:
            out.close()
    summary = f"hybridd replay: {n_records} records, {n_poses} poses"
    if args.check:
        mismatches += len(pending)
        summary += f", {checked} live poses compared, {mismatches} different"
    print(summary, file=sys.stderr)
    return 1 if args.check and mismatches else 0


def _smooth(args: argparse.Namespace, events: Iterator[dict], smoother: SessionSmoother) -> int:
    n_records = 0
    for ev in events:
        kind = ev["type"]
        if kind in ("laser", "magnetic"):
            n_records += 1
            smoother.on_record(ev["port"], record_from_json(ev), maybe_lost=ev["lost"])
        elif kind == "reset":
            smoother.reset_port(ev["port"])
    poses = smoother.poses()
    out = sys.stdout if args.out == "-" else open(args.out, "w")  # noqa: SIM115
    try:
        for p in poses:
            out.write(json.dumps(pose_json(p), separators=(",", ":")) + "\n")
    finally:
        if out is not sys.stdout:
            out.close()
    print(f"hybridd replay: {n_records} records, {len(poses)} smoothed poses", file=sys.stderr)
    return 0
