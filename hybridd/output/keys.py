"""The key expressions hybridd publishes on, in one place.

    <prefix>/<site>/<object>/<component>/pose    one pose per measurement (put)
    <prefix>/<site>/<object>/<camera>/pose_at    queryable: a camera's pose at an instant,
                                                 ?t_ns=<host monotonic ns> or ?utc_ns=<ns>
                                                 (interpolated, hybridd.daemon.pose_at)
    <prefix>/<site>/status                       health, status_hz and on port state changes
    <prefix>/<site>/state                        queryable: latest poses, stats, configuration
    <prefix>/<site>/@alive/daemon                liveliness: the daemon runs
    <prefix>/<site>/@alive/<object>              liveliness: the object is configured
    <prefix>/<site>/@alive/<object>/<component>  liveliness: the component is configured

The liveliness chunk starts with '@', so it is matched verbatim: `**` does
not reach into it, a subscriber to `hybridd/**` sees no liveliness keys, and
watching them takes `hybridd/<site>/@alive/**` (or `hybridd/*/@alive/**`).
"""

from __future__ import annotations

from dataclasses import dataclass

ALIVE = "@alive"


@dataclass(frozen=True, slots=True)
class Keys:
    prefix: str
    site: str

    @property
    def base(self) -> str:
        return f"{self.prefix}/{self.site}"

    def pose(self, obj: str, component: str) -> str:
        return f"{self.base}/{obj}/{component}/pose"

    @property
    def poses(self) -> str:
        """Every pose of the site."""
        return f"{self.base}/*/*/pose"

    def pose_at(self, obj: str, component: str) -> str:
        """A camera's or a component's pose at any recent instant (a queryable)."""
        return f"{self.base}/{obj}/{component}/pose_at"

    @property
    def poses_at(self) -> str:
        """Every pose_at queryable of the site."""
        return f"{self.base}/*/*/pose_at"

    @property
    def status(self) -> str:
        return f"{self.base}/status"

    @property
    def state(self) -> str:
        return f"{self.base}/state"

    def alive(self, *chunks: str) -> str:
        return "/".join([self.base, ALIVE, *chunks])

    @property
    def alive_all(self) -> str:
        return f"{self.base}/{ALIVE}/**"


def split_pose_key(key: str) -> tuple[str, str, str] | None:
    """(site, object, component) of a pose (or pose_at) key, whatever the prefix; None if not."""
    parts = key.split("/")
    if len(parts) < 5 or parts[-1] not in ("pose", "pose_at"):
        return None
    return parts[-4], parts[-3], parts[-2]
