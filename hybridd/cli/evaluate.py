"""`hybridd evaluate POSES --truth TRUTH.jsonl`: a session's poses against a reference's truth.

POSES is a capture (`hybridd run --record`: the poses the live run
published), a replay's output (`hybridd replay`, `--smooth`, `--mode`), or
`hybridd echo`'s. TRUTH is the emulator's `truth.jsonl` or a reference
system's poses in its form (lines `{"type": "pose", "t_ns": NS, BODY: [x,
y, z, qw, qx, qy, qz]}`, metres, its world frame). Each pose is compared
with the truth interpolated at its own time stamp.

Printed per component, over all its poses and then by where they came
from (the laser; bridged by the magnetic trackers, by how long the laser
had been out; magnetic only): position and orientation error (RMS, 95th
percentile, maximum), the RMS error its covariances predicted, the share of
NEES inside chi-square's 95 % band (a consistent covariance puts 95 %
there), and the poses whose error was over the component's accuracy limit
that were published as within it (missed flags).

Which truth body a component is held against: `--body COMPONENT=BODY`, else
the body of its name, else (the emulator's truth) `fixture` for the fixture
component and `rx<address>` for a receiver. A reference system on its own
clock: `--time-offset-ms` (its stamp of the instant hybridd stamps t is t
plus this) or `--fit-time-offset`; in its own frame: `--fit-frame` (a
rigid fit of hybridd's world onto it). Both are fitted on the fixture
components' poses the laser constrained, and printed.

Exit 0; 1 if no pose has truth; 2 for a file that cannot be read or a bad
option.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.markup import escape
from rich.table import Table
from scipy.spatial.transform import Rotation

from hybridd.evaluation.against_truth import (
    MAX_SEARCH_NS,
    Alignment,
    ComponentErrors,
    GroupStats,
    bodies_for,
    errors_of,
    fit_alignment,
    summarise,
)
from hybridd.evaluation.metrics import NEES_BAND_6
from hybridd.evaluation.poses_file import PoseFileError, PosesFile, read_poses_file
from hybridd.evaluation.truth_file import (
    DEFAULT_MAX_GAP_NS,
    Truth,
    TruthFileError,
    read_truth_file,
)
from hybridd.fusion.estimator import HEAD, AccuracyLimit
from hybridd.recording.capture import CaptureConfigError, plan_of

PROG = "hybridd evaluate"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evaluate",
        help="a session's poses against ground truth",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("poses", type=Path, help="a capture, replay output or echo output")
    p.add_argument("--truth", type=Path, required=True, help="ground truth, JSON lines")
    p.add_argument(
        "--body",
        action="append",
        default=[],
        metavar="COMPONENT=BODY",
        help="hold COMPONENT (or OBJECT/COMPONENT) against truth body BODY (repeatable)",
    )
    p.add_argument(
        "--fixture-component",
        default="head",
        help="the laser-tracked component, the emulator's `fixture` (a capture says)",
    )
    p.add_argument("--time-offset-ms", type=float, default=0.0, help="truth stamp - pose stamp")
    p.add_argument("--fit-time-offset", action="store_true", help="fit the time offset")
    p.add_argument("--search-ms", type=float, default=200.0, help="with --fit-time-offset: +- this")
    p.add_argument("--fit-frame", action="store_true", help="fit the truth's frame rigidly")
    p.add_argument(
        "--max-truth-gap-ms",
        type=float,
        default=DEFAULT_MAX_GAP_NS / 1e6,
        help="no truth between two samples further apart than this",
    )
    p.add_argument("--limit-mm", type=float, default=None, help="accuracy limit, every component")
    p.add_argument("--limit-deg", type=float, default=None, help="accuracy limit, every component")
    p.add_argument("--json", default=None, metavar="FILE", help="the figures as JSON (- stdout)")
    p.add_argument("--errors", type=Path, default=None, help="each pose's errors, JSON lines")
    p.add_argument("--plot", type=Path, default=None, help="errors over time, PNG (matplotlib)")
    p.set_defaults(func=run)


class _Console(Console):
    """rich's console, but a reader gone from the pipe (`| head`) is the CLI's to handle
    (rich would exit 1, which here means "no pose has truth")."""

    def on_broken_pipe(self) -> None:
        raise BrokenPipeError


def _refuse(message: str) -> int:
    print(f"{PROG}: {message}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    overrides = {}
    for item in args.body:
        comp, sep, body = item.partition("=")
        if not sep or not comp or not body:
            return _refuse(f"--body {item!r}: expected COMPONENT=BODY")
        overrides[comp] = body
    for name in ("max_truth_gap_ms", "search_ms", "limit_mm", "limit_deg"):
        value = getattr(args, name)
        if value is not None and not (math.isfinite(value) and value > 0):
            return _refuse(f"--{name.replace('_', '-')} must be positive, not {value:g}")
    if not (math.isfinite(args.time_offset_ms) and abs(args.time_offset_ms) < 1e9):
        return _refuse(f"--time-offset-ms must be a finite number of ms, not {args.time_offset_ms}")
    if args.search_ms * 1e6 > MAX_SEARCH_NS:
        return _refuse(f"--search-ms: at most {MAX_SEARCH_NS / 1e6:g}, not {args.search_ms:g}")
    try:
        poses = read_poses_file(args.poses)
        truth = read_truth_file(args.truth)
        fixtures, receivers, limits = _from_capture(poses, args.fixture_component)
    except (PoseFileError, TruthFileError) as exc:
        return _refuse(str(exc))
    except CaptureConfigError as exc:
        print("\n".join(exc.lines), file=sys.stderr)
        return 2
    if poses.not_finite:
        print(f"{PROG}: {poses.not_finite} poses of {args.poses} have a null (a NaN or an "
              "infinity) among their numbers: left out", file=sys.stderr)  # fmt: skip
    named = {c for _, c in poses.tracks} | {f"{o}/{c}" for o, c in poses.tracks}
    strangers = sorted(set(overrides) - named)
    if strangers:
        return _refuse(f"--body: no component {', '.join(strangers)} in {args.poses} (its "
                       f"components: {', '.join('/'.join(k) for k in poses.tracks)})")  # fmt: skip
    bodies = bodies_for(poses, truth, overrides, fixtures, receivers)
    unknown = sorted(set(overrides.values()) - set(truth.tracks))
    if unknown:
        return _refuse(f"--body: {', '.join(unknown)} not in {args.truth} "
                       f"(its bodies: {', '.join(sorted(truth.tracks))})")  # fmt: skip
    if not bodies:
        print(f"{PROG}: no component of {args.poses} has a body in {args.truth} (components: "
              f"{', '.join('/'.join(k) for k in poses.tracks)}; bodies: "
              f"{', '.join(sorted(truth.tracks))}; see --body)", file=sys.stderr)  # fmt: skip
        return 1
    max_gap_ns = round(args.max_truth_gap_ms * 1e6)
    pairs = [(poses.tracks[k], truth.tracks[b]) for k, b in bodies.items()]
    # the alignment is fitted on the fixtures: a hand's pose is `laser` whenever its fixture
    # is seen, with its own error (tens of mm in a bent field), which would skew the fit
    on_fixtures = [pair for pair, (obj, comp) in zip(pairs, bodies, strict=True)
                   if comp == fixtures.get(obj, HEAD)] or pairs  # fmt: skip
    try:
        alignment = fit_alignment(
            on_fixtures, round(args.time_offset_ms * 1e6), None, args.fit_time_offset,
            args.fit_frame, round(args.search_ms * 1e6), max_gap_ns,
        )  # fmt: skip
    except ValueError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 1
    errors = [errors_of(p, t, alignment, max_gap_ns) for p, t in pairs]
    used = {(e.object, e.component): _limit(args, limits.get((e.object, e.component)))
            for e in errors}  # fmt: skip
    stats = [s for e in errors if len(e.t_ns) for s in summarise(e, used[(e.object, e.component)])]
    if not stats:
        print(f"{PROG}: no pose of {args.poses} is inside the truth's span", file=sys.stderr)
        return 1
    unmatched = [k for k in poses.tracks if k not in bodies]
    stream = sys.stderr if args.json == "-" else sys.stdout
    console = _Console(file=stream, width=None if stream.isatty() else 160)
    _print(console, args, truth, alignment, errors, stats, unmatched, used)
    try:
        if args.json is not None:
            doc = _json_doc(args, alignment, errors, stats, unmatched)
            text = json.dumps(doc, indent=1)
            if args.json == "-":
                print(text)
            else:
                Path(args.json).write_text(text + "\n")
        if args.errors is not None:
            _write_errors(args.errors, errors)
        if args.plot is not None:
            try:
                from hybridd.evaluation.plot import plot_errors  # matplotlib, when asked
            except ImportError:
                return _refuse("--plot needs matplotlib: pip install 'hybridd[plot]'")
            plot_errors(errors, args.plot)
    except OSError as exc:
        return _refuse(f"cannot write {exc.filename}: {exc.strerror or exc}")
    return 0


def _limit(args: argparse.Namespace, configured: AccuracyLimit | None) -> AccuracyLimit:
    """A component's accuracy limit: --limit-mm / --limit-deg where given, else the
    capture's configuration, else the configuration's default."""
    base = configured or AccuracyLimit()
    return AccuracyLimit(
        base.pos_m if args.limit_mm is None else args.limit_mm / 1e3,
        base.rot_rad if args.limit_deg is None else math.radians(args.limit_deg),
    )


def _from_capture(
    poses: PosesFile, fixture_component: str
) -> tuple[dict[str, str], dict[str, dict[int, str]], dict[tuple[str, str], AccuracyLimit]]:
    """From a capture's configuration: each object's fixture component, its receivers'
    components and each component's accuracy limit; else the one fixture name."""
    if poses.capture_header is None:
        return {obj: fixture_component for obj, _ in poses.tracks}, {}, {}
    _, specs = plan_of(poses.capture_header, poses.path)
    fixtures, receivers, limits = {}, {}, {}
    for o in specs.objects:
        est = o.estimator
        fixtures[o.name] = est.head_name
        receivers[o.name] = dict(est.components)
        for comp, lim in est.limits.items():
            limits[(o.name, comp)] = lim
    return fixtures, receivers, limits


