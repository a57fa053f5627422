"""`hybridd echo [KEYEXPR]`: print what hybridd publishes, as JSON lines.

Subscribes to KEYEXPR (default: every pose, `hybridd/**/pose`) and prints one
JSON object a line: a pose (either encoding, decoded) with its `key`, or the
status document. It joins late gracefully: the latest pose of every key
arrives at once (advanced subscriber with history, served by the daemon's
publisher caches). Connect it like any Zenoh peer (`--connect tcp/HOST:PORT`,
scouting on by default), or give the daemon's `--config` to connect to its
listen endpoints and use its key prefix and site.

`--at T_NS` asks instead of subscribing: a camera's or a component's pose at
that instant (host monotonic ns, or UTC ns with `--utc`) from its `pose_at`
queryable (default KEYEXPR: every one, `hybridd/**/pose_at`), one line per reply;
an error reply prints as `{"key", "error", ...}`. Exit 1 if no pose came.
"""

from __future__ import annotations

import argparse
import json
import queue
import sys
import threading
import time

from hybridd.cli._zenoh import add_zenoh_arguments, config_refused, daemon_of, open_session
from hybridd.config.problems import ConfigError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "echo",
        help="print published poses as JSON lines",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("key", nargs="?", default=None, help="key expression (default: all poses)")
    add_zenoh_arguments(p)
    p.add_argument("--count", type=int, default=0, help="stop after N samples")
    p.add_argument("--seconds", type=float, default=0.0, help="stop after S seconds")
    p.add_argument(
        "--at",
        type=int,
        default=None,
        metavar="T_NS",
        help="ask the pose_at queryables (cameras, components) for the pose at this instant (ns)",
    )
    p.add_argument("--utc", action="store_true", help="--at is UTC ns, not host monotonic")
    p.set_defaults(func=run)


def line_of(key: str, payload: bytes) -> str | None:
    """The JSON line for a sample: a decoded pose, a JSON document, or None."""
    from hybridd.output.payload import PayloadError, decode

    try:
        return json.dumps({"key": key, **decode(payload, key).to_dict()})
    except PayloadError:
        pass
    try:
        doc = json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError):
        return None
    return json.dumps({"key": key, **doc} if isinstance(doc, dict) else {"key": key, "value": doc})


def ask_pose_at(session, key: str, t_ns: int, utc: bool, timeout_s: float) -> int:
    """Print the replies of a pose_at query; 0 if a pose came, 1 if not."""
    selector = f"{key}?{'utc_ns' if utc else 't_ns'}={t_ns}"
    got = replies = 0
    for reply in session.get(selector, timeout=timeout_s):
        replies += 1
        if reply.ok is not None:
            text = line_of(str(reply.ok.key_expr), reply.ok.payload.to_bytes())
            got += text is not None
        else:
            raw = reply.err.payload.to_bytes()
            try:
                doc = json.loads(raw)
            except (UnicodeDecodeError, json.JSONDecodeError):
                doc = {"error": raw.decode(errors="replace")}
            doc = doc if isinstance(doc, dict) else {"error": doc}
            text = json.dumps({**doc, "key": doc.get("key") or key})
        if text is not None:
            print(text, flush=True)
    if not replies:  # nothing answered: say so, or a silent exit 1 tells nothing
        print(f"hybridd echo: no pose_at queryable answered {key} within {timeout_s:g} s (no "
              "daemon reached, or it keeps no poses for pose_at: no [[object.camera]] and "
              "[output] pose_at_history_s = 0)", file=sys.stderr)  # fmt: skip
    return 0 if got else 1


def run(args: argparse.Namespace) -> int:
    import zenoh.ext as zext

    try:
        daemon = daemon_of(args)
    except ConfigError as exc:
        return config_refused(exc, "hybridd echo")
    pose = "pose_at" if args.at is not None else "pose"
    if args.key:
        key = args.key
    elif daemon.site is None:
        key = f"{daemon.prefix}/**/{pose}"
    else:
        key = f"{daemon.prefix}/{daemon.site}/*/*/{pose}"
    session = open_session(args, daemon.connect, "hybridd echo")
    if session is None:
        return 1
    if args.at is not None:
        try:
            return ask_pose_at(session, key, args.at, args.utc, args.seconds or 5.0)
        finally:
            session.close()
    samples: queue.Queue[tuple[str, bytes]] = queue.Queue()
    try:
        sub = zext.declare_advanced_subscriber(
            session,
            key,
            history=zext.HistoryConfig(detect_late_publishers=True, max_samples=1),
        )

        def pump() -> None:  # a channel handler, read off the main thread
            while True:
                try:
                    s = sub.recv()
                except Exception:
                    return
                samples.put((str(s.key_expr), s.payload.to_bytes()))

        threading.Thread(target=pump, name="hybridd-echo", daemon=True).start()
        deadline = time.monotonic() + args.seconds if args.seconds > 0 else None
        n = 0
        while args.count <= 0 or n < args.count:
            timeout = None if deadline is None else deadline - time.monotonic()
            if timeout is not None and timeout <= 0:
                break
            try:
                k, payload = samples.get(timeout=timeout)
            except queue.Empty:
                break
            text = line_of(k, payload)
            if text is not None:
                print(text, flush=True)
                n += 1
    except KeyboardInterrupt:
        pass
    except BrokenPipeError:  # | head
        pass
    finally:
        session.close()
    return 0
