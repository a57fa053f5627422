"""`hybridd status`: is the running daemon tracking? Its status, as an operator reads it.

Asks the daemon's state queryable (`<prefix>/<site>/state`) and prints its
status document as tables: per port its state and for how long, records,
rate per source, bad bytes and reconnects; per object its line of sight,
outage and placement, and per component its source, rate, age and accuracy
flag; then the problems, if any (`hybridd.daemon.status.problems`: a port
that does not stream, an object not placed, a component gone silent,
anything dropped or failed since the start). `--watch` follows the status
the daemon publishes each second (and says when it falls silent); not on a
terminal, it prints one line a status instead (time, site, `healthy` or its
problems), a log of it. `--json` prints the document instead.
Give the daemon's `--config`, or `--connect` (and `--site`) as for `hybridd
echo`.

Exit status: 0 healthy, 3 problems (listed), 1 no daemon answered (or, with
`--watch`, it fell silent for `--timeout`), 2 a bad option or configuration.
In a monitoring script: `hybridd status --config /etc/hybridd/hybridd.toml
--quiet || alert`.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import queue
import sys
import time
from collections.abc import Mapping

from hybridd.cli._zenoh import add_zenoh_arguments, config_refused, daemon_of, open_session
from hybridd.config.problems import ConfigError
from hybridd.daemon.status import problems

PROG = "hybridd status"
UNHEALTHY = 3
LOS_COLOUR = {"laser": "green", "bridged": "yellow", "magnetic-only": "red"}
BAD_BYTES = ("crc_errors", "malformed", "phase_errors", "address_errors")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "status",
        help="the running daemon's health: ports, objects, components, problems",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_zenoh_arguments(p)
    p.add_argument("--site", default=None, help="the daemon's site (default: --config's, or any)")
    how = p.add_mutually_exclusive_group()
    how.add_argument("--json", action="store_true", help="print the status document as JSON")
    how.add_argument("--quiet", action="store_true", help="print only the problems")
    how.add_argument("--watch", action="store_true", help="follow the status live until Ctrl-C")
    p.add_argument("--seconds", type=float, default=0.0, help="--watch: stop after S seconds")
    p.add_argument(
        "--stale-ms",
        type=float,
        default=1000.0,
        help="a component with no pose for this long is a problem (default 1000)",
    )
    p.add_argument("--timeout", type=float, default=3.0, help="wait this long for an answer (s)")
    p.set_defaults(func=run)


def fmt(x: float | None, spec: str, missing: str = "-") -> str:
    """A figure by `spec`, or `missing` for none (None, NaN); also the demo's."""
    return missing if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def _duration(s: float) -> str:
    s = int(s)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def _rates(sources: Mapping) -> str:
    """Rates per source, one figure for sources that agree (a tracker's receivers)."""
    rates = [v["rate_hz"] for v in sources.values()]
    if not rates:
        return "-"
    if len(rates) > 1 and max(rates) - min(rates) < 0.5:
        return f"{rates[0]:.1f} x{len(rates)}"
    return " ".join(f"{r:.1f}" for r in rates)


def ports_table(doc: Mapping):
    """The ports of a status document, one row each (also the demo's)."""
    from rich.table import Table

    t = Table(title="ports", title_justify="left")
    for col in ("port", "state", "for s", "records", "Hz", "bad", "reconnects"):
        t.add_column(col, justify="left" if col in ("port", "state") else "right")
    for name, p in doc["ports"].items():
        if p["state"] == "streaming":  # for how long; else for how long without data
            state, for_s, rates = p["state"], p.get("state_for_s"), _rates(p["sources"])
        else:  # its rates would be the last session's
            state, for_s, rates = f"[red]{p['state']}[/]", p.get("record_age_s"), "-"
        t.add_row(name, state, fmt(for_s, ".1f"), str(p["records"]), rates,
                  str(sum(p[k] for k in BAD_BYTES)), str(p["reconnects"]))  # fmt: skip
    return t


