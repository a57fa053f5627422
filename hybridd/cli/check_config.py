"""`hybridd check-config FILE`: check a configuration file without running it.

Exit 0 if the daemon could run it; 2 with one line per problem otherwise,
`FILE: KEY: what is wrong` (unknown and missing keys, wrong types and
ranges, unknown laser names, duplicate receiver addresses, a fixture with
fewer than three PTs, calibration files that do not exist, camera
calibration files that are missing or no camera calibration, camera names
that clash with a component, ports that do not exist). A port that is not
plugged in yet is an error here (it is usually a typo in a by-id path);
`--allow-missing-ports` turns it into a warning, as `hybridd run` treats it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hybridd.config.load import load_config
from hybridd.config.problems import ConfigError, Problem
from hybridd.config.specs import plan


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "check-config",
        help="check a configuration file",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("file", type=Path)
    p.add_argument(
        "--allow-missing-ports",
        action="store_true",
        help="a port path that does not exist is a warning, not an error",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    file = str(args.file)
    try:
        loaded = load_config(args.file, ports_must_exist=not args.allow_missing_ports)
        plan(loaded.config, loaded.base_dir)
    except ConfigError as exc:
        for line in str(exc).splitlines():
            print(line, file=sys.stderr)
        return 2
    except ValueError as exc:  # the tracker refused what the checks let through
        print(Problem("", str(exc)).line(file), file=sys.stderr)
        return 2
    for w in loaded.warnings:
        print(w.line(file), file=sys.stderr)
    cfg = loaded.config
    n_comp = sum(1 + len(o.component) for o in cfg.object)
    n_cam = sum(len(o.camera) for o in cfg.object)
    cameras = f", {n_cam} camera(s)" if n_cam else ""
    print(
        f"{file}: ok: site {cfg.site.name!r}, {len(cfg.laser)} laser(s), "
        f"{len(cfg.object)} object(s), {n_comp} component(s){cameras}"
    )
    return 0
