"""Constant-velocity rigid bodies: the nominal state and its error-state blocks.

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
filterpy's `Q_continuous_white_noise(dim=2)` returns (a test holds them
equal). It is written out here because filterpy builds it through scipy's
`block_diag` at 60 µs a call, more than the rest of a filter step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hybridd.fusion.so3 import exp_so3

BODY_DIM = 12
TH, P, V, W = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)


@dataclass(slots=True)
class Body:
    """Nominal state of one rigid body."""

    R: np.ndarray
    p: np.ndarray
    v: np.ndarray
    w: np.ndarray

    def copy(self) -> Body:
        return Body(self.R.copy(), self.p.copy(), self.v.copy(), self.w.copy())

    def predicted(self, dt_s: float) -> Body:
        """The nominal state `dt_s` later under constant velocity."""
        return Body(
            exp_so3(self.w * dt_s) @ self.R, self.p + self.v * dt_s, self.v.copy(), self.w.copy()
        )

    def advance(self, dt_s: float, w_decay: float = 1.0, v_decay: float = 1.0) -> np.ndarray:
        """Move the nominal state on by `dt_s`; return the rotation step Exp(w dt).

        `w_decay` and `v_decay` (exp(-dt/tau)) let the angular and the linear
        velocity relax towards zero.
        """
        step = exp_so3(self.w * dt_s)
        self.R = step @ self.R
        self.p = self.p + self.v * dt_s
        if w_decay != 1.0:
            self.w = self.w * w_decay
        if v_decay != 1.0:
            self.v = self.v * v_decay
        return step

    def inject(self, dx: np.ndarray) -> None:
        """Fold a 12-vector error estimate into the nominal state."""
        self.R = exp_so3(dx[TH]) @ self.R
        self.p = self.p + dx[P]
        self.v = self.v + dx[V]
        self.w = self.w + dx[W]


def transition_block(step_R: np.ndarray, dt_s: float, w_decay: float = 1.0) -> np.ndarray:
    """The 12x12 error-state transition of one body over `dt_s`."""
    F = np.eye(BODY_DIM)
    F[TH, TH] = step_R
    F[TH, W] = np.eye(3) * dt_s
    F[P, V] = np.eye(3) * dt_s
    if w_decay != 1.0:
        F[W, W] = np.eye(3) * w_decay
    return F


def noise_block(dt_s: float, accel_psd: float, angacc_psd: float) -> np.ndarray:
    """The 12x12 process noise of one body over `dt_s` (white accelerations)."""
    Q = np.zeros((BODY_DIM, BODY_DIM))
    if dt_s <= 0:
        return Q
    d1, d2, d3 = dt_s, dt_s * dt_s / 2.0, dt_s**3 / 3.0
    for i in range(3):
        Q[3 + i, 3 + i] = accel_psd * d3
        Q[3 + i, 6 + i] = Q[6 + i, 3 + i] = accel_psd * d2
        Q[6 + i, 6 + i] = accel_psd * d1
        Q[i, i] = angacc_psd * d3
        Q[i, 9 + i] = Q[9 + i, i] = angacc_psd * d2
        Q[9 + i, 9 + i] = angacc_psd * d1
    return Q
