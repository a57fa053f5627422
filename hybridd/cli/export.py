"""`hybridd export POSES --bag DIR`: a session as a ROS 2 bag (MCAP), for Foxglove or ROS 2.

POSES is any file `hybridd evaluate` reads: a capture (`hybridd run
--record`; then also its laser cycles' PT fixes and the beacon frames), a
replay's output (`hybridd replay`, `--smooth`) or `hybridd echo`'s.
`--truth` adds a ground-truth file's bodies. They must be on the host's
monotonic clock and in the world frame, as the emulator's `truth.jsonl`
is, or be brought there by `--align`: the clock offset and frame that
`hybridd evaluate --json` reports (given, or fitted with
`--fit-time-offset --fit-frame`) for a reference system's truth. Topics and
messages: `hybridd/recording/bag.py`.

The bag is written into a hidden folder beside DIR and renamed to DIR when
it is whole: an export that fails leaves nothing behind.

Exit status: 0 written; 2 an input that cannot be read, two names that
would share a topic, or a bag folder that exists already (nothing is
overwritten).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from dataclasses import dataclass, field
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
        "--align",
        type=Path,
        default=None,
        metavar="EVAL.json",
        help="the truth's clock offset and frame from `hybridd evaluate --json` (with --truth)",
    )
    p.add_argument(
        "--frame-id",
        default=None,
        help="the world frame's id (default: a capture's [output.ros2] frame_id, or world)",
    )
    p.add_argument(
        "--no-laser", action="store_true", help="leave a capture's laser fixes out of the bag"
    )
    p.set_defaults(func=run)


def _refuse(message: str) -> int:
    print(f"{PROG}: {message}", file=sys.stderr)
    return 2


@dataclass
class _FromCapture:
    """What a capture adds to its poses."""

    utc_offset_ns: int | None = None  # the last one: at the start, or after the last step
    utc_steps_ns: list[int] = field(default_factory=list)
    world: str = "world"
    laser: list[tuple[str, int, list]] = field(default_factory=list)  # (laser, epoch, fixes)
    beacons: list[tuple[str, np.ndarray]] = field(default_factory=list)  # (laser, T_world)


def run(args: argparse.Namespace) -> int:
    from hybridd.evaluation.against_truth import read_alignment
    from hybridd.evaluation.poses_file import PoseFileError, read_poses_file
    from hybridd.evaluation.truth_file import TruthFileError, read_truth_file

    try:
        from hybridd.recording.bag import SessionBag, TopicClashError
    except ImportError as exc:  # rosbags is an extra
        return _refuse(f"needs rosbags ({exc.name}): pip install 'hybridd[bag]'")
    out_dir = args.bag
    if out_dir.exists():
        return _refuse(f"--bag {out_dir}: exists already (a new folder is written)")
    if not out_dir.parent.is_dir():
        return _refuse(f"--bag {out_dir}: no folder {out_dir.parent} to write it in")
    if args.align is not None and args.truth is None:
        return _refuse("--align aligns a --truth: give the truth file too")
    try:
        poses = read_poses_file(args.poses)
        truth = read_truth_file(args.truth) if args.truth is not None else None
        if truth is not None and args.align is not None:
            truth = read_alignment(args.align).truth_on_host(truth)
    except (PoseFileError, TruthFileError) as exc:
        return _refuse(str(exc))
    except ValueError as exc:  # the alignment's report
        return _refuse(f"--align {exc}")
    extra = _FromCapture()
    if poses.capture_header is not None:
        try:
            extra = _from_capture(args.poses, poses.capture_header, not args.no_laser)
        except ValueError as exc:
            return _refuse(str(exc))
    else:
        extra.utc_offset_ns = _echo_utc_offset_ns(args.poses)
    world = args.frame_id or extra.world
    order = _in_time_order(poses, truth, extra.laser)
    if not order.size:
        return _refuse(f"{args.poses}: nothing to write")
    staging = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    try:
        bag = SessionBag(staging / out_dir.name, extra.utc_offset_ns, world)
        try:
            counts = _write(bag, poses, truth, extra, order)
        finally:
            bag.close()
        (staging / out_dir.name).rename(out_dir)
    except TopicClashError as exc:
        return _refuse(f"{args.poses}: {exc}; rename one in the configuration")
    except OSError as exc:
        return _refuse(f"--bag {out_dir}: {exc.strerror or exc}")
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    _report(args, out_dir, bag, counts, poses, truth, extra)
    return 0


def _write(bag, poses, truth, extra: _FromCapture, order: np.ndarray) -> tuple[int, int]:
    """Every message, in time-stamp order; (poses, truth samples) written."""
    quats = {  # one conversion per track, not per pose
        key: Rotation.from_matrix(tr.R_world).as_quat(scalar_first=True)
        for key, tr in poses.tracks.items()
    }
    n_poses = n_truth = 0
    bag.beacon_frames(extra.beacons, int(order.t_ns[order.idx[0]]))  # at the first message
    for j in order.idx:
        kind, key, i = order.refs[int(j)]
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
            body = truth.tracks[key]
            bag.truth(key, int(body.t_ns[i]), body.pos_m[i], body.quat_wxyz[i])
            n_truth += 1
        else:
            name, t_ns, fixes = extra.laser[i]
            bag.laser_fixes(name, t_ns, fixes)
    return n_poses, n_truth


def _report(args, out_dir: Path, bag, counts, poses, truth, extra: _FromCapture) -> None:
    n_poses, n_truth = counts
    if extra.utc_offset_ns is None:
        clock = "host monotonic (the input says nothing of UTC)"
    else:
        clock = "UTC"
        if extra.utc_steps_ns:
            steps = ", ".join(f"{s / 1e9:+.3f} s" for s in extra.utc_steps_ns)
            clock += (f" (the offset after the wall clock's last step, for the whole session; "
                      f"it stepped by {steps} while recording)")  # fmt: skip
    parts = [f"{n_poses} poses of {len(poses.tracks)} components"]
    if truth is not None:
        aligned = f" aligned by {args.align}" if args.align is not None else ""
        parts.append(f"{n_truth} truth samples of {len(truth.tracks)} bodies{aligned}")
    if extra.laser:
        parts.append(f"{len(extra.laser)} laser cycles' fixes")
    print(f"wrote {out_dir}: {', '.join(parts)}; {bag.messages} messages, stamps {clock}")
    print(f"open {out_dir / (out_dir.name + '.mcap')} in Foxglove, or: ros2 bag play {out_dir}")


def _from_capture(path: Path, header: dict, with_laser: bool) -> _FromCapture:
    """A capture's UTC offset (its last), frame id, laser cycles' fixes at their epochs
    (mapped onto host time as live) and beacon frames. ValueError names what is wrong."""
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
        cfg, specs = plan_of(header, str(path))
    except CaptureConfigError as exc:
        raise ValueError("; ".join(exc.lines)) from None
    out = _FromCapture(world=cfg.output.ros2.frame_id)
    offset = header.get("utc_offset_ns")
    out.utc_offset_ns = offset if isinstance(offset, int) else None
    clocks = {s.port: LaserClock(s.latency_ns, s.byte_ns) for s in specs.lasers}
    out.beacons = [(s.port, s.T_world_beacon) for s in specs.lasers]
    _, events = read_capture(path)
    try:
        for n, ev in enumerate(events, 2):
            try:
                kind, port = ev["type"], ev.get("port")
                if kind == "utc" and out.utc_offset_ns is not None:
                    new = int(ev["offset_ns"])
                    out.utc_steps_ns.append(new - out.utc_offset_ns)
                    out.utc_offset_ns = new
                elif not with_laser or port not in clocks:
                    continue
                elif kind == "reset":
                    clocks[port].reset()
                elif kind == "laser":
                    cyc = record_from_json(ev)
                    assert isinstance(cyc, LaserCycle)
                    t_ns = clocks[port].epoch_ns(cyc)
                    seen = [(f.pt_id, f.pos_m) for f in cyc.fixes if f.pos_m is not None]
                    out.laser.append((port, t_ns, seen))
            except (KeyError, TypeError, ValueError, IndexError) as exc:
                raise ValueError(f"{path}: event {n}: malformed, {exc!r}") from None
    except CaptureError as exc:
        raise ValueError(str(exc)) from None
    return out


def _echo_utc_offset_ns(path: Path) -> int | None:
    """`hybridd echo` lines carry both stamps: their last line's offset (None if none)."""
    from hybridd.jsonlines import json_lines

    offset = None
    try:
        for _, d in json_lines(path, ValueError):
            if isinstance(d, dict) and isinstance(d.get("t_utc_ns"), int):
                t_mono = d.get("t_mono_ns")
                if isinstance(t_mono, int):
                    offset = d["t_utc_ns"] - t_mono
    except ValueError:
        return None
    return offset


@dataclass
class _Order:
    refs: list[tuple[str, object, int]]  # (kind, track key or body, index)
    t_ns: np.ndarray  # their time stamps
    idx: np.ndarray  # refs' indices by time stamp

    @property
    def size(self) -> int:
        return len(self.idx)


def _in_time_order(poses, truth, laser) -> _Order:
    """Every message's source, and their order by time stamp."""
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
    t = np.concatenate(t_parts) if t_parts else np.zeros(0, np.int64)
    return _Order(refs, t, np.argsort(t, kind="stable"))