def objects_table(doc: Mapping):
    """Every object's line of sight, outage and placement."""
    from rich.table import Table

    t = Table(title="objects", title_justify="left")
    for col in ("object", "line of sight", "outage s", "placement", "poses"):
        t.add_column(col, justify="right" if col in ("outage s", "poses") else "left")
    for obj, o in doc["objects"].items():
        colour = LOS_COLOUR.get(o["los"], "white")
        outage = o["outage_ms"] / 1e3 if o["outage_ms"] is not None else None
        placement = o["placement"] if o["placement"] in ("placed", "unknown") else (
            f"[red]{o['placement']}[/]"
        )  # fmt: skip
        t.add_row(obj, f"[{colour}]{o['los']}[/]", fmt(outage, ".1f", "never seen"), placement,
                  str(o["poses"]))  # fmt: skip
    return t


def components_table(doc: Mapping, stale_ms: float = math.inf):
    """Every component's latest pose: where it came from, how often, how old, trusted (a
    pose older than `stale_ms` dimmed, its rate left out: both are history)."""
    from rich.table import Table

    t = Table(title="components", title_justify="left")
    for col in ("component", "source", "Hz", "age ms", "accuracy", "published"):
        t.add_column(col, justify="left" if col in ("component", "source", "accuracy") else "right")
    for obj, o in doc["objects"].items():
        for comp, c in o["components"].items():
            ok = c["accuracy_ok"]
            flag = "-" if ok is None else ("ok" if ok else "[red]over limit[/]")
            source = c["source"] or "[dim]none yet[/]"
            colour = LOS_COLOUR.get(c["source"] or "", "white")
            old = c["age_ms"] is not None and c["age_ms"] > stale_ms
            if old:
                colour, flag = "dim", f"[dim]{flag}[/]"
            rate = "-" if old else f"{c['rate_hz']:.1f}"
            age = fmt(c["age_ms"], ".0f")
            t.add_row(f"{obj}/{comp}", f"[{colour}]{source}[/]", rate,
                      f"[red]{age}[/]" if old else age, flag, str(c["published"]))  # fmt: skip
    return t


def headline(doc: Mapping) -> str:
    """Site, uptime, readiness and the totals, one line."""
    cpu, out, q = doc.get("cpu") or {}, doc["output"], doc["queue"]
    ready = "ready" if doc.get("ready") else "[red]not ready[/]"
    parts = [
        f"[bold]{doc['site']}[/]: up {_duration(doc['uptime_s'])}, {ready}",
        f"{out['published']} published",
        f"queue {q['depth']}/{q['capacity']} ({q['dropped']} dropped)",
    ]
    if "percent" in cpu:
        parts.append(f"CPU {cpu['percent']:.0f} %")
    return ", ".join(parts)


def render(doc: Mapping, stale_ms: float):
    """The whole view of one status document."""
    from rich.console import Group

    found = problems(doc, stale_ms)
    verdict = (
        "[green]healthy[/]"
        if not found
        else "[red]problems:[/]\n" + "\n".join(f"  - {p}" for p in found)
    )
    return Group(
        headline(doc),
        ports_table(doc),
        objects_table(doc),
        components_table(doc, stale_ms),
        verdict,
    )


def is_status(doc: object) -> bool:
    """Has `doc` the shape of a status document (version 1), so the view can read it?"""
    return (
        isinstance(doc, dict)
        and all(isinstance(doc.get(k), dict) for k in ("ports", "objects", "output", "queue"))
        and all(isinstance(p, dict) for p in doc["ports"].values())
        and all(isinstance(o, dict) for o in doc["objects"].values())
    )


def _ask(session, key: str, timeout_s: float) -> tuple[list[dict], list[str]]:
    """The status documents of the daemons that answer the state query, and what those
    that answered something else said."""
    docs, errors = [], []
    for reply in session.get(key, timeout=timeout_s):
        if reply.ok is None:
            raw = reply.err.payload.to_bytes()
            errors.append(f"an error: {raw.decode(errors='replace')[:200]}")
            continue
        try:
            state = json.loads(reply.ok.payload.to_bytes())
        except (UnicodeDecodeError, json.JSONDecodeError):
            errors.append(f"{reply.ok.key_expr}: not JSON")
            continue
        status = state.get("status") if isinstance(state, dict) else None
        if is_status(status):
            docs.append(status)
        else:
            errors.append(f"{reply.ok.key_expr}: not a status document (version 1)")
    return sorted(docs, key=lambda d: str(d.get("site"))), errors


