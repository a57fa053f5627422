"""Sensor noise for the calibration: per-axis sigmas turned into 6x6 covariances.

Convention (as everywhere in hybridd, see `hybridd.geometry.se3`): a measured
pose is `T_true @ se3_exp(xi)`, `xi = [rot rad, trans m]` in the pose's child
(body) frame. For isotropic per-axis sigmas the covariance is the same in
every frame, `diag(sigma_rot^2 I3, sigma_trans^2 I3)`, so a sensor's
datasheet figures can be used directly; to first order it also matches a
noise model that perturbs the rotation by a random rotation vector and adds
a random translation in the parent frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class SensorNoise:
    """Per-axis 1-sigma noise of one pose sensor: rotation in degrees, translation in mm."""

    rot_deg: float
    trans_mm: float

    def __post_init__(self) -> None:
        if not (self.rot_deg > 0 and self.trans_mm > 0):
            raise ValueError("sensor sigmas must be positive")

    def cov(self) -> np.ndarray:
        """6x6 covariance of `[rot rad, trans m]`."""
        r = np.radians(self.rot_deg) ** 2
        t = (self.trans_mm / 1000.0) ** 2
        return np.diag([r, r, r, t, t, t])


LASER_TYPICAL = SensorNoise(rot_deg=0.05, trans_mm=0.1)
MAGNETIC_TYPICAL = SensorNoise(rot_deg=0.2, trans_mm=0.8)


def station_covariances(
    noise: SensorNoise | np.ndarray | None, n: int, default: SensorNoise
) -> np.ndarray:
    """(n, 6, 6) covariances from one SensorNoise, one 6x6, n 6x6 or None (use `default`)."""
    if noise is None:
        noise = default
    if isinstance(noise, SensorNoise):
        return np.broadcast_to(noise.cov(), (n, 6, 6)).copy()
    c = np.asarray(noise, float)
    if c.shape == (6, 6):
        c = np.broadcast_to(c, (n, 6, 6)).copy()
    if c.shape != (n, 6, 6):
        raise ValueError(f"covariances must be (6, 6) or ({n}, 6, 6), got {c.shape}")
    if not np.all(np.isfinite(c)):
        raise ValueError("covariances must be finite")
    sym = 0.5 * (c + np.swapaxes(c, -1, -2))
    if np.any(np.linalg.eigvalsh(sym)[:, 0] <= 0):
        raise ValueError("covariances must be positive definite")
    return sym
