"""`hybridd survey CAPTURE...`: where metal bends the magnetic field, as distortion zones.

Set the transmitter on a stand at the height it is worn, near the machines
to survey, and record (`hybridd run --record`) while the fixture is carried
around it within the tracker's range (0.2-0.7 m), up and down and turned,
with the laser in sight. Move the stand on (at least 0.5 m: a stand is
found where the transmitter the readings imply stays put for 10 s or more),
and go on; one capture or several. This fits the readings' errors
(`hybridd.calibration.survey`) and prints, per stand, its readings and
their error, then each zone found with its formal 1-sigma, how far its
centre is from the surveyed ground, the background error everywhere and
the zones tried and left out. `--out FILE` writes the zones as
`[[estimator.distortion_zone]]` tables to append to the configuration.

The stand's own pose is fitted too, so a bend that is the same over a whole
stand's tour looks like the stand standing elsewhere: carry the fixture
from the bend to undisturbed ground around each stand where you can, or the
fitted peak comes out low.

Exit 0; 1 if no stand was found or no zone is above the thresholds (the
background is printed either way); 2 for a file that is not a capture, a
capture whose configuration or records cannot be read, an unknown
--object, or an --out that cannot be written.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from hybridd.calibration.survey import (
    SurveyFit,
    SurveyReadings,
    reading_errors,
    readings_in_sight,
    stands_of,
    survey,
)
from hybridd.config.toml_out import dumps
from hybridd.fusion.tracker import ObservationRecorder, Tracker
from hybridd.recording.capture import (
    CaptureConfigError,
    CaptureError,
    plan_of,
    read_capture,
    record_from_json,
)

PROG = "hybridd survey"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "survey",
        help="fit distortion zones to captures of a transmitter on a stand",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("captures", type=Path, nargs="+", metavar="CAPTURE",
                   help="captures (hybridd run --record) of the survey")  # fmt: skip
    p.add_argument("--object", default=None, help="the object carried (default: the only one)")
    p.add_argument("--out", type=Path, default=None, help="the zones found, TOML")
    p.add_argument("--max-zones", type=int, default=3, help="zones looked for (default 3)")
    p.add_argument("--min-peak-mm", type=float, default=5.0,
                   help="a zone is kept if its peak reaches this ... (default 5)")  # fmt: skip
    p.add_argument("--min-peak-deg", type=float, default=0.75,
                   help="... or this (default 0.75)")  # fmt: skip
    p.set_defaults(func=run)


def _refuse(message: str) -> int:
    print(f"{PROG}: {message}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    if args.max_zones < 1:
        return _refuse(f"--max-zones must be 1 or more, not {args.max_zones}")
    parts: list[SurveyReadings] = []
    for path in args.captures:
        try:
            readings = _readings(path, args.object)
        except CaptureConfigError as exc:
            print("\n".join(exc.lines), file=sys.stderr)
            return 2
        except (OSError, ValueError) as exc:  # CaptureError among them
            return _refuse(str(exc))
        print(f"{path}: {len(readings)} reference readings with the laser's fixture around them")
        parts.append(readings)
    readings, stands = stands_of(parts)
    try:
        fit = survey(
            readings, stands, max_zones=args.max_zones,
            min_peak_mm=args.min_peak_mm, min_peak_deg=args.min_peak_deg,
        )  # fmt: skip
    except ValueError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 1
    _report(fit, readings)
    if args.out is not None and fit.zones:
        head = (f"# hybridd survey {' '.join(map(str, args.captures))}: {len(fit.zones)} "
                "zone(s)\n# append to the configuration\n")  # fmt: skip
        tables = dumps({"estimator": {"distortion_zone": [z.table() for z in fit.zones]}})
        tables = tables.removeprefix("[estimator]\n").lstrip("\n")
        try:
            args.out.write_text(head + tables + "\n")
        except OSError as exc:
            return _refuse(f"--out {args.out}: {exc.strerror or exc}")
        print(f"wrote {args.out}")
    return 0 if fit.zones else 1


def _readings(path: Path, name: str | None) -> SurveyReadings:
    """The capture's reference readings of the object carried, with its fixture's poses."""
    header, events = read_capture(path)
    _, specs = plan_of(header, str(path))
    names = [o.name for o in specs.objects]
    name = name or (names[0] if len(names) == 1 else None)
    if name not in names:
        raise ValueError(
            f"{path}: name the object carried with --object, one of {', '.join(names)}"
        )
    (obj,) = [o for o in specs.objects if o.name == name]
    # the live run's clock mapping and frames
    tracker = Tracker(specs.lasers, [obj], ObservationRecorder)
    for n, ev in enumerate(events, 2):  # the header is line 1
        kind = ev["type"]
        try:
            if kind in ("laser", "magnetic"):
                tracker.on_record(ev["port"], record_from_json(ev), maybe_lost=bool(ev["lost"]))
            elif kind == "reset":
                tracker.reset_port(ev["port"])
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise CaptureError(f"{path}: event {n} ({kind}): malformed, {exc!r}") from None
    log = tracker.estimators[name]
    assert isinstance(log, ObservationRecorder)
    return readings_in_sight(log.observations, obj.estimator)


def _report(fit: SurveyFit, readings: SurveyReadings) -> None:
    print(f"{fit.readings} readings on {len(fit.stands)} stand(s); their error against the "
          f"fitted stands {fit.rms_mm:.1f} mm / {fit.rms_deg:.2f} deg RMS")  # fmt: skip
    for k, s in enumerate(fit.stands, 1):
        e_p, e_r = reading_errors(readings, s.idx, s.T_world_tx)
        rms_mm = 1e3 * float(np.sqrt(np.mean(np.sum(e_p**2, axis=1))))
        rms_deg = float(np.degrees(np.sqrt(np.mean(np.sum(e_r**2, axis=1)))))
        p = np.round(s.T_world_tx[:3, 3], 3).tolist()
        out = f", {s.outliers} left out" if s.outliers else ""
        print(f"  stand {k}: at {p} m, {s.seconds:.0f} s, {len(s.idx)} readings{out}; "
              f"error {rms_mm:.1f} mm / {rms_deg:.2f} deg RMS")  # fmt: skip
        for j, z in enumerate(fit.zones, 1):
            w = z.weight(readings.T_world_refrx[s.idx, :3, 3])
            low, high = float(w.min()), float(w.max())
            if high < 0.05:
                continue
            note = ""
            if low > 0.3 * high:  # a bend common to the tour moves the stand instead
                note = (f": the bend never falls below {100 * low / high:.0f} % of its "
                        "largest here, and a bend common to the whole tour looks like the "
                        "stand standing elsewhere, so the peak may come out low; carry the "
                        "fixture further from the bend around this stand")  # fmt: skip
            print(f"    zone {j}'s weight over its tour {low:.2f}-{high:.2f}{note}")
    for k, z in enumerate(fit.zones, 1):
        c = ", ".join(
            f"{v:.2f} +- {sd:.2f}" for v, sd in zip(z.centre_m, z.centre_sd_m, strict=True)
        )
        print(f"zone {k}: centre [{c}] m, sigma {z.sigma_m:.2f} +- {z.sigma_sd_m:.2f} m, peak "
              f"{z.pos_mm:.1f} +- {z.pos_sd_mm:.1f} mm and {z.rot_deg:.2f} +- {z.rot_sd_deg:.2f} "
              f"deg; {z.readings_inside} readings within a sigma of it")  # fmt: skip
        if z.nearest_m > 0.5 * z.sigma_m:
            print(f"  its centre is {z.nearest_m:.2f} m from the nearest surveyed reading: the "
                  "fit extrapolates; survey closer to it if you can")  # fmt: skip
    print(f"background (everywhere): {fit.background_mm:.1f} mm / {fit.background_deg:.2f} deg")
    for why in fit.rejected:
        print(f"left out: {why}")
    if not fit.zones:
        print("no zone found above the thresholds (--min-peak-mm, --min-peak-deg)")