def _print(
    console: Console,
    args: argparse.Namespace,
    truth: Truth,
    alignment: Alignment,
    errors: list[ComponentErrors],
    stats: list[GroupStats],
    unmatched: list[tuple[str, str]],
    limits: dict[tuple[str, str], AccuracyLimit],
) -> None:
    console.print(f"[bold]{escape(str(args.poses))}[/] against [bold]{escape(str(args.truth))}[/]")
    off = alignment.time_offset_ns / 1e6
    how = "fitted" if alignment.fitted_time else "given"
    line = f"time offset {off:+.3f} ms ({how})"
    if alignment.fitted_frame:
        T = alignment.T_truth_world
        angle = math.degrees(Rotation.from_matrix(T[:3, :3]).magnitude())
        line += (f"; frame fitted: {angle:.3f} deg, translation "
                 f"{np.array2string(T[:3, 3] * 1e3, precision=2)} mm")  # fmt: skip
    if alignment.fit_rms_mm is not None:
        line += f"; fit residual {alignment.fit_rms_mm:.2f} mm RMS over {alignment.fit_poses} poses"
    console.print(line)
    for e in errors:
        lim = limits[(e.object, e.component)]
        line = (f"{e.object}/{e.component} against {e.body}, accuracy limit "
                f"{lim.pos_m * 1e3:g} mm / {math.degrees(lim.rot_rad):g} deg")  # fmt: skip
        if e.without_truth:
            line += f"; {e.without_truth} poses outside the truth (not counted)"
        console.print(escape(line))
    for obj, comp in unmatched:
        console.print(escape(f"{obj}/{comp}: no truth body (see --body)"))
    table = Table(title="errors against the truth (RMS / 95th percentile; maxima in --json)",
                  title_justify="left")  # fmt: skip
    for col in ("component", "poses", "n", "pos mm", "rot deg", "pred mm", "NEES ok",
                "over limit", "missed"):  # fmt: skip
        table.add_column(col, justify="left" if col in ("component", "poses") else "right",
                         no_wrap=True)  # fmt: skip
    last = None
    for s in stats:
        name = f"{s.object}/{s.component}"
        table.add_row(
            name if name != last else "",
            s.group,
            str(s.n),
            f"{s.pos_rms_mm:.2f} / {s.pos_p95_mm:.2f}",
            f"{s.rot_rms_deg:.3f} / {s.rot_p95_deg:.3f}",
            f"{s.predicted_pos_rms_mm:.2f}",
            f"{100 * s.nees_in_band:.1f} %",
            str(s.over_limit),
            str(s.missed_flags),
        )
        last = name
    console.print(table)
    lo, hi = NEES_BAND_6
    console.print("pred mm: the RMS position error the covariances predicted. NEES ok: "
                  f"inside chi-square(6)'s two-sided 95 % band [{lo:.2f}, {hi:.2f}], where a "
                  "consistent covariance puts 95 % of poses. missed: poses over the limit "
                  "published as within it (the live flag used the daemon's limits; from a "
                  "replay or echo file without them, give --limit-mm / --limit-deg).")  # fmt: skip


