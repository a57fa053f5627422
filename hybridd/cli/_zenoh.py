"""The Zenoh options of the commands that talk to a running daemon, and their session.

`hybridd echo` and `hybridd status` connect like any Zenoh peer (`--connect
tcp/HOST:PORT`, scouting on by default), or take the daemon's `--config` to
connect to its listen endpoints and use its key prefix and site.
"""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from hybridd.config.load import load_config
from hybridd.config.problems import ConfigError


def add_zenoh_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT")
    p.add_argument("--mode", choices=["peer", "client"], default="peer")
    p.add_argument("--no-scouting", action="store_true", help="multicast and gossip scouting off")
    p.add_argument("--config", type=Path, help="the daemon's configuration: connect to it")


@dataclass
class Daemon:
    """Where the daemon is: its key prefix and site (None: any), and endpoints to connect."""

    prefix: str = "hybridd"
    site: str | None = None
    connect: list[str] = field(default_factory=list)


def _reachable(listen: list[str]) -> list[str]:
    return [e.replace("0.0.0.0", "127.0.0.1").replace("[::]", "[::1]") for e in listen]


def daemon_of(args: argparse.Namespace) -> Daemon:
    """The daemon `--config` describes (its listen endpoints made reachable from here), or
    the defaults; `--connect` added. A file being edited (that check-config refuses, while
    the daemon runs on the one it read) is read for its Zenoh keys alone, with a warning:
    that is when its status matters. Raises ConfigError for a file that is not TOML."""
    found = Daemon(connect=list(args.connect))
    if args.config is None:
        return found
    try:
        loaded = load_config(args.config, ports_must_exist=False)
    except ConfigError as exc:
        return _leniently(args.config, exc, found.connect)
    z = loaded.config.zenoh
    return Daemon(z.key_prefix, loaded.config.site.name,
                  _reachable(z.listen) + list(z.connect) + found.connect)  # fmt: skip


def _leniently(path: Path, refused: ConfigError, connect: list[str]) -> Daemon:
    """`[site] name` and `[zenoh]` from a file check-config refuses, as far as they read."""
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        raise refused from None
    site, z = doc.get("site", {}), doc.get("zenoh", {})

    def strings(v: object) -> list[str]:
        return [e for e in v if isinstance(e, str)] if isinstance(v, list) else []

    name = site.get("name") if isinstance(site, dict) else None
    z = z if isinstance(z, dict) else {}
    prefix = z.get("key_prefix", "hybridd")
    first = refused.problems[0].line(refused.file) if refused.problems else str(refused)
    print(f"warning: {first}: the file does not pass check-config; its daemon is asked as "
          "the file names it", file=sys.stderr)  # fmt: skip
    return Daemon(
        prefix if isinstance(prefix, str) else "hybridd",
        name if isinstance(name, str) else None,
        _reachable(strings(z.get("listen"))) + strings(z.get("connect")) + connect,
    )


def open_session(args: argparse.Namespace, connect: list[str], prog: str):
    """A Zenoh session by the options, or None (the reason printed)."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(args.mode))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if args.listen:
        conf.insert_json5("listen/endpoints", json.dumps(args.listen))
    scouting = "false" if args.no_scouting else "true"
    conf.insert_json5("scouting/multicast/enabled", scouting)
    conf.insert_json5("scouting/gossip/enabled", scouting)
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        print(f"{prog}: cannot open a Zenoh session: {exc}", file=sys.stderr)
        return None


def config_refused(exc: ConfigError, prog: str) -> int:
    print(exc, file=sys.stderr)
    print(f"{prog}: the daemon's file cannot be read; ask it with --connect ENDPOINT and "
          "--site SITE instead", file=sys.stderr)  # fmt: skip
    return 2
