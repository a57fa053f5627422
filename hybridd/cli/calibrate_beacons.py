"""`hybridd calibrate-beacons CAPTURE`: each beacon pair's survey, registered to one of them.

A floor of several beacon pairs needs each pair's `T_world_beacon`, and
where two pairs overlap their surveys must agree to the laser's own
accuracy, or each pair's fixes pull the head its own way (0.05 deg of yaw is
35 mm at 40 m). Record a session (`hybridd run --record`) while the fixture
is walked through every stretch two pairs both see, then run this on it:
each other pair is registered to the reference pair (`--reference`, default
the first [[laser]]) from the PTs both saw at the same instants
(`hybridd.calibration.beacons`), and its `T_world_beacon` follows from the
reference's.

Printed per pair: the cycles matched and the PT correspondences fitted (and
those left out), the fit's residual RMS, the points' spread along their
principal axes and the rotation's predicted error about each (a walk along
the overlap spans metres along it and centimetres across: the rotation
about the walk is pinned least; above 0.01 deg a warning says to walk a
curve, or bend and turn, there), the time offset between the two
controllers' epochs with the other's `latency_ms` that removes it, the
fitted `T_world_beacon`, and how far the configured one is from it over the
other pair's stretch. `--out FILE` writes, per pair, the fitted
`T_world_beacon` and `latency_ms` as TOML (`[NAME]`, the keys of that
[[laser]]'s table) to copy into the configuration; with exit 1, those of
the pairs that could be fitted.

Exit 0; 1 if a pair never saw the fixture together with the reference (or
only along a line); 2 for a file that is not a capture or a capture whose
configuration or records cannot be read, one laser only, an unknown
--reference, or an --out that cannot be written.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from hybridd.calibration.beacons import BeaconRegistration, register, sightings
from hybridd.cli._capture import refused
from hybridd.config.specs import transform_table
from hybridd.config.toml_out import dumps
from hybridd.geometry.se3 import pose_from_T
from hybridd.recording.capture import (
    CaptureError,
    plan_of,
    read_capture,
    record_from_json,
)
from hybridd.records import LaserCycle
from hybridd.timebase import LaserClock

PROG = "hybridd calibrate-beacons"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate-beacons",
        help="register the beacon pairs' surveys to one another, from a capture",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("capture", type=Path, help="a capture (hybridd run --record)")
    p.add_argument("--reference", default=None, help="the pair the others are registered to")
    p.add_argument("--out", type=Path, default=None, help="the fitted surveys, TOML")
    p.set_defaults(func=run)


def _refuse(message: str) -> int:
    print(f"{PROG}: {message}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    try:
        header, events = read_capture(args.capture)
        _, specs = plan_of(header, str(args.capture))
    except (OSError, ValueError) as exc:
        return refused(PROG, exc)
    lasers = {spec.port: spec for spec in specs.lasers}
    reference = args.reference or specs.lasers[0].port
    if reference not in lasers:
        return _refuse(f"--reference {reference!r}: the capture's lasers are {', '.join(lasers)}")
    if len(lasers) < 2:
        return _refuse(f"{args.capture}: one laser ({reference}): nothing to register")
    clocks = {port: LaserClock(spec.latency_ns, spec.byte_ns) for port, spec in lasers.items()}
    try:
        seen = sightings(_cycles(events, clocks), clocks)
    except CaptureError as exc:
        return _refuse(str(exc))
    except (KeyError, TypeError, ValueError, IndexError) as exc:  # a record's fields
        return _refuse(f"{args.capture}: a laser record cannot be read: {exc!r}")
    T_world_ref = lasers[reference].T_world_beacon
    status = 0
    fitted: dict[str, dict[str, object]] = {}
    print(f"{args.capture}: {len(seen[reference])} cycles of {reference} with PTs seen")
    for port in lasers:
        if port == reference:
            continue
        try:
            reg = register(reference, seen[reference], port, seen[port])
        except ValueError as exc:
            print(f"{port}: {exc}", file=sys.stderr)
            status = 1
            continue
        T_world = reg.T_world_other(T_world_ref)
        latency_ms = (lasers[port].latency_ns - reg.time_offset_ns) / 1e6
        _report(reg, T_world, lasers[port].T_world_beacon, seen[port], latency_ms)
        fitted[port] = {
            "latency_ms": round(latency_ms, 3),
            "T_world_beacon": transform_table(T_world, digits=7),
        }
    if args.out is not None and fitted:
        head = (f"# hybridd calibrate-beacons {args.capture}: registered to {reference}\n"
                "# copy each table's keys into the [[laser]] of that name\n")  # fmt: skip
        try:
            args.out.write_text(head + dumps(fitted) + "\n")
        except OSError as exc:
            return _refuse(f"--out {args.out}: {exc.strerror or exc}")
        print(f"wrote {args.out}")
    return status


def _cycles(
    events: Iterator[dict], clocks: dict[str, LaserClock]
) -> Iterator[tuple[str, LaserCycle]]:
    """The capture's laser cycles of the configured lasers, in recorded order; a device
    restart starts its clock mapping again, as it did live."""
    for n, ev in enumerate(events, 2):
        kind, port = ev["type"], ev.get("port")
        if port not in clocks:
            continue
        if kind == "reset":
            clocks[port].reset()
        elif kind == "laser":
            try:
                yield port, record_from_json(ev)  # type: ignore[misc]
            except (KeyError, TypeError, ValueError, IndexError) as exc:
                raise CaptureError(f"event {n} (laser): malformed, {exc!r}") from None


def _report(
    reg: BeaconRegistration,
    T_world: np.ndarray,
    T_world_configured: np.ndarray,
    seen: list,
    latency_ms: float,
) -> None:
    """What the fit found, and how far the configured survey is from it over the other pair's
    stretch."""
    ex = ", ".join(f"{1e3 * e:.0f}" for e in reg.extent_m)
    rot = ", ".join(f"{r:.4f}" for r in reg.rot_sigma_deg)
    print(f"{reg.other}: {reg.cycles} cycles matched, {reg.points} PTs fitted "
          f"({reg.rejected} left out), residual {reg.rms_mm:.2f} mm RMS")  # fmt: skip
    print(f"  spread {ex} mm along its principal axes; rotation about them to +- {rot} deg")
    if max(reg.rot_sigma_deg) > 0.01:
        print(f"  warning: the rotation is pinned to {max(reg.rot_sigma_deg):.3f} deg at best "
              "about one axis: walk a curve, or bend and turn, where both pairs see the "
              "fixture", file=sys.stderr)  # fmt: skip
    late = -reg.time_offset_ns / 1e6
    print(f"  its epochs came out {late:+.3f} ms late against {reg.reference}'s: "
          f"latency_ms {latency_ms:.3f} removes that")  # fmt: skip
    pos, q = pose_from_T(T_world)
    print(f"  T_world_beacon: translation_m {np.round(pos, 5).tolist()}, "
          f"quaternion_wxyz {np.round(q, 7).tolist()}")  # fmt: skip
    # where the overlap is: the other pair's matched points, in the world by the fit
    pts_beacon = np.array([p for s in seen for p in s.pts_beacon_m.values()])
    pts_fit = pts_beacon @ T_world[:3, :3].T + T_world[:3, 3]
    pts_cfg = pts_beacon @ T_world_configured[:3, :3].T + T_world_configured[:3, 3]
    d_mm = 1e3 * np.linalg.norm(pts_cfg - pts_fit, axis=1)
    d_rot = Rotation.from_matrix(T_world_configured[:3, :3] @ T_world[:3, :3].T).magnitude()
    print(f"  the configured survey is {math.degrees(d_rot):.4f} deg and "
          f"{np.median(d_mm):.2f} mm (median; up to {d_mm.max():.2f}) from it where "
          f"{reg.other} saw the fixture")  # fmt: skip
