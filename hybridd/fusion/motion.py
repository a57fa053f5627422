"""A rigid body's nominal state, and the layout of its error state.

A body's nominal state is its orientation `R` (world from body), position
`p`, linear velocity `v` and angular velocity `w` (world frame). Its error
state is 12-dimensional, `[dtheta, dp, dv, dw]`, with the rotation error a
left (world-frame) perturbation, `R_true = Exp(dtheta) @ R` (Sola,
"Quaternion kinematics for the error-state Kalman filter", global error).

Constant velocity rather than constant acceleration: it predicts head motion
better (Zikan et al. 1995) and keeps the state small. The angular velocity
may relax towards zero with a time constant (a first-order Gauss-Markov
process): heads and hips turn back and forth, and extrapolating a noisy
angular rate over a half-second outage does more harm than good. The process noise is
white acceleration (linear and angular) with the continuous-time covariance
of a position-velocity pair, `q [[dt^3/3, dt^2/2], [dt^2/2, dt]]`: the matrix
filterpy's `Q_continuous_white_noise(dim=2)` returns (a test holds the
filter's equal to it). The transition and the noise are written out in
`kernels` (filterpy builds Q through scipy's `block_diag` at 60 µs a call,
more than the rest of a filter step).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BODY_DIM = 12


@dataclass(slots=True)
class Body:
    """Nominal state of one rigid body."""

    R: np.ndarray
    p: np.ndarray
    v: np.ndarray
    w: np.ndarray

    def copy(self) -> Body:
        return Body(self.R.copy(), self.p.copy(), self.v.copy(), self.w.copy())
