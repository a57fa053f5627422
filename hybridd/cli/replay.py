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
for it: in a laser outage the error no longer grows until the laser is
back, and head poses between laser cycles are interpolated rather than
extrapolated. For work done after the recording: 3-D reconstruction from
camera images, motion analysis. The poses come out once the capture has
been read, in time-stamp order.

`--at IMAGES.jsonl` (lines `{"image": NAME, "t_ns": ns}`, a camera's image
times on the host clock) writes, instead of every pose, the fixture's pose
at each image's instant (`--object`: whose; needed when the capture has
several), interpolated between the two poses around it: the poses file
that `calibrate-camera` and `reconstruct` read, with each pose's
covariance and source. Exit 1 if an instant has no pose (outside the
session, or in a gap of more than `--max-gap-ms` between poses: named on
standard error, the others still written).
"""

from __future__ import annotations

import argparse
import bisect
import json
import logging
import os
import sys
from collections import deque
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO

from hybridd.camera.errors import PosesFileError
from hybridd.camera.poses import pose_line, read_instants
from hybridd.cli._capture import refused
from hybridd.daemon.reload import Following
from hybridd.fusion.modes import make_estimator
from hybridd.fusion.observations import PoseEstimate
from hybridd.fusion.pose_history import UNBOUNDED_NS, OutsideHistoryError, PoseHistory
from hybridd.fusion.smoother import SessionSmoother
from hybridd.fusion.tracker import RecordSink, Tracker
from hybridd.recording.capture import (
    CaptureError,
    estimator_code,
    plan_of,
    pose_json,
    read_capture,
    record_from_json,
    reloaded_plans,
    same_pose,
)

PROG = "hybridd replay"

log = logging.getLogger("hybridd.replay")
MAX_GAP_MS = 100.0  # --at: two poses further apart than this around an image: a tracking gap


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "replay",
        help="replay a capture through the tracker",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("capture", type=Path)
    p.add_argument(
        "--out",
        default=None,
        help="poses as JSON lines, - for stdout (default: stdout; with --check, none)",
    )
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
    p.add_argument(
        "--at",
        type=Path,
        default=None,
        metavar="IMAGES.jsonl",
        help="write the fixture's pose at each image's instant (a poses file for "
        "calibrate-camera and reconstruct) instead of every pose",
    )
    p.add_argument("--object", default=None, help="with --at: whose fixture")
    p.add_argument(
        "--max-gap-ms",
        type=float,
        default=MAX_GAP_MS,
        help="with --at: refuse an instant between two poses further apart than this",
    )
    p.set_defaults(func=run)


def _refuse(message: str) -> int:
    print(f"{PROG}: {message}", file=sys.stderr)
    return 2


class _AtInstants:
    """`--at`: keeps the chosen fixture's poses near an image's instant (the two around
    it are at most `max_gap_ns` from it, or it is refused), then writes its pose at each."""

    def __init__(
        self, instants: list[tuple[str, int]], obj: str, component: str, max_gap_ns: int
    ) -> None:
        self.instants = instants
        self.key = (obj, component)
        self.max_gap_ns = max_gap_ns
        self._t_ns = sorted(t for _, t in instants)
        self.history = PoseHistory(UNBOUNDED_NS)  # bounded by the instants, not by time
        self.first_ns: int | None = None  # the session's first and last pose of the fixture
        self.last_ns: int | None = None

    def add(self, p: PoseEstimate) -> None:
        if (p.object, p.component) != self.key:
            return
        t = p.t_ns
        self.first_ns = t if self.first_ns is None else min(self.first_ns, t)
        self.last_ns = t if self.last_ns is None else max(self.last_ns, t)
        k = bisect.bisect_left(self._t_ns, p.t_ns - self.max_gap_ns)
        if k < len(self._t_ns) and self._t_ns[k] <= p.t_ns + self.max_gap_ns:
            self.history.add(p)

    def write(self, out: IO[str]) -> int:
        """The poses file's lines; how many instants had no pose."""
        missing = 0
        for image, t_ns in self.instants:
            try:
                pose = self.history.at(t_ns, self.max_gap_ns)
            except OutsideHistoryError as exc:
                print(f"{PROG}: image {image!r}: no pose ({self._why(t_ns, exc)})",
                      file=sys.stderr)  # fmt: skip
                missing += 1
                continue
            out.write(json.dumps(pose_line(image, pose), separators=(",", ":")) + "\n")
        return missing

    def _why(self, t_ns: int, exc: OutsideHistoryError) -> str:
        """Why an instant has no pose, against the whole session (the history keeps only the
        poses near the instants, so its own span says little)."""
        obj, comp = self.key
        if self.first_ns is None or self.last_ns is None:
            return f"the capture has no pose of {obj}/{comp}"
        if not self.first_ns <= t_ns <= self.last_ns:
            return (f"t_ns {t_ns} is outside the session's poses of {obj}/{comp} "
                    f"({self.first_ns}..{self.last_ns})")  # fmt: skip
        if exc.in_gap:
            return str(exc)
        return (f"t_ns {t_ns} is in a tracking gap: no pose of {obj}/{comp} within "
                f"{self.max_gap_ns / 1e6:g} ms of it")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    if args.smooth and (args.check or args.mode not in (None, "hybrid")):
        return _refuse(
            "--smooth gives other poses than the live run's, with the main estimator: it "
            "takes neither --check nor --mode paper/hold"
        )
    if args.at is not None and args.check:
        return _refuse("--at writes poses at other instants than the live run's: no --check")
    if args.at is None and (args.object is not None or args.max_gap_ms != MAX_GAP_MS):
        return _refuse("--object and --max-gap-ms go with --at")
    if args.max_gap_ms <= 0:
        return _refuse(f"--max-gap-ms must be positive, not {args.max_gap_ms:g}")
    try:
        header, events = read_capture(args.capture)
        cfg, specs = plan_of(header, str(args.capture))
    except (OSError, ValueError) as exc:
        return refused(PROG, exc)
    at = None
    if args.at is not None:
        objects = {o.name: o for o in specs.objects}
        if args.object is not None and args.object not in objects:  # one a reload added?
            try:
                events_again = read_capture(args.capture)[1]
                for later in reloaded_plans(header, events_again, str(args.capture)):
                    objects = {o.name: o for o in later.objects} | objects
            except (OSError, ValueError) as exc:
                return refused(PROG, exc)
        names = list(objects)
        obj = args.object or (names[0] if len(names) == 1 else None)
        if obj not in names:
            return _refuse(f"--at: name the object with --object, one of {', '.join(names)}")
        try:
            instants = read_instants(args.at)
        except PosesFileError as exc:
            return _refuse(str(exc))
        spec = objects[obj]
        at = _AtInstants(instants, obj, spec.estimator.head_name, int(args.max_gap_ms * 1e6))
    if args.smooth:
        sink: RecordSink = SessionSmoother(specs.lasers, specs.objects)
    else:
        mode = args.mode or cfg.estimator.mode
        mode = "hybridd" if mode == "hybrid" else mode
        sink = Tracker(specs.lasers, specs.objects, lambda n, c: make_estimator(mode, n, c))
    target = args.out if args.out is not None else (os.devnull if args.check else "-")
    try:
        out = sys.stdout if target == "-" else open(target, "w")  # noqa: SIM115
    except OSError as exc:
        return _refuse(f"--out {args.out}: {exc.strerror or exc}")

    def write(p: PoseEstimate) -> None:
        out.write(json.dumps(pose_json(p), separators=(",", ":")) + "\n")

    try:
        following = Following(cfg, header.get("files", {}), Path(header.get("config_dir", ".")))
        emit = write if at is None else at.add
        status = _feed(events, sink, emit, args.check, str(args.capture), following, header)
        if at is not None and at.write(out):
            status = max(status, 1)
    except CaptureError as exc:
        status = _refuse(str(exc))
    finally:
        if out is not sys.stdout:
            out.close()
    return status


