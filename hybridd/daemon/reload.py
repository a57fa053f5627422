"""A configuration reloaded on SIGHUP (`systemctl reload hybridd`): what changed, and
whether the running daemon can take it.

Taken live, without dropping any other object's track (after a restart
each object waits for the laser to place it again, and a worker out of its
sight stays untracked until they come back):

- each fixture's and receiver component's accuracy limit
  (`accuracy_limit_mm`, `accuracy_limit_deg`; a camera's is its mount's,
  made with its object) and the surveyed distortion zones
  (`[[estimator.distortion_zone]]`), what a site tunes after a survey or a
  look at its flags;
- objects added (a forklift, a new worker's trackers: its port opened, its
  keys declared) and removed (its port stopped, its liveliness tokens gone);
- an object whose own settings changed, or whose calibration file's text did
  (recalibrated): it is tracked anew, its track starts again, the others'
  carry on. Objects are matched by name, not by their place in the file.

Everything else (the lasers, the estimator's noise, Zenoh, the outputs, the
service, ...) is read at start: a reload that changes any of it applies
nothing and names those keys, all or nothing, so the daemon never runs on
half of one file and half of another; `systemctl restart hybridd` takes
them. A file `check-config` refuses is refused with its problems, and the
daemon runs on as it was.
"""

from __future__ import annotations

import copy
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from hybridd.config.load import parse_config
from hybridd.config.model import HybriddConfig
from hybridd.config.specs import Plan, accuracy_limits, distortion_zones
from hybridd.fusion.tracker import Tracker
from hybridd.recording.capture import calibration_paths, plan_with_files

LIMIT_KEYS = ("accuracy_limit_mm", "accuracy_limit_deg")
MAX_NAMED = 12  # keys named in a refusal, at most


@dataclass
class ReloadPlan:
    """What a reload would change: `live`, the keys of kept objects and zones it can take
    now; objects `added`, `removed` and `remade` (by name; tracked anew); `restart`, the
    keys that need a restart (then nothing is taken)."""

    live: list[str] = field(default_factory=list)
    restart: list[str] = field(default_factory=list)
    added: list[str] = field(default_factory=list)
    removed: list[str] = field(default_factory=list)
    remade: list[str] = field(default_factory=list)

    @property
    def objects_change(self) -> bool:
        return bool(self.added or self.removed or self.remade)

    @property
    def changes(self) -> list[str]:
        """What taking it changes, for the log."""
        return [*self.live, *(f"{n} added" for n in self.added),
                *(f"{n} removed" for n in self.removed),
                *(f"{n} tracked anew" for n in self.remade)]  # fmt: skip


def _without_limits(obj: dict) -> dict:
    """A dumped object without the limits a reload takes live."""
    obj = copy.deepcopy(obj)
    for part in (obj.get("fixture", {}), *obj.get("component", [])):
        for k in LIMIT_KEYS:
            part.pop(k, None)
    return obj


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


def plan_reload(
    running: HybriddConfig, loaded: HybriddConfig, recalibrated: Collection[str] = ()
) -> ReloadPlan:
    """What taking `loaded` in place of `running` would change; `recalibrated`: the objects
    whose calibration files' text changed (the daemon reads them)."""
    a, b = running.model_dump(mode="json"), loaded.model_dump(mode="json")
    objs_a = {o["name"]: o for o in a.pop("object")}
    objs_b = {o["name"]: (i, o) for i, o in enumerate(b.pop("object"))}
    zones_a = a.get("estimator", {}).pop("distortion_zone", None)
    zones_b = b.get("estimator", {}).pop("distortion_zone", None)
    out = ReloadPlan(restart=differences(a, b))
    if zones_a != zones_b:
        out.live.append("estimator.distortion_zone")
    out.removed = [n for n in objs_a if n not in objs_b]
    for name, (i, ob) in objs_b.items():
        oa = objs_a.get(name)
        if oa is None:
            out.added.append(name)
        elif name in recalibrated or differences(_without_limits(oa), _without_limits(ob)):
            out.remade.append(name)
        else:
            out.live += differences(oa, ob, f"object[{i}]")
    out.live.sort()
    return out


def named(keys: list[str]) -> str:
    """Keys for a log line: the first `MAX_NAMED`, and how many more."""
    more = len(keys) - MAX_NAMED
    return ", ".join(keys[:MAX_NAMED]) + (f" and {more} more" if more > 0 else "")


def recalibrated(
    running: HybriddConfig, files: Mapping[str, str], new_files: Mapping[str, str]
) -> set[str]:
    """The objects of `running` whose calibration files (path as written -> text) read
    otherwise in `new_files` than in `files`: recalibrated under the same name."""
    return {o.name for o in running.object
            if any(files.get(p) != new_files.get(p) for p in calibration_paths(o))}  # fmt: skip


def reconfigure(tracker: Tracker, change: ReloadPlan, specs: Plan) -> None:
    """`change`'s objects into `tracker`: the removed and remade ones dropped, then the
    remade and added ones tracked anew from `specs` (the new configuration's plan), in that
    order: the live daemon's reload, and a replay at its `config` event."""
    for name in (*change.removed, *change.remade):
        tracker.remove_object(name)
    by_name = {o.name: o for o in specs.objects}
    for name in (*change.remade, *change.added):
        tracker.add_object(by_name[name])


def retune(tracker: Tracker, cfg: HybriddConfig) -> None:
    """`cfg`'s accuracy limits and distortion zones into the estimators of the objects
    `tracker` has: the live daemon's reload, and a replay at its `config` event."""
    zones = distortion_zones(cfg)
    for obj in cfg.object:
        if obj.name in tracker.estimators:
            tracker.retune(obj.name, accuracy_limits(obj), zones)


@dataclass
class Following:
    """A capture's configuration as a replay follows its `config` events: the one in force
    and its calibration files."""

    cfg: HybriddConfig
    files: dict[str, str]
    config_dir: Path

    def take(self, tracker: Tracker, text: str, files: dict[str, str] | None, where: str) -> None:
        """A `config` event into `tracker`, as the live daemon took it (`files`: the event's
        calibration files; None in older captures, which held the header's)."""
        cfg, problems = parse_config(text)
        if cfg is None:
            raise ValueError(f"the reloaded configuration does not parse: {problems[0].message}")
        files = self.files if files is None else files
        change = plan_reload(self.cfg, cfg, recalibrated(self.cfg, self.files, files))
        if change.restart:
            raise ValueError(f"a reload the daemon could not have taken: {named(change.restart)}")
        if change.objects_change:
            reconfigure(tracker, change, plan_with_files(cfg, files, self.config_dir, where))
        retune(tracker, cfg)
        self.cfg, self.files = cfg, files
