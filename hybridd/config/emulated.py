"""The configuration of the emulated shop floor (`hybridd simulate`), with its ports filled in.

The demo, the end-to-end tests and the benchmarks run the daemon against the
emulator; this builds their configuration from the emulator's own site (the
survey, the fixture, the true X as if calibrated) so it always matches the
scenario. It is the example file (`config/hybridd.example.toml`) with the
ports, the Zenoh endpoints and the receivers of the session.
"""

from __future__ import annotations

from hybridd.emulator.scenario import component_name, default_site, fixture_points_m
from hybridd.geometry.se3 import pose_from_T


def _transform(T) -> dict[str, list[float]]:
    pos, q = pose_from_T(T)
    return {"translation_m": [float(x) for x in pos], "quaternion_wxyz": [float(x) for x in q]}


def emulated_config(
    ports: dict[str, str],
    *,
    receivers: int = 3,
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    scouting: bool = False,
    encoding: str = "json",
    status_hz: float = 1.0,
    site: str = "shopfloor",
    key_prefix: str = "hybridd",
    laser_baud: int = 115200,
    magnetic_baud: int = 115200,
) -> dict[str, object]:
    """A configuration document (the TOML's dict) for one emulated worker."""
    s = default_site()
    pts = fixture_points_m()
    addresses = list(range(1, receivers + 1))
    return {
        "site": {"name": site},
        "laser": [
            {
                "name": "laser",
                "port": ports["laser"],
                "baud": laser_baud,
                "latency_ms": 2.0,
                "silence_timeout_s": 1.0,
                "T_world_beacon": _transform(s.T_world_beacon),
            }
        ],
        "object": [
            {
                "name": "worker1",
                "X_fixture_refrx": _transform(s.X_fixture_refrx),
                "fixture": {
                    "component": "head",
                    "pt_ids": [1, 2, 3],
                    "pts_m": [[float(x) for x in p] for p in pts],
                },
                "magnetic": {
                    "port": ports["magnetic"],
                    "baud": magnetic_baud,
                    "addresses": addresses,
                    "reference_address": 1,
                    "latency_ms": 2.5,
                    "slot_ms": 5.0,
                    "silence_timeout_s": 1.0,
                },
                "component": [
                    {"name": component_name(a), "address": a} for a in addresses if a != 1
                ],
            }
        ],
        "zenoh": {
            "mode": "peer",
            "listen": list(listen or []),
            "connect": list(connect or []),
            "scouting": scouting,
            "key_prefix": key_prefix,
        },
        "output": {"encoding": encoding, "status_hz": status_hz},
    }
