"""What the estimator eats and what it gives back.

Observations are measurements already on the host clock (`t_ns`, the
measurement instant, from `hybridd.timebase`) and in the frames the
estimator works in: laser PTs in the world frame (the site survey's
`T_world_beacon` applied), magnetic readings as `T_transmitter_rx`.
Estimates are world poses with a 6x6 covariance and where they came from.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

Source = Literal["laser", "bridged", "magnetic-only", "stale"]
# from best to worst: a pose blended from two takes the worse, one fused from two the better
SOURCE_RANK: dict[Source, int] = {"laser": 0, "bridged": 1, "magnetic-only": 2, "stale": 3}

# covariance layout of every estimate: [rotation (3, rad), position (3, m)],
# the rotation error as a left (world-frame) perturbation: R = Exp(dtheta) @ R_est
COV_LAYOUT = "rot_world_rad(3),pos_world_m(3)"


@dataclass(slots=True)  # a value; not frozen for speed, as hybridd.records explains
class LaserObservation:
    """One laser cycle: the PTs seen by both beacons, in the world frame."""

    t_ns: int
    pt_ids: tuple[int, ...]
    pts_world_m: np.ndarray  # (n, 3), rows in pt_ids order
    seen: int = 0  # how many of the object's PTs the controller reported at all (V, A, B)
    laser: str = ""  # the controller's port: several beacon pairs can see one object


@dataclass(slots=True)  # a value; not frozen for speed, as hybridd.records explains
class MagneticObservation:
    """One receiver reading: `T_transmitter_rx` as rotation matrix and position."""

    t_ns: int
    address: int
    R_tx_rx: np.ndarray  # (3, 3)
    p_tx_rx_m: np.ndarray  # (3,)


Observation = LaserObservation | MagneticObservation


@dataclass(slots=True)
class PoseEstimate:
    """A component's world pose at `t_ns`, as published.

    The estimator builds it positionally (a keyword call costs more per pose): keep the
    field order, which tests/test_fusion.py pins.
    """

    object: str
    component: str
    t_ns: int
    R_world: np.ndarray  # (3, 3) orientation of the component in the world
    p_world_m: np.ndarray  # (3,)
    v_world_m_s: np.ndarray  # (3,)
    w_world_rad_s: np.ndarray  # (3,) angular velocity, world frame
    cov: np.ndarray  # (6, 6), COV_LAYOUT
    source: Source
    bridged_ms: float  # time since the laser last constrained the object
    accuracy_ok: bool  # predicted uncertainty within the component's limit

    def T_world(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.R_world
        T[:3, 3] = self.p_world_m
        return T

    def predicted_pos_error_m(self) -> float:
        """sqrt(trace) of the position covariance: the expected RMS position error."""
        return float(np.sqrt(max(np.trace(self.cov[3:, 3:]), 0.0)))

    def predicted_rot_error_rad(self) -> float:
        return float(np.sqrt(max(np.trace(self.cov[:3, :3]), 0.0)))
