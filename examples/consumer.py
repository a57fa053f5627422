"""What a hybridd consumer needs without hybridd: its Zenoh configuration, the pose payload.

`add_zenoh_args` and `zenoh_config`: the options for where the daemon is, and
a Zenoh configuration that connects there, scouting on or off. `decode`:
hybridd's pose payload (version 1) in either of its encodings, JSON
(`{"v": 1, ...}`, the default) or the 196-byte binary form, struct
`<BBBxQqq3d4d3f3ff21f`, as hybridd's README documents them. Both give the
same dictionary: `seq`, `t_mono_ns`, `t_utc_ns`, `pos_m`, `quat_wxyz`,
`vel_m_s`, `angvel_rad_s`, `cov` (6x6 row by row, rotation then position,
world frame), `source`, `bridged_ms` (None: never seen by the laser) and
`accuracy_ok`.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Sequence

SOURCES = ("laser", "bridged", "magnetic-only", "stale")
BINARY = struct.Struct("<BBBxQqq3d4d3f3ff21f")
_UPPER = [(i, j) for i in range(6) for j in range(i, 6)]  # the binary covariance's order


def add_zenoh_args(ap) -> None:
    """The options every example takes: where the daemon is, and its key prefix and site."""
    ap.add_argument("--connect", action="append", default=[], metavar="ENDPOINT")
    ap.add_argument("--no-scouting", action="store_true")
    ap.add_argument("--prefix", default="hybridd")
    ap.add_argument("--site", default="shopfloor")


def zenoh_config(connect: Sequence[str], no_scouting: bool):
    """A Zenoh configuration that connects to `connect` (if any), without scouting if asked."""
    import zenoh

    conf = zenoh.Config()
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if no_scouting:
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("scouting/gossip/enabled", "false")
    return conf


def decode(payload: bytes) -> dict:
    """A pose payload's fields, from either encoding."""
    if payload[:1] == b"{":
        d = json.loads(payload)
        keys = ("seq", "t_mono_ns", "t_utc_ns", "pos_m", "quat_wxyz", "vel_m_s",
                "angvel_rad_s", "cov", "source", "bridged_ms", "accuracy_ok")  # fmt: skip
        return {k: d[k] for k in keys}
    f = BINARY.unpack(payload)
    cov = [0.0] * 36
    for (i, j), c in zip(_UPPER, f[20:41], strict=True):
        cov[6 * i + j] = cov[6 * j + i] = c
    bridged = f[19]
    return {
        "seq": f[3],
        "t_mono_ns": f[4],
        "t_utc_ns": f[5],
        "pos_m": list(f[6:9]),
        "quat_wxyz": list(f[9:13]),
        "vel_m_s": list(f[13:16]),
        "angvel_rad_s": list(f[16:19]),
        "cov": cov,
        "source": SOURCES[f[1]],
        "bridged_ms": None if math.isnan(bridged) else bridged,
        "accuracy_ok": bool(f[2] & 1),
    }
