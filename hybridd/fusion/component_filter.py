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
(the field notes), at 200 readings per second per tracked object. The
arithmetic runs in the compiled `kernels.component_update`.
"""

from __future__ import annotations

import math

import numpy as np

from hybridd.fusion import kernels
from hybridd.fusion.motion import Body

CHI2_3_999 = kernels.CHI2_3_999


class ComponentFilter:
    """`T_transmitter_rx` of one receiver, with velocity, from its readings."""

    def __init__(self, accel_psd: float = 2000.0, angacc_psd: float = 20000.0) -> None:
        self.accel_psd = accel_psd
        self.angacc_psd = angacc_psd
        # the nominal state, one vector (kernels.C_DIM: R, p, v, w); `body` views it
        self.c = np.zeros(kernels.C_DIM)
        self._body = Body(self.c[0:9].reshape(3, 3), self.c[9:12], self.c[12:15], self.c[15:18])
        self._started = False
        # per axis: [var p, cov pv, var v (m, m/s), var theta, cov theta-w, var w (rad, rad/s)]
        self.Pc = np.zeros(6)
        self.t_ns = 0

    @property
    def body(self) -> Body | None:
        """`T_transmitter_rx` with velocities (views into `c`), None before the first reading."""
        return self._body if self._started else None

    @property
    def Pp(self) -> tuple[float, float, float]:
        return tuple(self.Pc[:3].tolist())  # type: ignore[return-value]

    @property
    def Pr(self) -> tuple[float, float, float]:
        return tuple(self.Pc[3:].tolist())  # type: ignore[return-value]

    def update(
        self, t_ns: int, R_tx_rx: np.ndarray, p_tx_rx: np.ndarray, sig_p: float, sig_r: float
    ) -> bool:
        """Fold in one reading; False when it fell outside the gate (and was down-weighted).

        Hands move faster than any motion model predicts, so a reading off
        the prediction is believed, only less: its noise is inflated until
        it sits on the 99.9 % gate.
        """
        if not self._started:
            self._started = True
            b = self._body
            b.R[:], b.p[:], b.v[:], b.w[:] = R_tx_rx, p_tx_rx, 0.0, 0.0
            self.Pc = np.array([sig_p * sig_p, 0.0, 2.0**2, sig_r * sig_r, 0.0, 10.0**2])
            self.t_ns = t_ns
            return True
        dt = (t_ns - self.t_ns) * 1e-9
        ok = kernels.component_update_c(
            self.c, self.Pc, dt, R_tx_rx, p_tx_rx, sig_p, sig_r, self.accel_psd, self.angacc_psd
        )
        if dt > 0:
            self.t_ns = t_ns
        return bool(ok)

    def update_in_world(
        self,
        t_ns: int,
        R_tx_rx: np.ndarray,
        p_tx_rx: np.ndarray,
        sig_p: float,
        sig_r: float,
        P_object: np.ndarray,
        x_object: np.ndarray,
        dt_tx_s: float,
        tx_accel_psd: float,
        tx_angacc_psd: float,
    ) -> tuple[bool, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """`update` (once started), then the world pose at the reading through the object's
        transmitter (its state `x_object`, covariance `P_object`, `dt_tx_s` behind the
        reading, its noise PSDs), in one compiled call: (in gate, R, p, v, w, cov)."""
        assert self._started
        dt = (t_ns - self.t_ns) * 1e-9
        ok, kin, cov = kernels.component_reading_c(
            self.c, self.Pc, dt, R_tx_rx, p_tx_rx, sig_p, sig_r, self.accel_psd,
            self.angacc_psd, P_object, x_object, dt_tx_s, tx_accel_psd, tx_angacc_psd,
        )  # fmt: skip
        if dt > 0:
            self.t_ns = t_ns
        return ok, *kernels.unpack_kinematics(kin), cov

    @property
    def pos_sigma_m(self) -> float:
        return math.sqrt(max(float(self.Pc[0]), 0.0))
