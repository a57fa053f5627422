"""Synthetic calibration stations with known X and C, for tests and benchmarks.

Stations are drawn the way a person sets the fixture down near a transmitter
on a stand: the receiver's orientation in the transmitter frame is a base
orientation turned by 20-60 degrees about a random axis, its position
uniform in a 0.5 m cube 0.5 m in front of the transmitter. The fixture poses
follow from `T_beacon_fixture_i = C @ T_transmitter_refrx_i @ inv(X)`.

Noise is applied per pose as a body-frame random rotation vector
(per-axis sigma) and a parent-frame random translation, the model of
`hybridd.calibration.noise`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from hybridd.emulator.scenario import default_site
from hybridd.geometry.se3 import T_from_Rp, T_inv


@dataclass(frozen=True, slots=True)
class Stations:
    T_beacon_fixture: np.ndarray  # (N, 4, 4)
    T_transmitter_refrx: np.ndarray  # (N, 4, 4)
    X_fixture_refrx: np.ndarray
    C_beacon_transmitter: np.ndarray


def default_X() -> np.ndarray:
    """The emulator site's true X, the one `Scenario` uses."""
    return default_site().X_fixture_refrx.copy()


def default_C() -> np.ndarray:
    """A transmitter stand 3 m from the beacon, turned 200 degrees."""
    R = Rotation.from_euler("xyz", [5.0, -3.0, 200.0], degrees=True).as_matrix()
    return T_from_Rp(R, [2.5, 1.2, -1.8])


def random_stations(
    n: int,
    rng: np.random.Generator,
    *,
    X_fixture_refrx: np.ndarray | None = None,
    C_beacon_transmitter: np.ndarray | None = None,
    angle_deg: tuple[float, float] = (20.0, 60.0),
    cube_m: float = 0.5,
) -> Stations:
    """n noise-free stations with rotations of `angle_deg` about random axes."""
    X = default_X() if X_fixture_refrx is None else X_fixture_refrx
    C = default_C() if C_beacon_transmitter is None else C_beacon_transmitter
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = np.radians(rng.uniform(*angle_deg, size=n))
    R = Rotation.from_rotvec(axis * angle[:, None]) * Rotation.from_euler("z", 20.0, degrees=True)
    p = np.array([0.5, 0.0, 0.2]) + rng.uniform(-cube_m / 2, cube_m / 2, size=(n, 3))
    T_tr = T_from_Rp(R.as_matrix(), p)
    return Stations(C @ T_tr @ T_inv(X), T_tr, X, C)


def perturb(
    T_a_b: np.ndarray, rot_deg: float, trans_mm: float, rng: np.random.Generator
) -> np.ndarray:
    """Poses (N, 4, 4) with body-frame rotation noise and parent-frame translation noise."""
    n = len(T_a_b)
    R = Rotation.from_matrix(T_a_b[:, :3, :3]) * Rotation.from_rotvec(
        rng.normal(size=(n, 3)) * np.radians(rot_deg)
    )
    return T_from_Rp(R.as_matrix(), T_a_b[:, :3, 3] + rng.normal(size=(n, 3)) * trans_mm / 1000)


def gross_error(
    T_a_b: np.ndarray, rng: np.random.Generator, rot_deg=(2.0, 5.0), trans_mm=(10.0, 30.0)
) -> np.ndarray:
    """One pose (4, 4) moved by a random 2-5 deg / 10-30 mm error (metal near the receiver)."""
    u = rng.normal(size=(2, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    dR = Rotation.from_rotvec(u[0] * np.radians(rng.uniform(*rot_deg)))
    out = T_a_b.copy()
    out[:3, :3] = (dR * Rotation.from_matrix(T_a_b[:3, :3])).as_matrix()
    out[:3, 3] = T_a_b[:3, 3] + u[1] * rng.uniform(*trans_mm) / 1000
    return out