def _watch(session, daemon_key: str, args: argparse.Namespace) -> int:
    """Follow one daemon's status (the first that answers) until Ctrl-C or `--seconds`:
    its state queried first (a daemon may publish its status seldom: `status_hz`), then
    what it publishes. A daemon silent for `--timeout` is said to be, and the exit status
    is the last view's: 0 healthy, 3 problems, 1 silent."""
    from rich.console import Console, Group
    from rich.live import Live

    docs: queue.Queue[dict] = queue.Queue()

    def on_status(sample) -> None:  # a Zenoh thread: handed over, never rendered there
        try:
            doc = json.loads(sample.payload.to_bytes())
        except (UnicodeDecodeError, json.JSONDecodeError):
            return
        if is_status(doc):
            docs.put(doc)

    sub = session.declare_subscriber(f"{daemon_key}/status", on_status)
    last: dict | None = None
    silent_s = 0.0
    try:
        found, errors = _ask(session, f"{daemon_key}/state", args.timeout)
        if not found:
            return _nobody(f"{daemon_key}/state", args.timeout, errors)
        last = found[0]
        heard = time.monotonic()
        deadline = heard + args.seconds if args.seconds > 0 else math.inf

        def silence() -> str | None:
            if silent_s <= args.timeout:
                return None
            return f"no status from {last['site']} for {silent_s:.0f} s"

        def view():
            quiet = silence()
            shown = render(last, args.stale_ms)
            return shown if quiet is None else Group(shown, f"[red]{quiet}[/]")

        def line() -> str:  # not on a terminal (a log): one line a document, or silence
            what = silence() or "; ".join(problems(last, args.stale_ms)) or "healthy"
            return f"{time.strftime('%Y-%m-%dT%H:%M:%S')} {last['site']}: {what}"

        live = Live(view(), console=Console(), auto_refresh=False) if sys.stdout.isatty() else None
        with live or contextlib.nullcontext():
            if live is None:
                print(line(), flush=True)
            while time.monotonic() < deadline:
                try:
                    doc = docs.get(timeout=min(1.0, max(deadline - time.monotonic(), 0.01)))
                except queue.Empty:
                    doc = None
                fresh = doc is not None and doc.get("site") == last.get("site")  # not another's
                if fresh:
                    last, heard = doc, time.monotonic()
                silent_s = time.monotonic() - heard
                if live is not None:
                    live.update(view(), refresh=True)
                elif fresh or silent_s > args.timeout:
                    print(line(), flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        sub.undeclare()
    if last is None or silent_s > args.timeout:
        return 1
    return UNHEALTHY if problems(last, args.stale_ms) else 0


def _say_answers(key: str, errors: list[str]) -> None:
    """What answered `key` but not with a status document."""
    for e in errors:
        print(f"{PROG}: {key} answered {e}", file=sys.stderr)


def _nobody(key: str, timeout_s: float, errors: list[str]) -> int:
    if errors:  # something answered, but not a status
        _say_answers(key, errors)
        return 1
    print(f"{PROG}: no daemon answered on {key} within {timeout_s:g} s (not running, or not "
          "reachable: give its --config, or --connect its endpoint)", file=sys.stderr)  # fmt: skip
    return 1


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    try:
        daemon = daemon_of(args)
    except ConfigError as exc:
        return config_refused(exc, PROG)
    site = args.site or daemon.site or "*"
    session = open_session(args, daemon.connect, PROG)
    if session is None:
        return 1
    try:
        if args.watch:
            return _watch(session, f"{daemon.prefix}/{site}", args)
        key = f"{daemon.prefix}/{site}/state"
        docs, errors = _ask(session, key, args.timeout)
        if not docs:
            return _nobody(key, args.timeout, errors)
        _say_answers(key, errors)  # beside the daemons that did answer
        console = Console()
        unhealthy = False
        for doc in docs:
            found = problems(doc, args.stale_ms)
            unhealthy |= bool(found)
            if args.json:
                print(json.dumps(doc), flush=True)
            elif args.quiet:
                for p in found:
                    print(f"{doc['site']}: {p}", flush=True)
            else:
                console.print(render(doc, args.stale_ms))
        return UNHEALTHY if unhealthy else 0
    finally:
        session.close()
