"""The Zenoh options of the commands that talk to a running daemon, and their session.

`hybridd echo` and `hybridd status` connect like any Zenoh peer (`--connect
tcp/HOST:PORT`, scouting on by default), or take the daemon's `--config` to
connect to its listen endpoints and use its key prefix and site.
"""

from __future__ import annotations

import argparse
import json
import sys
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


def daemon_of(args: argparse.Namespace) -> Daemon:
    """The daemon `--config` describes (its listen endpoints made reachable from here), or
    the defaults; `--connect` added. Raises ConfigError for a configuration it cannot
    read."""
    found = Daemon(connect=list(args.connect))
    if args.config is None:
        return found
    loaded = load_config(args.config, ports_must_exist=False)
    z = loaded.config.zenoh
    local = [e.replace("0.0.0.0", "127.0.0.1").replace("[::]", "[::1]") for e in z.listen]
    return Daemon(z.key_prefix, loaded.config.site.name, local + list(z.connect) + found.connect)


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


def config_refused(exc: ConfigError) -> int:
    print(exc, file=sys.stderr)
    return 2
