"""The status document: what `<prefix>/<site>/status` carries and the state query returns.

Version 1, JSON:

    {"v": 1, "site", "t_mono_ns", "t_utc_ns", "uptime_s", "ready",
     "ports": {PORT: {"role": "laser"|"magnetic", "object", "url", "state_for_s",
                      "record_age_s",   # since its last data record; null before one
                      ...the transport's counters (PortStats.as_dict): "state",
                      "opens", "reconnects", "silences", "records", "crc_errors",
                      ..., "sources": {SRC: {"rate_hz", "jitter_ms"}}}},
     "objects": {OBJ: {"los": "laser"|"bridged"|"magnetic-only",
                       "outage_ms": float|null,   # since the laser last saw it; 0 in LOS
                       "placement": "awaiting-laser"|"awaiting-transmitter"|"placed",
                       "poses": int, "estimator": {...EstimatorStats},
                       "components": {COMP: {"published", "rate_hz", "source",
                                             "accuracy_ok", "age_ms",
                                             "pose_at_answered", "pose_at_refused"}},
                       "cameras": {CAM: {"on", "history_ns": [first, last] | null,
                                         "pose_at_answered", "pose_at_refused"}}}},
     "tracker": {"records", "unknown_port", "bad_readings", "poses", "errors"},
     "queue": {"capacity", "depth", "max_depth", "enqueued", "dropped"},
     "output": {"published", "put_errors", "status_published", "queries", "query_errors",
                "ros2_published"},
     "cpu": {"process_s", "percent", "max_rss_mib",
             "gc_collections", "gc_max_pause_ms"},   # since the previous status
     "reload": {"count", "applied", "last", "problems"},   # SIGHUP's (hybridd.daemon.reload)
     "flight_recorder": {"seconds", "events", "newest_age_s", "dumps", "last_dump",
                         "dump_errors", "last_error"}}   # when it is on

`problems` reads a document as an operator would (`hybridd status`).

Port names are the laser names and `<object>/magnetic`. A camera is also
one of its object's components (its publications); `cameras` (only for an
object that has some) adds the component it is mounted on, the span of the
fixture poses its `pose_at` queries can reach, and how many it answered; a
component that answers its own `pose_at` (`[output] pose_at_history_s`) has
its counts in its `components` entry.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from hybridd.daemon.app import Daemon

VERSION = 1


def _finite(x: float) -> float | None:
    return None if math.isinf(x) or math.isnan(x) else round(x, 3)


def status_document(d: Daemon, now_ns: int, cpu: Mapping[str, float]) -> dict[str, object]:
    ports = {}
    for pp in d.plan.ports:
        name = pp.settings.name
        st = d.ports[name].stats
        ports[name] = {
            "role": pp.role,
            "object": pp.object,
            "url": pp.settings.url,
            "state_for_s": round((now_ns - st.state_since_ns) / 1e9, 3) if st.state_since_ns else 0,
            # how long it has been without data, over its reconnects' states (null: none yet)
            "record_age_s": round((now_ns - st.last_record_ns) / 1e9, 3)
            if st.last_record_ns
            else None,
            **st.as_dict(),
        }
    objects = {}
    # the components answering their own pose_at (a camera's counts are under `cameras`)
    own_pose_at = {
        (t.object, t.name): d.pose_at.stats[(t.object, t.name)]
        for t in d.pose_at.targets
        if t.mount is None
    }
    for spec in d.plan.objects:
        est = d.tracker.estimators[spec.name]
        # the baselines (estimator mode paper / hold) report less than hybridd's estimator
        source_at = getattr(est, "source_at", None)
        los, outage_ms = source_at(now_ns) if source_at else ("unknown", math.inf)
        comps: dict[str, dict[str, object]] = {}
        for (obj, comp), cs in d.components.items():
            if obj != spec.name:
                continue
            last = cs.last
            comps[comp] = {
                "published": cs.seq,
                "rate_hz": round(cs.timing.rate_hz(), 2),
                "source": last.source if last else None,
                "accuracy_ok": last.accuracy_ok if last else None,
                "age_ms": round((now_ns - last.t_mono_ns) / 1e6, 1) if last else None,
            }
            q = own_pose_at.get((obj, comp))
            if q is not None:
                comps[comp]["pose_at_answered"] = q.answered
                comps[comp]["pose_at_refused"] = q.refused
        objects[spec.name] = {
            "los": los,
            "outage_ms": _finite(outage_ms),
            "placement": getattr(est, "placement", "unknown"),
            "poses": d.tracker.stats.per_object.get(spec.name, 0),
            "estimator": (
                dataclasses.asdict(est.stats)
                if dataclasses.is_dataclass(getattr(est, "stats", None))
                else {}
            ),
            "components": comps,
        }
        cams = _cameras(d, spec.name)
        if cams:
            objects[spec.name]["cameras"] = cams
    ts = d.tracker.stats
    return {
        "v": VERSION,
        "site": d.cfg.site.name,
        "t_mono_ns": now_ns,
        "t_utc_ns": now_ns + d.utc.offset_ns,
        "utc": d.utc.as_dict(now_ns),
        "uptime_s": round((now_ns - d.t_start_ns) / 1e9, 3),
        "ready": d.ready,
        "ports": ports,
        "objects": objects,
        "tracker": {
            "records": ts.records,
            "unknown_port": ts.unknown_port,
            "bad_readings": ts.bad_readings,
            "poses": ts.poses,
            "errors": d.pipeline.tracker_errors,
        },
        "queue": d.pipeline.stats.as_dict(len(d.pipeline.queue)),
        "output": d.output.stats.as_dict(),
        "cpu": dict(cpu),
        "reload": d.reloads.as_dict(),
        **_flight(d, now_ns),
    }


def _flight(d: Daemon, now_ns: int) -> dict[str, object]:
    """The `flight_recorder` block, if it is on."""
    f = d.flight
    if f is None:
        return {}
    ev = f.events
    kept_s = (ev[-1][0] - ev[0][0]) / 1e9 if ev else 0.0
    newest_age_s = round((now_ns - ev[-1][0]) / 1e9, 3) if ev else None
    block = {"seconds": round(kept_s, 3), "events": len(ev), "newest_age_s": newest_age_s,
             "dumps": f.dumps, "last_dump": f.last_dump, "dump_errors": f.dump_errors,
             "last_error": f.last_error}  # fmt: skip
    return {"flight_recorder": block}


def _cameras(d: Daemon, obj: str) -> dict[str, object]:
    out: dict[str, object] = {}
    for c in d.plan.cameras:
        if c.object != obj:
            continue
        h = d.histories.get((obj, c.mount.parent))
        q = d.pose_at.stats[(obj, c.name)]
        out[c.name] = {
            "on": c.mount.parent,
            "history_ns": [h.first_ns, h.last_ns] if h is not None and len(h) else None,
            "pose_at_answered": q.answered,
            "pose_at_refused": q.refused,
        }
    return out


def summary(doc: Mapping[str, object]) -> str:
    """One line for `systemctl status` (sd_notify STATUS=)."""
    ports = doc["ports"]
    assert isinstance(ports, dict)
    streaming = sum(1 for p in ports.values() if p["state"] == "streaming")
    objects = doc["objects"]
    assert isinstance(objects, dict)
    los = ", ".join(
        f"{k}: {v['los']}"
        + ("" if v.get("placement") in ("placed", "unknown") else f" ({v['placement']})")
        for k, v in objects.items()
    )
    out = doc["output"]
    assert isinstance(out, dict)
    return f"ports streaming {streaming}/{len(ports)}; {los}; published {out['published']}"


def problems(doc: Mapping[str, object], stale_ms: float = 1000.0) -> list[str]:
    """What in a status document an operator should act on, one line each; empty when
    the daemon is healthy. Line noise (bad bytes, counted and skipped) and a worker out
    of the laser's sight (bridged) are its normal work, not problems; a port that does
    not stream, an object never placed, a placed object's component silent for
    `stale_ms`, and anything lost or failed since the start are."""
    out: list[str] = []
    if not doc.get("ready"):
        out.append("not ready: the devices have not all started, or no pose is out yet")
    ports = doc.get("ports")
    for name, p in (ports if isinstance(ports, dict) else {}).items():
        if p["state"] != "streaming":
            why = f": {p['last_error']}" if p.get("last_error") else ""
            age = p.get("record_age_s")
            since = f"no data for {age:.1f} s" if age is not None else "no data yet"
            out.append(f"port {name}: {p['state']}, {since}{why}")
    objects = doc.get("objects")
    for obj, o in (objects if isinstance(objects, dict) else {}).items():
        if o["placement"] not in ("placed", "unknown"):
            out.append(f"{obj}: {o['placement']}")
            continue
        for comp, c in o["components"].items():
            if not c["published"]:
                out.append(f"{obj}/{comp}: nothing published")
            elif c["age_ms"] is not None and c["age_ms"] > stale_ms:
                out.append(f"{obj}/{comp}: no pose for {c['age_ms'] / 1e3:.1f} s")
    reload = doc.get("reload")
    said = {"refused": "refused", "restart needed": "not applied", "failed": "failed"}
    if isinstance(reload, dict) and reload.get("last") in said:
        how = f"the last reload {said[reload['last']]}, running on as before"
        out += [f"{how}: {p}" for p in reload.get("problems") or []] or [how]
    lost = (
        ("queue", "dropped", "records dropped (the estimator fell behind)"),
        ("tracker", "errors", "records the tracker failed on"),
        ("output", "put_errors", "poses Zenoh refused"),
        ("output", "query_errors", "queries answered with an error"),
        ("flight_recorder", "dump_errors", "flight-recorder dumps failed"),
    )
    for block, key, what in lost:
        b = doc.get(block)
        n = b.get(key, 0) if isinstance(b, dict) else 0
        if n:
            why = f" (the last: {b['last_error']})" if b.get("last_error") else ""
            out.append(f"{block}: {n} {what} since the start{why}")
    return out
