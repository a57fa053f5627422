"""`hybridd export POSES --bag DIR`: a session as a ROS 2 bag (MCAP), for Foxglove or ROS 2.

POSES is any file `hybridd evaluate` reads: a capture (`hybridd run
--record`; then also its laser cycles' PT fixes and the beacon frames), a
replay's output (`hybridd replay`, `--smooth`) or `hybridd echo`'s.
`--truth` adds a ground-truth file's bodies (the emulator's `truth.jsonl`,
or a reference system's). Topics and messages: `hybridd/recording/bag.py`.

Exit status: 0 written; 2 an input that cannot be read, or a bag folder
that exists already (nothing is overwritten).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

PROG = "hybridd export"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export",
        help="a session's poses (and laser fixes, truth) as a ROS 2 bag, MCAP, for Foxglove",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("poses", type=Path, help="a capture, a replay's output or echo's")
    p.add_argument("--bag", type=Path, required=True, help="the bag folder to write (new)")
    p.add_argument("--truth", type=Path, default=None, help="a ground-truth file to add")
    p.add_argument(
        "--no-laser", action="store_true", help="leave a capture's laser fixes out of the bag"
    )
    p.set_defaults(func=run)


def _refuse(message: str) -> int:
    print(f"{PROG}: {message}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    from hybridd.evaluation.poses_file import PoseFileError, read_poses_file
    from hybridd.evaluation.truth_file import TruthFileError, read_truth_file

    try:
        from hybridd.recording.bag import SessionBag, Stamps
    except ImportError as exc:  # rosbags is an extra
        return _refuse(f"needs rosbags ({exc.name}): pip install 'hybridd[bag]'")
    if args.bag.exists():
        return _refuse(f"--bag {args.bag}: exists already (a new folder is written)")
    try:
        poses = read_poses_file(args.poses)
        truth = read_truth_file(args.truth) if args.truth is not None else None
    except (PoseFileError, TruthFileError) as exc:
        return _refuse(str(exc))
    capture = poses.capture_header
    steps: list[tuple[int, int]] = []
    laser: list[tuple[str, int, list]] = []
    beacons: list[tuple[str, np.ndarray]] = []
    if capture is not None:
        try:
            steps, laser, beacons = _from_capture(args.poses, capture, not args.no_laser)
        except ValueError as exc:
            return _refuse(str(exc))
    stamps = Stamps(steps)
    t0_ns = min(int(t.t_ns[0]) for t in poses.tracks.values())
    try:
        bag = SessionBag(args.bag, stamps)
    except OSError as exc:
        return _refuse(f"--bag {args.bag}: {exc.strerror or exc}")
    n_poses = n_truth = 0
    quats = {  # one conversion per track, not per pose
        key: Rotation.from_matrix(tr.R_world).as_quat(scalar_first=True)
        for key, tr in poses.tracks.items()
    }
    try:
        bag.beacon_frames(beacons, t0_ns)
        for kind, key, i in _in_time_order(poses, truth, laser):
            if kind == "pose":
                tr = poses.tracks[key]
                bag.pose(
                    tr.object,
                    tr.component,
                    int(tr.t_ns[i]),
                    tr.p_world_m[i],
                    quats[key][i],
                    tr.cov[i],
                    str(tr.source[i]),
                    float(tr.bridged_ms[i]),
                    bool(tr.accuracy_ok[i]),
                )
                n_poses += 1
            elif kind == "truth":
                assert truth is not None
                body = truth.tracks[key]
                bag.truth(key, int(body.t_ns[i]), body.pos_m[i], body.quat_wxyz[i])
                n_truth += 1
            else:
                name, t_ns, fixes = laser[i]
                bag.laser_fixes(name, t_ns, fixes)
    finally:
        bag.close()
    clock = "UTC" if stamps.utc else "host monotonic (the input says nothing of UTC)"
    parts = [f"{n_poses} poses of {len(poses.tracks)} components"]
    if truth is not None:
        parts.append(f"{n_truth} truth samples of {len(truth.tracks)} bodies")
    if laser:
        parts.append(f"{len(laser)} laser cycles' fixes")
    print(f"wrote {args.bag}: {', '.join(parts)}; {bag.messages} messages, stamps {clock}")
    print(f"open {args.bag / (args.bag.name + '.mcap')} in Foxglove, or: ros2 bag play {args.bag}")
    return 0


def _from_capture(
    path: Path, header: dict, with_laser: bool
) -> tuple[list[tuple[int, int]], list[tuple[str, int, list]], list[tuple[str, np.ndarray]]]:
    """A capture's UTC offsets (start, then each step), laser cycles' fixes at their epochs
    (mapped onto host time as live), and beacon frames. ValueError names what is wrong."""
    from hybridd.recording.capture import (
        CaptureConfigError,
        CaptureError,
        plan_of,
        read_capture,
        record_from_json,
    )
    from hybridd.records import LaserCycle
    from hybridd.timebase.laser_clock import LaserClock

    try:
        _, specs = plan_of(header, str(path))
    except CaptureConfigError as exc:
        raise ValueError("; ".join(exc.lines)) from None
    steps: list[tuple[int, int]] = []
    if isinstance(header.get("utc_offset_ns"), int):
        steps.append((-(2**62), header["utc_offset_ns"]))
    clocks = {s.port: LaserClock(s.latency_ns, s.byte_ns) for s in specs.lasers}
    beacons = [(s.port, s.T_world_beacon) for s in specs.lasers]
    laser: list[tuple[str, int, list]] = []
    _, events = read_capture(path)
    try:
        for n, ev in enumerate(events, 2):
            try:
                kind, port = ev["type"], ev.get("port")
                if kind == "utc" and steps:
                    steps.append((int(ev["t_ns"]), int(ev["offset_ns"])))
                elif kind == "reset" and port in clocks:
                    clocks[port].reset()
                elif kind == "laser" and port in clocks:
                    cyc = record_from_json(ev)
                    assert isinstance(cyc, LaserCycle)
                    t_ns = clocks[port].epoch_ns(cyc)
                    if with_laser:
                        seen = [(f.pt_id, f.pos_m) for f in cyc.fixes if f.pos_m is not None]
                        laser.append((port, t_ns, seen))
            except (KeyError, TypeError, ValueError, IndexError) as exc:
                raise ValueError(f"{path}: event {n}: malformed, {exc!r}") from None
    except CaptureError as exc:
        raise ValueError(str(exc)) from None
    return steps, laser, beacons


def _in_time_order(poses, truth, laser) -> Iterator[tuple[str, object, int]]:
    """(kind, track key or body, index) of every message's source, by time stamp."""
    t_parts, refs = [], []
    for key, tr in poses.tracks.items():
        t_parts.append(tr.t_ns)
        refs += [("pose", key, i) for i in range(len(tr.t_ns))]
    if truth is not None:
        for body, tr in truth.tracks.items():
            t_parts.append(tr.t_ns)
            refs += [("truth", body, i) for i in range(len(tr.t_ns))]
    if laser:
        t_parts.append(np.array([t for _, t, _ in laser], dtype=np.int64))
        refs += [("laser", None, i) for i in range(len(laser))]
    order = np.argsort(np.concatenate(t_parts), kind="stable")
    for j in order:
        yield refs[j]
