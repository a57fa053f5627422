"""`hybridd`: one entry point, one sub-command per job.

Each sub-command lives in its own module with an `add_parser(subparsers)`
that registers its arguments and a `run(args) -> int` that does the work.
Exit status: 0 success, 1 failure at run time, 2 a usage or configuration
error (argparse's convention, kept for the configuration too).
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
from collections.abc import Sequence

from hybridd import __version__
from hybridd.cli import (
    _signals,  # noqa: F401 (first: SIGUSR1 ignored before the imports below)
    calibrate,
    calibrate_beacons,
    calibrate_camera,
    check_config,
    config_schema,
    decode,
    demo,
    echo,
    evaluate,
    export,
    probe,
    reconstruct,
    replay,
    run,
    simulate,
    status,
    survey,
)

COMMANDS = (
    run,
    check_config,
    config_schema,
    echo,
    status,
    simulate,
    decode,
    probe,
    demo,
    calibrate,
    calibrate_beacons,
    survey,
    calibrate_camera,
    reconstruct,
    replay,
    evaluate,
    export,
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hybridd",
        description="Extended-range hybrid tracker: laser beacons + magnetic trackers, fused.",
    )
    parser.add_argument("--version", action="version", version=f"hybridd {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMANDS:
        module.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(
        level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr
    )
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `hybridd replay ... | head`: the reader is gone, which is fine
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no error at exit
        return 128 + signal.SIGPIPE


if __name__ == "__main__":
    sys.exit(main())
