"""`hybridd run --config FILE`: the tracking service.

Reads the serial ports named in the configuration, fuses them and publishes
every component's pose over Zenoh until SIGTERM or SIGINT (then it stops the
devices, closes Zenoh and exits 0 within a second). A configuration error
exits 2 with one line per problem; a port that does not exist yet is only a
warning (the daemon waits for it). Under systemd (Type=notify) it reports
READY=1 once every device streams and the first poses are out, and pings the
watchdog from its event loop.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import signal
import sys
from pathlib import Path

from hybridd.cli._loop import run as run_loop
from hybridd.config.load import Loaded, load_config
from hybridd.config.problems import ConfigError, Problem
from hybridd.config.specs import plan

log = logging.getLogger("hybridd.daemon")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help="run the tracking service",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--config", "-c", type=Path, required=True, help="the configuration file")
    p.add_argument(
        "--record",
        type=Path,
        default=None,
        metavar="FILE",
        help="also write every record and pose to a capture file (hybridd replay)",
    )
    p.set_defaults(func=run)


def load_for_run(path: Path) -> Loaded | int:
    """The checked configuration, or 2 after printing its problems."""
    try:
        loaded = load_config(path, ports_must_exist=False)
        plan(loaded.config, loaded.base_dir)
    except ConfigError as exc:
        for line in str(exc).splitlines():
            print(line, file=sys.stderr)
        return 2
    except ValueError as exc:
        print(Problem("", str(exc)).line(str(path)), file=sys.stderr)
        return 2
    for w in loaded.warnings:
        print(w.line(str(path)), file=sys.stderr)
    return loaded


async def _main(loaded: Loaded, record: Path | None = None) -> tuple[int, bool]:
    from hybridd.daemon.app import Daemon  # zenoh is imported only when running

    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    daemon = Daemon(loaded)
    if record is not None:
        from hybridd.recording.capture import CaptureWriter

        try:
            writer = CaptureWriter(record, *daemon.capture_header, daemon.utc.offset_ns)
        except OSError as exc:  # before any port is opened
            print(f"hybridd run: --record {record}: {exc.strerror or exc}", file=sys.stderr)
            return 2, True
        daemon.record_to(writer)
    try:
        rc = await daemon.run(stop, reload_on_hup=True)
    except BaseExceptionGroup as eg:
        log.error("the daemon failed", exc_info=eg)
        rc = 1
    finally:
        if daemon.pipeline.recorder is not None:
            daemon.pipeline.recorder.close()
    return rc, daemon.closed_cleanly


def run(args: argparse.Namespace) -> int:
    loaded = load_for_run(args.config)
    if isinstance(loaded, int):
        return loaded
    logging.getLogger("hybridd").setLevel(min(logging.getLogger().level, logging.INFO))
    rc, _clean = run_loop(_main(loaded, args.record))
    # The interpreter's finalization is skipped, clean close or not: a Zenoh session that
    # would not close would hang it, and a Zenoh thread that calls back into Python while
    # it runs is unwound by CPython through pyo3's catch_unwind, which aborts the process
    # ("FATAL: exception not rethrown", seen once at a SIGTERM; pyo3 PR #4874), a crash to
    # systemd. Everything is written and closed by now: only the streams are flushed.
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)
