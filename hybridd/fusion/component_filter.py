"""A tracked component's receiver, smoothed in the transmitter frame.

Each component receiver (a hand, a tool) gets a constant-velocity body whose
frame of reference is the transmitter, fed by that receiver's readings
alone. It gives the component a velocity and takes the edge off the
magnetic noise far from the transmitter (range^4), and it lets a reading be
carried to any instant. Its world pose is then the object filter's
transmitter at the same instant composed with it (eq. 1 with the fixture and
reference receiver folded into the transmitter estimate).

The rotation error is a left perturbation in the transmitter frame, so the
measurement Jacobian is the identity and the update is a 6x12 linear one;
filterpy's `KalmanFilter` would do it at several times the cost per call
(the notes measured 26-37 µs), which matters at 200 readings per second per
tracked object times many objects, so the few lines are written here.
"""

from __future__ import annotations

import numpy as np

from hybridd.fusion.motion import BODY_DIM, Body, noise_block, transition_block
from hybridd.fusion.object_filter import CHI2_3_999
from hybridd.fusion.so3 import log_so3

_H = np.zeros((6, BODY_DIM))
_H[0:3, 0:3] = np.eye(3)
_H[3:6, 3:6] = np.eye(3)


class ComponentFilter:
    """`T_transmitter_rx` of one receiver, with velocity, from its readings."""

    def __init__(self, accel_psd: float = 2000.0, angacc_psd: float = 20000.0) -> None:
        self.accel_psd = accel_psd
        self.angacc_psd = angacc_psd
        self.body: Body | None = None
        self.P = np.zeros((BODY_DIM, BODY_DIM))
        self.t_ns = 0
        self.rejected = 0

    def predicted(self, t_ns: int) -> tuple[Body, np.ndarray]:
        """State and covariance at `t_ns` without changing the filter."""
        assert self.body is not None
        dt = (t_ns - self.t_ns) * 1e-9
        if dt <= 0:
            return self.body, self.P
        b = self.body.copy()
        F = transition_block(b.advance(dt), dt)
        return b, F @ self.P @ F.T + noise_block(dt, self.accel_psd, self.angacc_psd)

    def update(
        self, t_ns: int, R_tx_rx: np.ndarray, p_tx_rx: np.ndarray, sig_p: float, sig_r: float
    ) -> bool:
        """Fold in one reading; False when it fell outside the gate (and was down-weighted)."""
        if self.body is None:
            self._start(t_ns, R_tx_rx, p_tx_rx, sig_p, sig_r)
            return True
        self.body, self.P = self.predicted(t_ns)
        self.body = self.body.copy()
        self.t_ns = max(self.t_ns, t_ns)
        y = np.concatenate([log_so3(R_tx_rx @ self.body.R.T), p_tx_rx - self.body.p])
        Rm = np.diag([sig_r * sig_r] * 3 + [sig_p * sig_p] * 3)
        S = self.P[:6, :6] + Rm
        d2_rot = float(y[:3] @ np.linalg.solve(S[:3, :3], y[:3]))
        d2_pos = float(y[3:] @ np.linalg.solve(S[3:, 3:], y[3:]))
        worst = max(d2_rot, d2_pos)
        if worst > CHI2_3_999:
            # hands move faster than any motion model predicts: a reading off the
            # prediction is believed, only less (its noise inflated to the gate's edge)
            self.rejected += 1
            Rm = Rm * (worst / CHI2_3_999)
            S = self.P[:6, :6] + Rm
        K = self.P[:, :6] @ np.linalg.inv(S)  # P H^T S^-1, H selecting [dtheta, dp]
        dx = K @ y
        IKH = np.eye(BODY_DIM) - K @ _H
        self.P = IKH @ self.P @ IKH.T + K @ Rm @ K.T
        self.body.inject(dx)
        return worst <= CHI2_3_999

    def _start(self, t_ns: int, R: np.ndarray, p: np.ndarray, sig_p: float, sig_r: float) -> None:
        self.body = Body(R.copy(), p.copy(), np.zeros(3), np.zeros(3))
        self.P = np.diag([sig_r**2] * 3 + [sig_p**2] * 3 + [2.0**2] * 3 + [10.0**2] * 3)
        self.t_ns = t_ns
        self.rejected = 0