def _why_different(header: dict) -> str:
    """What poses that differ from the live run's say, from the capture's fingerprint of the
    estimator's code (`estimator_code`)."""
    recorded = header.get("estimator_code")
    by = header.get("recorded_by", "an older hybridd")
    if recorded is None:
        return f" (recorded by {by}, which named no estimator code: it may have changed since)"
    if recorded != estimator_code():
        return (f" (recorded by {by}, estimator code {recorded}; this is {estimator_code()}: "
                "a changed estimator gives other poses)")  # fmt: skip
    return " (by the same estimator code as live: a bug, please report it with the capture)"


def _retune(sink: RecordSink, following: Following, ev: dict, where: str, n: int) -> int:
    """A `config` event: a reload's configuration, taken by the tracker as live (1), or left
    out by the smoother (0: it smooths with the header's)."""
    if not isinstance(sink, Tracker):
        log.warning("%s: event %d: a reload is not smoothed with (its limits, zones, "
                    "objects added or removed)", where, n)  # fmt: skip
        return 0
    following.take(sink, ev["config"], ev.get("files"), f"{where}: event {n}")
    return 1


def _feed(
    events: Iterator[dict],
    sink: RecordSink,
    emit: Callable[[PoseEstimate], None],
    check: bool,
    where: str,
    following: Following,
    header: dict,
) -> int:
    """The capture's records through `sink` (a smoother's poses come a segment at a time,
    the last at the end); with `check`, its poses against the live run's; `where` names
    the capture in errors; `following` takes its reloads; `header` is the capture's."""
    pending: deque = deque()
    n_records = n_poses = checked = mismatches = retuned = 0
    for n_events, ev in enumerate(events, 1):
        kind = ev["type"]
        try:
            if kind in ("laser", "magnetic"):
                n_records += 1
                lost = ev["lost"]
                if not isinstance(lost, bool):
                    raise TypeError(f"lost is {lost!r}, not true or false")
                poses = sink.on_record(ev["port"], record_from_json(ev), maybe_lost=lost)
                for p in poses:
                    emit(p)
                n_poses += len(poses)
                if check:
                    pending.extend(poses)
            elif kind == "reset":
                sink.reset_port(ev["port"])
            elif kind == "config":
                retuned += _retune(sink, following, ev, where, n_events)
            elif kind == "pose" and check:
                checked += 1
                if not pending or not same_pose(pending.popleft(), ev):
                    mismatches += 1
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            # an event whose fields are missing or of the wrong type (the tracker checks none)
            raise CaptureError(f"{where}: event {n_events} ({kind}): malformed, {exc!r}") from None
    if isinstance(sink, SessionSmoother):
        poses = sink.finish()
        for p in poses:
            emit(p)
        n_poses += len(poses)
    summary = f"{PROG}: {n_records} records, {n_poses} poses"
    if isinstance(sink, SessionSmoother):
        summary = f"{PROG}: {n_records} records, {n_poses} smoothed poses"
        if sink.late:
            summary += f" ({sink.late} observations came too late to be smoothed, left out)"
    if retuned:
        summary += f", {retuned} reload(s) taken where the live run took them"
    unknown = getattr(getattr(sink, "stats", None), "unknown_port", 0)
    if unknown:  # a record of a port the capture's configuration does not have
        summary += f", {unknown} records of ports the configuration does not have (left out)"
    if check:
        mismatches += len(pending)
        summary += f", {checked} live poses compared, {mismatches} different"
        if mismatches:
            summary += _why_different(header)
    print(summary, file=sys.stderr)
    return 1 if check and mismatches else 0
