"""The configuration of the emulated shop floor (`hybridd simulate`), with its ports filled in.

The demo, the end-to-end tests and the benchmarks run the daemon against the
emulator; this builds their configuration from the emulator's own site (the
survey, the fixture, the true X as if calibrated) so it always matches the
scenario. It is the example file (`config/hybridd.example.toml`) with the
ports, the Zenoh endpoints and the receivers of the session (and a second
laser, `laser2` with its own survey, when the ports have one: the floor of
`--beacon-pairs 2`). Optionally a
camera on the fixture (`camera_calibration`): `write_camera_calibration`
writes the emulated camera's true mounting in the camera calibration file's
layout (the mounting only, what the daemon reads), so the camera's truth is
the fixture's true pose composed with it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hybridd.calibration.calfile import transform_tables
from hybridd.config.specs import transform_table
from hybridd.emulator.beacons import beacon_pairs
from hybridd.emulator.crew import (
    default_laser_baud,
    magnetic_device,
    worker_name,
    worker_pt_ids,
    workers_in,
)
from hybridd.emulator.scenario import (
    MagneticNoise,
    component_name,
    default_site,
    fixture_points_m,
)
from hybridd.tomltext import table

CAMERA = "camera"  # the emulated camera's component name


def write_camera_calibration(path: str | Path, T_fixture_camera: np.ndarray | None = None) -> Path:
    """A camera calibration file with the emulated camera's true mounting (no covariance)."""
    # imported here: the camera package is for the sessions that have a camera
    from hybridd.camera.calfile import COV_PERTURBATION
    from hybridd.camera.synthetic import default_T_fixture_camera

    T = default_T_fixture_camera() if T_fixture_camera is None else np.asarray(T_fixture_camera)
    lines = ["# the emulated camera's true mounting (hybridd.config.emulated)", ""]
    lines += table("camera", {"frame": "fixture", "child": "camera", "method": "emulator-truth"})
    lines += transform_tables("camera", T, np.zeros((6, 6)), COV_PERTURBATION, 0.0, 0.0)
    p = Path(path)
    p.write_text("\n".join(lines), encoding="utf-8")
    return p


def emulated_distortion_zone() -> dict[str, object]:
    """The emulated floor's metal zone as a survey would give it (a configuration table)."""
    s, m = default_site(), MagneticNoise()
    return {
        "centre_m": [float(x) for x in s.metal_zone_m],
        "sigma_m": s.metal_zone_sigma_m,
        "pos_mm": m.metal_pos_m * 1e3,
        "rot_deg": round(math.degrees(m.metal_rot_rad), 9),
    }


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
    laser_baud: int | None = None,
    magnetic_baud: int = 115200,
    camera_calibration: str | None = None,
) -> dict[str, object]:
    """A configuration document (the TOML's dict) for the emulated floor: an object per
    worker whose magnetic port `ports` has (`magnetic`, `magnetic2`, ...); with
    `camera_calibration` (a file's path) a camera named `CAMERA` on worker 1's fixture.
    `laser_baud` defaults to the emulator's for the crew (`crew.default_laser_baud`)."""
    s = default_site()
    pts = fixture_points_m()
    laser_baud = laser_baud or default_laser_baud(workers_in(ports))
    addresses = list(range(1, receivers + 1))
    doc: dict[str, object] = {
        "site": {"name": site},
        "laser": [
            {
                "name": pair.name,
                "port": ports[pair.name],
                "baud": laser_baud,
                "latency_ms": pair.timing.latency_ns / 1e6,
                "silence_timeout_s": 1.0,
                "T_world_beacon": transform_table(pair.T_world_beacon),
            }
            for pair in beacon_pairs(s, 2 if "laser2" in ports else 1)
        ],
        "object": [
            {
                "name": worker_name(k),
                "X_fixture_refrx": transform_table(s.X_fixture_refrx),
                "fixture": {
                    "component": "head",
                    "pt_ids": list(worker_pt_ids(k)),
                    "pts_m": [[float(x) for x in p] for p in pts],
                },
                "magnetic": {
                    "port": ports[magnetic_device(k)],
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
            for k in range(1, workers_in(ports) + 1)
        ],
        "zenoh": {
            "mode": "peer",
            "listen": list(listen or []),
            "connect": list(connect or []),
            "scouting": scouting,
            "key_prefix": key_prefix,
        },
        "estimator": {"distortion_zone": [emulated_distortion_zone()]},
        "output": {"encoding": encoding, "status_hz": status_hz},
    }
    if camera_calibration is not None:
        worker = doc["object"][0]  # type: ignore[index]
        worker["camera"] = [{"name": CAMERA, "calibration": str(camera_calibration)}]
    return doc
