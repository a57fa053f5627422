"""`pose_at` queries: a camera's or a component's world pose at any recent instant.

    <prefix>/<site>/<object>/<camera>/pose_at?t_ns=<host CLOCK_MONOTONIC ns>
    <prefix>/<site>/<object>/<camera>/pose_at?utc_ns=<ns since 1970, the payloads' t_utc_ns>
    <prefix>/<site>/<object>/<component>/pose_at?...     ([output] pose_at_history_s > 0)

An image is stamped when it is taken, in general between two fixture poses.
The daemon keeps each object's fixture poses of the last `history_s`
(`hybridd.fusion.pose_history`, fed from the tracker's output before the
publisher's queue, so a dropped publication does not leave a hole) and
answers with the fixture's pose interpolated to that instant, carried
through the camera's mount (`hybridd.fusion.rigid_mount`). Any other
component (a hand, a forklift) answers the same way from its own poses, when
the configuration keeps them (`[output] pose_at_history_s`): a robot asks for
a hand's pose at its own sensor's time stamp. The same payload
as a published pose, in the configured encoding, `seq` 0 (it is no
publication), `t_mono_ns` the asked instant. A pose at an instant the
tracker published is the published one, bit for bit.

Refused with an error reply (JSON `{"error", "key", "t_ns", "history_ns":
[first, last] | null}`): an instant outside the history, in a gap wider than
the camera's `max_gap_ms`, a missing or malformed parameter, a key that
names no camera. A wildcard key (`.../*/pose_at`) gets one reply per camera
it matches.

Pure: keys are matched with the function the caller passes (Zenoh's
`KeyExpr.intersects` in the daemon); answered on the event loop, which owns
the histories.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple

from hybridd.config.specs import CameraSpec
from hybridd.fusion.pose_history import OutsideHistoryError, PoseHistory
from hybridd.fusion.rigid_mount import RigidMount
from hybridd.output.keys import Keys
from hybridd.output.payload import Encoding, encode_pose
from hybridd.output.utc import UtcClock


class Reply(NamedTuple):
    """One reply to a query: a pose payload on `key`, or an error (`ok` False)."""

    key: str
    payload: bytes
    ok: bool


@dataclass(slots=True)
class CameraQueries:
    answered: int = 0
    refused: int = 0


@dataclass(frozen=True, slots=True)
class Target:
    """What a `pose_at` key answers: a camera (its fixture's history through its mount), or
    a component (its own history, `mount` None)."""

    object: str
    name: str  # the key's component: the camera's, or the component's own
    parent: str  # whose history is asked
    mount: RigidMount | None
    max_gap_ns: int

    @property
    def what(self) -> str:
        return "fixture" if self.mount is not None else "component"


def targets_for(
    cameras: Sequence[CameraSpec],
    components: Sequence[tuple[str, str]] = (),
    max_gap_ns: int = 100_000_000,
) -> list[Target]:
    """The cameras' targets, then one per (object, component) that is not also a camera."""
    out = [Target(c.object, c.name, c.mount.parent, c.mount, c.max_gap_ns) for c in cameras]
    taken = {(t.object, t.name) for t in out}
    out += [Target(o, n, n, None, max_gap_ns) for o, n in components if (o, n) not in taken]
    return out


def histories_for(
    cameras: Sequence[CameraSpec],
    components: Sequence[tuple[str, str]] = (),
    history_ns: int = 0,
) -> dict[tuple[str, str], PoseHistory]:
    """One history per (object, component) that carries cameras or answers its own
    `pose_at`, long enough for each."""
    spans: dict[tuple[str, str], int] = {}
    for c in cameras:
        k = (c.object, c.mount.parent)
        spans[k] = max(spans.get(k, 0), c.history_ns)
    if history_ns > 0:
        for k in components:
            spans[k] = max(spans.get(k, 0), history_ns)
    return {k: PoseHistory(span) for k, span in spans.items()}


def instant_of(parameters: Mapping[str, str], utc_offset_ns: int) -> int:
    """The monotonic instant asked for (`t_ns` or `utc_ns`); ValueError saying what is wrong."""
    given = [k for k in ("t_ns", "utc_ns") if k in parameters]
    if len(given) != 1:
        raise ValueError("give exactly one of the parameters t_ns (host monotonic) and utc_ns")
    text = parameters[given[0]].strip()
    try:
        t = int(text)
    except ValueError:
        raise ValueError(f"{given[0]}={text!r} is not an integer number of ns") from None
    return t if given[0] == "t_ns" else t - utc_offset_ns


class PoseAt:
    """Answers `pose_at` queries from the histories the pipeline feeds."""

    def __init__(
        self,
        keys: Keys,
        targets: Sequence[Target],
        histories: Mapping[tuple[str, str], PoseHistory],
        encoding: Encoding,
        utc: UtcClock,
    ) -> None:
        self.keys = keys
        self.targets = list(targets)
        self.histories = histories
        self.encoding: Encoding = encoding
        self.utc = utc
        self.stats = {(t.object, t.name): CameraQueries() for t in self.targets}

    def set_targets(self, targets: Sequence[Target]) -> None:
        """Answer for `targets` from now on (a reload added or removed objects); the counts
        of those kept carry on."""
        self.targets = list(targets)
        self.stats = {(t.object, t.name): self.stats.get((t.object, t.name), CameraQueries())
                      for t in self.targets}  # fmt: skip

    def _error(self, key: str, message: str, t_ns: int | None, h: PoseHistory | None) -> Reply:
        span = [h.first_ns, h.last_ns] if h is not None and len(h) else None
        doc = {"error": message, "key": key, "t_ns": t_ns, "history_ns": span}
        return Reply(key, json.dumps(doc, separators=(",", ":")).encode(), False)

    def answer(self, matches: Callable[[str], bool], parameters: Mapping[str, str]) -> list[Reply]:
        """The replies to a query whose key expression `matches` a key."""
        hit = [t for t in self.targets if matches(self.keys.pose_at(t.object, t.name))]
        if not hit:
            names = ", ".join(f"{t.object}/{t.name}" for t in self.targets) or "none"
            message = f"the key names nothing that answers pose_at (these do: {names})"
            return [self._error("", message, None, None)]
        try:
            t_ns = instant_of(parameters, self.utc.offset_ns)
        except ValueError as exc:
            for t in hit:
                self.stats[(t.object, t.name)].refused += 1
            keys = [self.keys.pose_at(t.object, t.name) for t in hit]
            return [self._error(k, str(exc), None, None) for k in keys]
        out = []
        for t in hit:
            key = self.keys.pose_at(t.object, t.name)
            h = self.histories.get((t.object, t.parent))
            st = self.stats[(t.object, t.name)]
            try:
                if h is None:
                    raise OutsideHistoryError(f"no {t.what} poses kept")
                pose = h.at(t_ns, t.max_gap_ns)
            except OutsideHistoryError as exc:
                st.refused += 1
                out.append(self._error(key, str(exc), t_ns, h))
                continue
            if t.mount is not None:
                pose = t.mount.apply(pose)
            payload = encode_pose(pose, self.keys.site, 0, self.utc.offset_ns, self.encoding)
            st.answered += 1
            out.append(Reply(key, payload, True))
        return out
