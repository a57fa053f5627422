"""A tracked component's receiver, smoothed in the transmitter frame.

Each component receiver (a hand, a tool) gets a constant-velocity body whose
frame of reference is the transmitter, fed by that receiver's readings
alone. It gives the component a velocity, takes the edge off the magnetic
noise far from the transmitter (range^4), and lets a reading be carried to
any instant. Its world pose is then the object filter's transmitter at the
same instant composed with it (eq. 1, with the fixture and the reference
receiver folded into the transmitter estimate).

The noise is isotropic and the process noise too, so the three axes of
position share one 2x2 (position, velocity) covariance, and the three axes
of rotation one 2x2 (angle, rate) covariance; the rotation error is a left
perturbation in the transmitter frame, whose small-step transition mixes the
axes only at second order (|w| dt <= 0.1 rad at 300 deg/s). That makes the
update a handful of scalar operations instead of a 12-state matrix update;
filterpy's `KalmanFilter` would spend 26-37 µs per call on the general form
(the field notes), at 200 readings per second per tracked object.
"""

from __future__ import annotations

import math

import numpy as np

from hybridd.fusion.motion import Body
from hybridd.fusion.so3 import exp_so3, log_so3

CHI2_3_999 = 16.266


def _cv_predict(P: tuple[float, float, float], dt: float, q: float) -> tuple[float, float, float]:
    """(var x, cov xv, var v) of a constant-velocity pair after dt with white accel PSD q."""
    pxx, pxv, pvv = P
    return (
        pxx + 2 * dt * pxv + dt * dt * pvv + q * dt**3 / 3,
        pxv + dt * pvv + q * dt * dt / 2,
        pvv + q * dt,
    )


def _scalar_update(
    P: tuple[float, float, float], y2: float, var: float
) -> tuple[bool, float, float, tuple[float, float, float]]:
    """One axis's Kalman update, shared by the three axes: (in gate, gains, new P).

    `y2` is the squared norm of the 3-D innovation; outside the 99.9 % gate
    the reading's variance is inflated until it sits on the gate's edge.
    """
    pxx, pxv, pvv = P
    ok = True
    if y2 / (pxx + var) > CHI2_3_999:
        ok = False
        var *= y2 / (pxx + var) / CHI2_3_999
    s = pxx + var
    k0, k1 = pxx / s, pxv / s
    return ok, k0, k1, (pxx - k0 * pxx, pxv - k0 * pxv, pvv - k1 * pxv)


class ComponentFilter:
    """`T_transmitter_rx` of one receiver, with velocity, from its readings."""

    def __init__(self, accel_psd: float = 2000.0, angacc_psd: float = 20000.0) -> None:
        self.accel_psd = accel_psd
        self.angacc_psd = angacc_psd
        self.body: Body | None = None
        self.Pp = (0.0, 0.0, 0.0)  # per axis: var p, cov pv, var v (m, m/s)
        self.Pr = (0.0, 0.0, 0.0)  # per axis: var theta, cov theta-w, var w (rad, rad/s)
        self.t_ns = 0
        self.downweighted = 0

    def predicted(self, t_ns: int) -> tuple[Body, float, float]:
        """State at `t_ns`, with the per-axis variance of its rotation and of its position."""
        assert self.body is not None
        dt = (t_ns - self.t_ns) * 1e-9
        if dt <= 0:
            return self.body, self.Pr[0], self.Pp[0]
        return (
            self.body.predicted(dt),
            _cv_predict(self.Pr, dt, self.angacc_psd)[0],
            _cv_predict(self.Pp, dt, self.accel_psd)[0],
        )

    def update(
        self, t_ns: int, R_tx_rx: np.ndarray, p_tx_rx: np.ndarray, sig_p: float, sig_r: float
    ) -> bool:
        """Fold in one reading; False when it fell outside the gate (and was down-weighted).

        Hands move faster than any motion model predicts, so a reading off
        the prediction is believed, only less: its noise is inflated until
        it sits on the 99.9 % gate.
        """
        if self.body is None:
            self.body = Body(R_tx_rx.copy(), np.array(p_tx_rx, float), np.zeros(3), np.zeros(3))
            self.Pp = (sig_p * sig_p, 0.0, 2.0**2)
            self.Pr = (sig_r * sig_r, 0.0, 10.0**2)
            self.t_ns = t_ns
            return True
        dt = (t_ns - self.t_ns) * 1e-9
        b = self.body
        if dt > 0:
            b.R = exp_so3(b.w * dt) @ b.R
            b.p = b.p + b.v * dt
            self.Pp = _cv_predict(self.Pp, dt, self.accel_psd)
            self.Pr = _cv_predict(self.Pr, dt, self.angacc_psd)
            self.t_ns = t_ns
        y_r = log_so3(R_tx_rx @ b.R.T)
        y_p = p_tx_rx - b.p
        ok_r, k0, k1, self.Pr = _scalar_update(self.Pr, float(y_r @ y_r), sig_r * sig_r)
        b.R = exp_so3(k0 * y_r) @ b.R
        b.w = b.w + k1 * y_r
        ok_p, k0, k1, self.Pp = _scalar_update(self.Pp, float(y_p @ y_p), sig_p * sig_p)
        b.p = b.p + k0 * y_p
        b.v = b.v + k1 * y_p
        ok = ok_r and ok_p
        if not ok:
            self.downweighted += 1
        return ok

    @property
    def pos_sigma_m(self) -> float:
        return math.sqrt(max(self.Pp[0], 0.0))
