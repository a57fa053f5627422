"""A configuration reloaded on SIGHUP (`systemctl reload hybridd`): what changed, and
whether the running daemon can take it.

Taken live: each fixture's and receiver component's accuracy limit
(`accuracy_limit_mm`, `accuracy_limit_deg`; a camera's is its mount's, made
at start) and the surveyed distortion
zones (`[[estimator.distortion_zone]]`), what a site tunes after a survey or
a look at its flags, and what it should not have to drop its objects' tracks
for (after a restart each object waits for the laser to place it again).
Everything else (ports, objects, fixtures, calibration, the estimator's
noise, Zenoh, the outputs, a calibration file's contents, ...) is read at
start: a reload that changes any of it applies nothing and names those keys
(the daemon compares the calibration files' text itself: `Daemon._reload`),
all or nothing, so the daemon never runs on half of one file and half of
another; `systemctl restart hybridd` takes them. A file `check-config` refuses is refused with its
problems, and the daemon runs on as it was.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

from hybridd.config.model import HybriddConfig
from hybridd.config.specs import accuracy_limits, distortion_zones
from hybridd.fusion.tracker import Tracker

LIMIT_KEYS = ("accuracy_limit_mm", "accuracy_limit_deg")
MAX_NAMED = 12  # keys named in a refusal, at most


@dataclass
class ReloadPlan:
    """What a reload would change: `live`, the keys it can take now; `restart`, those that
    need a restart (then nothing is taken)."""

    live: list[str] = field(default_factory=list)
    restart: list[str] = field(default_factory=list)


def _without_live(doc: dict) -> dict:
    """A dumped configuration without the keys a reload takes live."""
    doc = copy.deepcopy(doc)
    doc.get("estimator", {}).pop("distortion_zone", None)
    for obj in doc.get("object", []):
        for part in (obj.get("fixture", {}), *obj.get("component", [])):
            for k in LIMIT_KEYS:
                part.pop(k, None)
    return doc


def differences(old: object, new: object, at: str = "") -> list[str]:
    """The dotted keys (`object[0].fixture.accuracy_limit_mm`) where two dumped
    configurations differ; a list of another length is one difference."""
    if isinstance(old, dict) and isinstance(new, dict):
        out: list[str] = []
        for k in sorted(old.keys() | new.keys()):
            key = f"{at}.{k}" if at else str(k)
            if k not in old or k not in new:
                out.append(key)
            else:
                out += differences(old[k], new[k], key)
        return out
    if isinstance(old, list) and isinstance(new, list) and len(old) == len(new):
        return [d for i, (a, b) in enumerate(zip(old, new, strict=True))
                for d in differences(a, b, f"{at}[{i}]")]  # fmt: skip
    return [] if old == new else [at]


def plan_reload(running: HybriddConfig, loaded: HybriddConfig) -> ReloadPlan:
    """What taking `loaded` in place of `running` would change."""
    a, b = running.model_dump(mode="json"), loaded.model_dump(mode="json")
    every = differences(a, b)
    restart = differences(_without_live(a), _without_live(b))
    return ReloadPlan(live=[k for k in every if k not in restart], restart=restart)


def named(keys: list[str]) -> str:
    """Keys for a log line: the first `MAX_NAMED`, and how many more."""
    more = len(keys) - MAX_NAMED
    return ", ".join(keys[:MAX_NAMED]) + (f" and {more} more" if more > 0 else "")


def retune(tracker: Tracker, cfg: HybriddConfig) -> None:
    """`cfg`'s accuracy limits and distortion zones into the estimators of the objects
    `tracker` has: the live daemon's reload, and a replay at its `config` event."""
    zones = distortion_zones(cfg)
    for obj in cfg.object:
        if obj.name in tracker.estimators:
            tracker.retune(obj.name, accuracy_limits(obj), zones)
