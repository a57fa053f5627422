"""`hybridd status`: what in a status document is a problem, and what is not; what the
command says of a daemon that answers wrongly or falls silent (a stand-in daemon: a real
Zenoh queryable on loopback).

The command runs against a live daemon in `tests/test_daemon_e2e.py`."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import pytest
import zenoh
from e2e_helpers import free_tcp_port
from rich.console import Console

from hybridd.cli.status import render
from hybridd.daemon.status import problems

HEALTHY = {
    "v": 1, "site": "floor", "uptime_s": 3725.2, "ready": True,
    "ports": {
        "laser": {"role": "laser", "state": "streaming", "state_for_s": 3700.0, "records": 9,
                  "reconnects": 0, "last_error": "", "crc_errors": 3, "malformed": 1,
                  "phase_errors": 0, "address_errors": 0,
                  "sources": {"laser": {"rate_hz": 45.4, "jitter_ms": 0.2}}},
        "w1/magnetic": {"role": "magnetic", "state": "streaming", "state_for_s": 3700.0,
                        "records": 9, "reconnects": 1, "last_error": "", "crc_errors": 0,
                        "malformed": 0, "phase_errors": 2, "address_errors": 0,
                        "sources": {"rx1": {"rate_hz": 66.7, "jitter_ms": 0.1},
                                    "rx2": {"rate_hz": 66.6, "jitter_ms": 0.1}}},
    },
    "objects": {
        "w1": {"los": "bridged", "outage_ms": 2500.0, "placement": "placed", "poses": 10,
               "components": {
                   "head": {"published": 5, "rate_hz": 66.7, "source": "bridged",
                            "accuracy_ok": False, "age_ms": 12.0},
                   "left_hand": {"published": 5, "rate_hz": 66.7, "source": "bridged",
                                 "accuracy_ok": True, "age_ms": 7.0}}},
    },
    "tracker": {"records": 18, "unknown_port": 0, "poses": 10, "errors": 0},
    "queue": {"capacity": 4096, "depth": 0, "max_depth": 3, "enqueued": 18, "dropped": 0},
    "output": {"published": 10, "put_errors": 0, "status_published": 3, "queries": 0,
               "query_errors": 0},
    "cpu": {"percent": 12.0},
}  # fmt: skip


def _doc(**changes) -> dict:
    doc = copy.deepcopy(HEALTHY)
    for path, value in changes.items():
        *keys, last = path.split("__")
        d = doc
        for k in keys:
            d = d[k]
        d[last] = value
    return doc


def test_a_healthy_daemon_has_no_problem_even_out_of_sight_and_over_its_limit():
    # bad bytes counted and skipped, a worker bridged, a flag down: the daemon's normal work
    assert problems(HEALTHY) == []


def test_each_problem_is_named():
    doc = _doc(ready=False, queue__dropped=4, output__put_errors=2, output__query_errors=3,
               tracker__errors=1)  # fmt: skip
    doc["objects"]["w1"]["components"]["right_hand"] = {"published": 0, "rate_hz": 0.0,
        "source": None, "accuracy_ok": None, "age_ms": None}  # fmt: skip
    doc["ports"]["w1/magnetic"].update(state="silent", state_for_s=0.4, record_age_s=3.25,
                                       last_error="silent for 3 s")  # fmt: skip
    doc["ports"]["laser"].update(state="backoff", record_age_s=None, last_error="")
    doc["objects"]["w1"]["components"]["left_hand"]["age_ms"] = 1500.0
    doc["objects"]["w2"] = {"los": "magnetic-only", "outage_ms": None,
                            "placement": "awaiting-laser", "poses": 0,
                            "components": {"head": {"published": 0, "rate_hz": 0.0,
                                                    "source": None, "accuracy_ok": None,
                                                    "age_ms": None}}}  # fmt: skip
    doc["flight_recorder"] = {"dump_errors": 1, "last_error": "disk full"}
    assert problems(doc) == [
        "not ready: the devices have not all started, or no pose is out yet",
        "port laser: backoff, no data yet",
        "port w1/magnetic: silent, no data for 3.2 s: silent for 3 s",  # over its retries
        "w1/left_hand: no pose for 1.5 s",
        "w1/right_hand: nothing published",
        "w2: awaiting-laser",  # its components wait for it: not listed one by one
        "queue: 4 records dropped (the estimator fell behind) since the start",
        "tracker: 1 records the tracker failed on since the start",
        "output: 2 poses Zenoh refused since the start",
        "output: 3 queries answered with an error since the start",
        "flight_recorder: 1 flight-recorder dumps failed since the start (the last: disk full)",
    ]
    # how long is too long for a component is the caller's
    assert problems(_doc(objects__w1__components__head__age_ms=400.0), stale_ms=300.0) == [
        "w1/head: no pose for 0.4 s"
    ]


def test_the_view_shows_every_port_object_and_component_and_the_verdict():
    console = Console(width=100, record=True)
    console.print(render(HEALTHY, 1000.0))
    text = console.export_text()
    assert "floor: up 1:02:05, ready" in text
    for word in ("laser", "w1/magnetic", "66.7 x2", "w1/head", "w1/left_hand", "bridged",
                 "over limit", "healthy"):  # fmt: skip
        assert word in text, (word, text)
    rows = {
        cells[1]: cells[2:-1]
        for line in text.splitlines()
        if (cells := [c.strip() for c in line.split("│")])[0] == "" and len(cells) > 2
    }
    # state, for s, records, Hz, bad (every kind of bad record summed), reconnects
    assert rows["laser"] == ["streaming", "3700.0", "9", "45.4", "4", "0"]
    assert rows["w1/magnetic"] == ["streaming", "3700.0", "9", "66.7 x2", "2", "1"]
    console = Console(width=100, record=True)
    console.print(render(_doc(queue__dropped=1), 1000.0))
    text = console.export_text()
    assert "problems:" in text and "1 records dropped" in text


def _stand_in(endpoint: str, answers: dict):
    """A Zenoh peer listening on `endpoint` whose `hybridd/<site>/state` queryables answer
    as `answers` says: a document (a reply) or bytes (an error reply)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    session = zenoh.open(conf)

    def answer(site: str, what):
        def on_query(q) -> None:
            if isinstance(what, bytes):
                q.reply_err(what)
            else:
                q.reply(f"hybridd/{site}/state", json.dumps({"status": what}))

        return on_query

    kept = [session.declare_queryable(f"hybridd/{site}/state", answer(site, what))
            for site, what in answers.items()]  # fmt: skip
    return session, kept


