"""Noisy sensor readings drawn from a scenario's ground truth, many at once.

The laser sees each PT with 0.2 mm of white noise per axis; the magnetic
tracker adds a smooth static distortion, the metal zone, and white noise that
grows with range from the transmitter. Readings are sampled in blocks (one
vectorised call per block of measurement times) because evaluating the body
model one instant at a time would cost the emulator more than the daemon.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.spatial.transform import Rotation

from hybridd.emulator.scenario import LASER_SIGMA_M, Scenario


@dataclass(frozen=True, slots=True)
class LaserBlock:
    """Laser readings at N epochs: PT positions (N, n_pts, 3) in the beacon frame."""

    t_s: np.ndarray
    pts_m: np.ndarray
    true_pts_m: np.ndarray
    status: np.ndarray  # (N, n_pts) of "V" / "A" / "B" / "N"


@dataclass(frozen=True, slots=True)
class MagneticBlock:
    """Magnetic readings: `T_transmitter_rx` measured and true, one per (time, address)."""

    t_s: np.ndarray
    address: np.ndarray
    pos_m: np.ndarray  # (N, 3) measured
    quat_wxyz: np.ndarray  # (N, 4) measured orientation of the receiver in the transmitter frame
    true_pos_m: np.ndarray
    true_quat_wxyz: np.ndarray


class LaserScene(Protocol):
    """What a laser controller sees: its transponders, in id order (a `Scenario`; one beacon
    pair's view of it, `BeaconView`; several workers', `CrewView`)."""

    def pts_beacon_m(self, t_s: np.ndarray) -> np.ndarray:
        """True PT positions in the beacon-A frame, (N, n_pts, 3)."""
        ...

    def pt_status(self, t_s: np.ndarray) -> np.ndarray:
        """(N, n_pts) status letters V/A/B/N."""
        ...


def sample_laser(scenario: LaserScene, t_s: np.ndarray, rng: np.random.Generator) -> LaserBlock:
    t_s = np.atleast_1d(np.asarray(t_s, float))
    true_pts = scenario.pts_beacon_m(t_s)
    pts = true_pts + rng.normal(scale=LASER_SIGMA_M, size=true_pts.shape)
    return LaserBlock(t_s, pts, true_pts, scenario.pt_status(t_s))


def sample_magnetic(
    scenario: Scenario, t_s: np.ndarray, address: np.ndarray, rng: np.random.Generator
) -> MagneticBlock:
    t_s = np.atleast_1d(np.asarray(t_s, float))
    address = np.atleast_1d(np.asarray(address, int))
    parts = scenario.body(t_s)
    T_tx_world = np.linalg.inv(parts["transmitter"])
    T_world_rx = np.empty((len(t_s), 4, 4))
    for a in np.unique(address):
        m = address == a
        T_world_rx[m] = parts[f"rx{a}"][m]
    T_tx_rx = T_tx_world @ T_world_rx
    d_p, d_r, sig_p, sig_r = scenario.magnetic_errors(T_tx_rx, T_world_rx)
    true_pos = T_tx_rx[:, :3, 3]
    R_true = Rotation.from_matrix(T_tx_rx[:, :3, :3])
    noise_p = rng.normal(size=(len(t_s), 3)) * sig_p[:, None]
    noise_r = rng.normal(size=(len(t_s), 3)) * sig_r[:, None]
    pos = true_pos + d_p + noise_p
    R_meas = Rotation.from_rotvec(d_r + noise_r) * R_true
    return MagneticBlock(
        t_s,
        address,
        pos,
        R_meas.as_quat(canonical=True, scalar_first=True),
        true_pos.copy(),
        R_true.as_quat(canonical=True, scalar_first=True),
    )
