"""The key expressions hybridd publishes on, in one place.

    <prefix>/<site>/<object>/<component>/pose    one pose per measurement (put)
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
    """(site, object, component) of a pose key, whatever the prefix; None if not one."""
    parts = key.split("/")
    if len(parts) < 5 or parts[-1] != "pose":
        return None
    return parts[-4], parts[-3], parts[-2]