def _status(endpoint: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hybridd", "status", "--connect", endpoint, "--no-scouting",
         "--timeout", "1", *args], capture_output=True, text=True, timeout=60,
    )  # fmt: skip


def test_what_answers_wrongly_is_said_and_a_silent_daemon_is_not_healthy():
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    session, _kept = _stand_in(endpoint, {"floor": HEALTHY, "broken": b"boom",
                                          "odd": {**HEALTHY, "ports": []}})  # fmt: skip
    try:
        with ThreadPoolExecutor(3) as pool:  # each a child process of its own, side by side
            floor, broken, odd, watched, both = pool.map(lambda a: _status(endpoint, *a), (
                ("--site", "floor"),
                ("--site", "broken"),
                ("--site", "odd"),  # drawn, it would crash the view
                # followed: the first document from the state, then nothing more published
                ("--site", "floor", "--watch", "--seconds", "3"),
                ("--site", "floor", "--watch", "--json"),
            ))  # fmt: skip
    finally:
        session.close()
    assert floor.returncode == 0 and "healthy" in floor.stdout, floor.stderr
    assert broken.returncode == 1 and "answered an error: boom" in broken.stderr, broken.stderr
    assert odd.returncode == 1 and "not a status document" in odd.stderr, odd.stderr
    assert "Traceback" not in odd.stderr
    assert watched.returncode == 1, (watched.stdout, watched.stderr)
    assert "no status from floor for" in watched.stdout, watched.stdout
    assert both.returncode == 2 and "not allowed with" in both.stderr


def test_a_file_being_edited_still_names_its_daemon(tmp_path, capsys):
    """check-config refuses it (the daemon runs on the file it read): its site and Zenoh
    keys still say where to ask, with a warning; a file that is not TOML cannot."""
    import argparse

    from hybridd.cli._zenoh import daemon_of
    from hybridd.config.emulated import emulated_config
    from hybridd.config.problems import ConfigError
    from hybridd.config.toml_out import dumps

    doc = emulated_config({"laser": "/dev/null", "magnetic": "/dev/zero"},
                          listen=["tcp/0.0.0.0:17447"])  # fmt: skip
    doc["laser"][0]["baud"] = 115201  # no such line speed
    path = tmp_path / "hybridd.toml"
    path.write_text(dumps(doc))
    args = argparse.Namespace(config=path, connect=["tcp/10.0.0.9:7447"])
    d = daemon_of(args)
    assert (d.prefix, d.site) == ("hybridd", "shopfloor")
    assert d.connect == ["tcp/127.0.0.1:17447", "tcp/10.0.0.9:7447"]
    assert "laser[0].baud" in capsys.readouterr().err
    path.write_text(dumps(doc).replace("[site]", "[site"))
    with pytest.raises(ConfigError):
        daemon_of(args)