def _json_doc(
    args: argparse.Namespace,
    alignment: Alignment,
    errors: list[ComponentErrors],
    stats: list[GroupStats],
    unmatched: list[tuple[str, str]],
) -> dict[str, object]:
    return {
        "poses": str(args.poses),
        "truth": str(args.truth),
        "alignment": {
            "time_offset_ns": alignment.time_offset_ns,
            "fitted_time": alignment.fitted_time,
            "fitted_frame": alignment.fitted_frame,
            "T_truth_world": alignment.T_truth_world.tolist(),
            "fit_rms_mm": alignment.fit_rms_mm,
            "fit_poses": alignment.fit_poses,
        },
        "bodies": {f"{e.object}/{e.component}": e.body for e in errors},
        "without_truth": {f"{e.object}/{e.component}": e.without_truth for e in errors},
        "unmatched": [f"{o}/{c}" for o, c in unmatched],
        "groups": [s.to_dict() for s in stats],
    }


def _write_errors(path: Path, errors: list[ComponentErrors]) -> None:
    with open(path, "w") as out:
        for e in errors:
            nees = e.nees()
            for k in range(len(e.t_ns)):
                out.write(json.dumps({
                    "object": e.object,
                    "component": e.component,
                    "t_ns": int(e.t_ns[k]),
                    "group": str(e.group[k]),
                    "pos_err_mm": round(float(e.pos_mm[k]), 6),
                    "rot_err_deg": round(float(e.rot_deg[k]), 6),
                    "err_rot_rad": e.series.err_rot_rad[k].round(9).tolist(),
                    "err_pos_m": e.series.err_pos_m[k].round(9).tolist(),
                    "predicted_pos_mm": round(float(e.predicted_pos_mm[k]), 6),
                    "nees": round(float(nees[k]), 6),
                    "accuracy_ok": bool(e.series.accuracy_ok[k]),
                }, separators=(",", ":")) + "\n")  # fmt: skip
