"""The per-object error-state Kalman filter: the fixture and the transmitter, both in the world.

This is the design notes' generalisation of the seed paper's eq. (6). Two
rigid bodies share one 30-dimensional error state:

- the fixture (the paper's PT frame, on the worker's head), seen by the laser
  one PT at a time: `p_world = p_f + R_f @ s_i`; it carries its linear and
  angular acceleration (first-order Gauss-Markov, Singer's model), because
  most head poses are published at magnetic readings 10 to 30 ms after the
  last laser epoch has arrived, and a head's acceleration (bob, turns) is
  what a constant-velocity extrapolation over that gap gets wrong; in an
  outage the accelerations relax quickly (the magnetic readings are too
  noisy to differentiate twice);
- the magnetic transmitter (on the worker's back), seen only through the
  reference receiver on the fixture: `T_tx_refrx = inv(T_world_tx) @ T_world_fixture @ X`.

While the laser sees the fixture, each reference reading pins the
transmitter's world pose; the transmitter estimate then *is* the learnt
magnetic-to-laser offset (State et al. 1996): it absorbs the field's
distortion where the head is, and carries it through an outage. During an
outage the transmitter is carried forward with the process noise of a body
that is standing still (the paper's assumption, as honest uncertainty
growth instead of "scaled measurement noise"), and the fixture follows from
the magnetic readings. The covariance then says how long an outage can be
tolerated, the paper's second question.

Why not filterpy's `ExtendedKalmanFilter`: its state is a vector added to,
while orientations live on SO(3) and are corrected by an error state that is
folded in and reset after every update (Sola 2017); filterpy has no hook for
that injection. The linear algebra here is the textbook Joseph-form update.

Pure and deterministic: time comes in with the measurements; no clock, no
I/O, no randomness.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hybridd.fusion.motion import BODY_DIM, Body
from hybridd.fusion.so3 import exp_so3, log_so3, orthonormalize, skew

FIX_DIM = BODY_DIM + 6  # the fixture also carries its linear and angular acceleration
TX0 = FIX_DIM  # where the transmitter's block starts
DIM = FIX_DIM + BODY_DIM
F_TH, F_P, F_V, F_W = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)
F_A, F_AL = slice(12, 15), slice(15, 18)
T_TH, T_P, T_V, T_W = (slice(TX0 + k, TX0 + k + 3) for k in (0, 3, 6, 9))
T_POSE, T_VEL = slice(TX0, TX0 + 6), slice(TX0 + 6, TX0 + 12)
FIX, TX = slice(0, FIX_DIM), slice(TX0, DIM)

CHI2_3_999 = 16.266  # 3 degrees of freedom, 99.9 %


@dataclass(frozen=True, slots=True)
class ProcessNoise:
    """White-acceleration spectral densities of the two bodies."""

    fixture_accel: float = 1.0  # (m/s^2)^2 / Hz: a head walking and turning, laser in sight
    fixture_angacc: float = 20.0  # (rad/s^2)^2 / Hz
    # in an outage only the magnetic readings follow the head (a worker bends, turns):
    # a stiff motion model would lag them
    fixture_accel_outage: float = 30.0
    fixture_angacc_outage: float = 300.0
    tx_accel_moving: float = 0.2  # the lower back while walking
    tx_angacc_moving: float = 0.2
    tx_accel_still: float = 2e-5  # the lower back of a worker standing or bent
    tx_angacc_still: float = 2e-3
    tx_moving_speed_m_s: float = 0.3  # the transmitter counts as moving above this
    fixture_w_tau_s: float = 0.2  # angular velocity relaxation time constants
    tx_w_tau_s: float = 0.1
    # in an outage the transmitter is taken to come to rest (the seed paper's assumption):
    # its velocity, estimated from noisy readings, must not be extrapolated for seconds
    tx_v_tau_outage_s: float = 0.3
    fixture_jerk: float = 400.0  # (m/s^3)^2 / Hz, drives the fixture's acceleration
    fixture_angjerk: float = 4000.0  # (rad/s^3)^2 / Hz
    fixture_acc_tau_s: float = 0.3  # acceleration correlation time, laser in sight
    fixture_acc_tau_outage_s: float = 0.03
    # ... and to drift, in an outage, within bounds (a bending worker's lower back moves
    # up to ~15 mm and 3 degrees): the uncertainty grows quickly, then saturates
    tx_drift_pos_m: float = 0.005  # per axis
    tx_drift_rot_rad: float = math.radians(1.0)  # per axis
    tx_drift_tau_s: float = 0.4


@dataclass(slots=True)
class GateResult:
    accepted: bool
    d2_rot: float = 0.0
    d2_pos: float = 0.0
    inflation: float = 1.0


class ObjectFilter:
    """Joint fixture + transmitter state of one tracked object."""

    def __init__(self, X_fixture_refrx: np.ndarray, noise: ProcessNoise | None = None) -> None:
        self.R_X = X_fixture_refrx[:3, :3].copy()
        self.p_X = X_fixture_refrx[:3, 3].copy()
        self.noise = noise or ProcessNoise()
        self.fixture: Body | None = None
        self.f_acc = np.zeros(3)  # fixture linear acceleration, world, m/s^2
        self.f_alpha = np.zeros(3)  # fixture angular acceleration, world, rad/s^2
        self.tx: Body | None = None
        self.P = np.zeros((DIM, DIM))
        self.t_ns = 0
        self.tx_moving = 1.0  # 0 still .. 1 walking, from the transmitter's speed
        self.freeze_motion = False  # during an outage the motion class is not re-estimated
        self._updates = 0
        self.version = 0  # bumped whenever P changes (outputs cache what they derive from it)
        self.drift_rot_var = 0.0  # unobservable transmitter drift in an outage, per axis
        self.drift_pos_var = 0.0

    # ------------------------------------------------------------ state

    @property
    def initialised(self) -> bool:
        return self.fixture is not None and self.tx is not None

    def snapshot(self) -> tuple:
        return (
            self.f_acc,
            self.f_alpha,
            None if self.fixture is None else self.fixture.copy(),
            None if self.tx is None else self.tx.copy(),
            self.P.copy(),
            self.t_ns,
            self.tx_moving,
            self.freeze_motion,
            self.drift_rot_var,
            self.drift_pos_var,
        )

    def restore(self, snap: tuple) -> None:
        (
            self.f_acc,
            self.f_alpha,
            f,
            t,
            P,
            t_ns,
            moving,
            freeze,
            self.drift_rot_var,
            self.drift_pos_var,
        ) = snap
        self.fixture = None if f is None else f.copy()
        self.tx = None if t is None else t.copy()
        self.P = P.copy()
        self.version += 1
        self.t_ns = t_ns
        self.tx_moving = moving
        self.freeze_motion = freeze

    def init_fixture(self, t_ns: int, R_wf: np.ndarray, p_wf: np.ndarray, cov6: np.ndarray) -> None:
        """Start (or restart) the fixture at a laser registration; velocities unknown."""
        self.version += 1
        self.fixture = Body(R_wf.copy(), p_wf.copy(), np.zeros(3), np.zeros(3))
        self.P[FIX, :] = 0.0
        self.P[:, FIX] = 0.0
        self.P[F_TH, F_TH] = cov6[:3, :3]
        self.P[F_P, F_P] = cov6[3:, 3:]
        self.P[F_TH, F_P] = cov6[:3, 3:]
        self.P[F_P, F_TH] = cov6[3:, :3]
        self.P[F_V, F_V] = np.eye(3) * 1.0**2
        self.P[F_W, F_W] = np.eye(3) * 2.0**2
        self.P[F_A, F_A] = np.eye(3) * 3.0**2
        self.P[F_AL, F_AL] = np.eye(3) * 10.0**2
        self.f_acc = np.zeros(3)
        self.f_alpha = np.zeros(3)
        if self.tx is None:
            self.t_ns = t_ns

    def init_transmitter(
        self, R_tx_refrx: np.ndarray, p_tx_refrx: np.ndarray, sig_p: float, sig_r: float
    ) -> None:
        """Place the transmitter from one reference reading and the current fixture."""
        self.version += 1
        assert self.fixture is not None
        f = self.fixture
        R_w_refrx = f.R @ self.R_X
        p_w_refrx = f.p + f.R @ self.p_X
        R_wt = R_w_refrx @ R_tx_refrx.T
        p_wt = p_w_refrx - R_wt @ p_tx_refrx
        self.tx = Body(R_wt, p_wt, f.v.copy(), np.zeros(3))
        lever = float(np.linalg.norm(p_tx_refrx))
        self.P[TX, :] = 0.0
        self.P[:, TX] = 0.0
        rot_var = sig_r**2 + self.P[F_TH, F_TH].trace() / 3
        self.P[T_TH, T_TH] = np.eye(3) * rot_var
        self.P[T_P, T_P] = np.eye(3) * (
            sig_p**2 + rot_var * lever**2 + self.P[F_P, F_P].trace() / 3
        )
        self.P[T_V, T_V] = np.eye(3) * 1.0**2
        self.P[T_W, T_W] = np.eye(3) * 1.0**2

    # ------------------------------------------------------------ prediction

    def predict(self, t_ns: int) -> None:
        """Carry the state forward to `t_ns` (no-op for earlier times)."""
        dt = (t_ns - self.t_ns) * 1e-9
        if dt <= 0 or self.fixture is None:
            self.t_ns = max(self.t_ns, t_ns)
            return
        n = self.noise
        F = np.eye(DIM)
        Q = np.zeros((DIM, DIM))
        decay_f = math.exp(-dt / n.fixture_w_tau_s)
        tau_a = n.fixture_acc_tau_outage_s if self.freeze_motion else n.fixture_acc_tau_s
        decay_a = math.exp(-dt / tau_a)
        f = self.fixture
        half = 0.5 * dt * dt
        # accelerations first: the constant-velocity step below then uses the mid-step rates
        f.p = f.p + self.f_acc * half
        f.v = f.v + self.f_acc * dt
        f.R = exp_so3(self.f_alpha * half) @ f.R
        f.w = f.w + self.f_alpha * dt
        self.f_acc = self.f_acc * decay_a
        self.f_alpha = self.f_alpha * decay_a
        step_f = f.advance(dt, decay_f)
        qa_f, qw_f = (
            (n.fixture_accel_outage, n.fixture_angacc_outage)
            if self.freeze_motion
            else (n.fixture_accel, n.fixture_angacc)
        )
        _fill_body(F, Q, 0, step_f, dt, decay_f, 1.0, qa_f, qw_f)
        _fill_accelerations(F, Q, dt, decay_a, n)
        if self.tx is not None:
            if not self.freeze_motion:
                # only while the laser pins the transmitter is its speed worth believing;
                # re-estimated in an outage it would feed on itself
                v = self.tx.v
                speed2 = float(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
                self.tx_moving = min(1.0, speed2 / n.tx_moving_speed_m_s**2)
            m = self.tx_moving
            decay_t = math.exp(-dt / n.tx_w_tau_s)
            v_decay = math.exp(-dt / n.tx_v_tau_outage_s) if self.freeze_motion else 1.0
            step_t = self.tx.advance(dt, decay_t, v_decay)
            _fill_body(
                F,
                Q,
                TX0,
                step_t,
                dt,
                decay_t,
                v_decay,
                n.tx_accel_still + m * (n.tx_accel_moving - n.tx_accel_still),
                n.tx_angacc_still + m * (n.tx_angacc_moving - n.tx_angacc_still),
            )
        self.P = F @ self.P @ F.T + Q
        self.version += 1
        if self.tx is not None and self.freeze_motion:
            self._bounded_drift(dt)
        self.t_ns = t_ns

    def _bounded_drift(self, dt: float) -> None:
        """Grow the transmitter's unobservable drift variance towards its bound (outage only).

        Kept apart from P: nothing in an outage can tell this drift from the
        head's own motion, so it must not steer the estimate (in P it would
        let the transmitter soak up the head's bending); it only widens the
        covariance every published pose carries (`drift_cov`).
        """
        n = self.noise
        k = min(1.0, 2.0 * dt / n.tx_drift_tau_s)
        self.drift_rot_var += k * (n.tx_drift_rot_rad**2 - self.drift_rot_var)
        self.drift_pos_var += k * (n.tx_drift_pos_m**2 - self.drift_pos_var)

    def end_outage(self) -> None:
        """The laser sees the fixture again: the drift is measured, not guessed, from now on."""
        self.drift_rot_var = 0.0
        self.drift_pos_var = 0.0

    def drift_cov(self, p_world: np.ndarray) -> np.ndarray | None:
        """The drift's covariance at a point riding on the transmitter (6x6), or None."""
        if self.tx is None or self.drift_rot_var == 0.0:
            return None
        lever = p_world - self.tx.p
        L = skew(lever)
        C = np.zeros((6, 6))
        C[:3, :3] = np.eye(3) * self.drift_rot_var
        C[:3, 3:] = C[:3, :3] @ L  # cov(dtheta, -L dtheta)^T pattern: rot x (lever)
        C[3:, :3] = C[:3, 3:].T
        C[3:, 3:] = self.drift_rot_var * (L @ L.T) + np.eye(3) * self.drift_pos_var
        return C

    # ------------------------------------------------------------ updates

    def _apply(
        self, H: np.ndarray, y: np.ndarray, Rm: np.ndarray, consider_fixture: bool = False
    ) -> None:
        P = self.P
        PHt = P @ H.T
        S = H @ PHt + Rm
        K = PHt @ np.linalg.inv(S)
        if consider_fixture:
            # Schmidt ("consider") update: the reading corrects the transmitter only; the
            # fixture's uncertainty is accounted for but its estimate left to the laser
            K[FIX, :] = 0.0
            IKH = np.eye(DIM) - K @ H
            P = IKH @ P @ IKH.T + K @ Rm @ K.T
        else:
            P = P - K @ PHt.T
        dx = K @ y
        self.P = 0.5 * (P + P.T)
        self.version += 1
        self.inject(dx)

    def inject(self, dx: np.ndarray) -> None:
        """Fold a full error-state estimate into the nominal state."""
        assert self.fixture is not None
        self.fixture.inject(dx[:BODY_DIM])
        self.f_acc = self.f_acc + dx[F_A]
        self.f_alpha = self.f_alpha + dx[F_AL]
        if self.tx is not None:
            self.tx.inject(dx[TX])

    def laser_points(
        self, s_fixture: np.ndarray, z_world: np.ndarray, sigma_m: float, gate: bool = True
    ) -> np.ndarray:
        """Update with PTs seen in the world; return which ones passed the gate."""
        assert self.fixture is not None
        f = self.fixture
        n = len(s_fixture)
        Rs = s_fixture @ f.R.T  # (n, 3) lever arms in the world
        h = f.p + Rs
        y = (z_world - h).reshape(-1)
        H = np.zeros((3 * n, DIM))
        for i in range(n):
            H[3 * i : 3 * i + 3, F_TH] = -skew(Rs[i])
            H[3 * i : 3 * i + 3, F_P] = np.eye(3)
        var = sigma_m * sigma_m
        ok = np.ones(n, dtype=bool)
        if gate:
            PHt = self.P @ H.T
            S = H @ PHt
            for i in range(n):
                b = slice(3 * i, 3 * i + 3)
                Si = S[b, b] + np.eye(3) * var
                yi = y[b]
                ok[i] = float(yi @ np.linalg.solve(Si, yi)) <= CHI2_3_999
        if not ok.any():
            return ok
        rows = np.repeat(ok, 3)
        self._apply(H[rows], y[rows], np.eye(int(rows.sum())) * var)
        return ok

    def predicted_refrx(self) -> tuple[np.ndarray, np.ndarray]:
        """`T_transmitter_refrx` as the state predicts it: rotation, position."""
        assert self.fixture is not None and self.tx is not None
        f, t = self.fixture, self.tx
        R_hat = t.R.T @ f.R @ self.R_X
        p_hat = t.R.T @ (f.p + f.R @ self.p_X - t.p)
        return R_hat, p_hat

    def refrx(
        self,
        R_tx_refrx: np.ndarray,
        p_tx_refrx: np.ndarray,
        sig_p: float,
        sig_r: float,
        robust: bool,
        consider_fixture: bool = False,
    ) -> GateResult:
        """Update with a reference-receiver reading.

        Rotation and position are gated apart at the 3-D 99.9 % chi-square
        quantile. `robust`: a reading outside the gate is not dropped but
        down-weighted to the gate's edge (what a magnetic distortion calls
        for when nothing else constrains the fixture); otherwise dropped.
        """
        assert self.fixture is not None and self.tx is not None
        f, t = self.fixture, self.tx
        R_hat, p_hat = self.predicted_refrx()
        r_rot = log_so3(R_hat.T @ R_tx_refrx)
        r_pos = p_tx_refrx - p_hat
        y = np.concatenate([r_rot, r_pos])
        J = (f.R @ self.R_X).T
        RtT = t.R.T
        q = f.p + f.R @ self.p_X - t.p
        H = np.zeros((6, DIM))
        H[0:3, F_TH] = J
        H[0:3, T_TH] = -J
        H[3:6, F_TH] = -RtT @ skew(f.R @ self.p_X)
        H[3:6, F_P] = RtT
        H[3:6, T_TH] = RtT @ skew(q)
        H[3:6, T_P] = -RtT
        var_r, var_p = sig_r * sig_r, sig_p * sig_p
        S = H @ self.P @ H.T
        S[0:3, 0:3] += np.eye(3) * var_r
        S[3:6, 3:6] += np.eye(3) * var_p
        d2_rot = float(r_rot @ np.linalg.solve(S[0:3, 0:3], r_rot))
        d2_pos = float(r_pos @ np.linalg.solve(S[3:6, 3:6], r_pos))
        worst = max(d2_rot, d2_pos)
        inflation = 1.0
        if worst > CHI2_3_999:
            if not robust:
                return GateResult(False, d2_rot, d2_pos)
            # inflate the reading's noise until its innovation sits on the gate
            HPH = S.copy()
            HPH[0:3, 0:3] -= np.eye(3) * var_r
            HPH[3:6, 3:6] -= np.eye(3) * var_p
            inflation = worst / CHI2_3_999
            for _ in range(30):
                Si = HPH.copy()
                Si[0:3, 0:3] += np.eye(3) * var_r * inflation
                Si[3:6, 3:6] += np.eye(3) * var_p * inflation
                d2 = max(
                    float(r_rot @ np.linalg.solve(Si[0:3, 0:3], r_rot)),
                    float(r_pos @ np.linalg.solve(Si[3:6, 3:6], r_pos)),
                )
                if d2 <= CHI2_3_999:
                    break
                inflation *= d2 / CHI2_3_999
        Rm = np.diag([var_r * inflation] * 3 + [var_p * inflation] * 3)
        self._apply(H, y, Rm, consider_fixture)
        self._updates += 1
        if self._updates % 1024 == 0:  # rounding creeps into the rotations over many steps
            f.R, t.R = orthonormalize(f.R), orthonormalize(t.R)
        return GateResult(True, d2_rot, d2_pos, inflation)

    # ------------------------------------------------------------ outputs

    def fixture_at(self, t_ns: int) -> tuple[Body, np.ndarray]:
        """The fixture (and its pose covariance) predicted to `t_ns`, the filter untouched."""
        assert self.fixture is not None
        f = self.fixture
        dt = (t_ns - self.t_ns) * 1e-9
        if dt <= 0:
            return f, self.P[:6, :6].copy()
        n = self.noise
        half = 0.5 * dt * dt
        R = exp_so3(f.w * dt + self.f_alpha * half) @ f.R
        body = Body(
            R, f.p + f.v * dt + self.f_acc * half, f.v + self.f_acc * dt, f.w + self.f_alpha * dt
        )
        F = np.eye(FIX_DIM)
        Q = np.zeros((FIX_DIM, FIX_DIM))
        tau_a = n.fixture_acc_tau_outage_s if self.freeze_motion else n.fixture_acc_tau_s
        decay_a = math.exp(-dt / tau_a)
        qa, qw = (
            (n.fixture_accel_outage, n.fixture_angacc_outage)
            if self.freeze_motion
            else (n.fixture_accel, n.fixture_angacc)
        )
        _fill_body(F, Q, 0, np.eye(3), dt, math.exp(-dt / n.fixture_w_tau_s), 1.0, qa, qw)
        _fill_accelerations(F, Q, dt, decay_a, n)
        Pf = F @ self.P[FIX, FIX] @ F.T + Q
        return body, Pf[:6, :6]

    def fixture_cov6(self) -> np.ndarray:
        """Fixture pose covariance, [rotation, position], world frame."""
        return self.P[:6, :6].copy()

    def tx_cov(self) -> np.ndarray:
        """Transmitter 12x12 block."""
        return self.P[TX, TX].copy()


_I3 = np.eye(3)


def _fill_accelerations(
    F: np.ndarray, Q: np.ndarray, dt: float, decay: float, n: ProcessNoise
) -> None:
    """Write the fixture's acceleration couplings and their (white jerk) noise."""
    half = 0.5 * dt * dt
    F[F_TH, F_AL] = _I3 * half
    F[F_P, F_A] = _I3 * half
    F[F_V, F_A] = _I3 * dt
    F[F_W, F_AL] = _I3 * dt
    F[F_A, F_A] = _I3 * decay
    F[F_AL, F_AL] = _I3 * decay
    Q[F_A, F_A] = _I3 * (n.fixture_jerk * dt)
    Q[F_AL, F_AL] = _I3 * (n.fixture_angjerk * dt)


def _fill_body(
    F: np.ndarray,
    Q: np.ndarray,
    off: int,
    step_R: np.ndarray,
    dt: float,
    decay: float,
    v_decay: float,
    accel_psd: float,
    angacc_psd: float,
) -> None:
    """Write one body's transition and process noise blocks at offset `off` (0 or TX0).

    The same matrices as `motion.transition_block` and `motion.noise_block`,
    written in place with slices (fancy indexing costs several times more):
    this runs at every measurement.
    """
    o = off
    F[o : o + 3, o : o + 3] = step_R
    F[o : o + 3, o + 9 : o + 12] = _I3 * dt
    F[o + 3 : o + 6, o + 6 : o + 9] = _I3 * dt
    F[o + 9 : o + 12, o + 9 : o + 12] = _I3 * decay
    if v_decay != 1.0:
        F[o + 6 : o + 9, o + 6 : o + 9] = _I3 * v_decay
    d1, d2, d3 = dt, dt * dt / 2.0, dt**3 / 3.0
    Q[o + 3 : o + 6, o + 3 : o + 6] = _I3 * (accel_psd * d3)
    Q[o + 3 : o + 6, o + 6 : o + 9] = Q[o + 6 : o + 9, o + 3 : o + 6] = _I3 * (accel_psd * d2)
    Q[o + 6 : o + 9, o + 6 : o + 9] = _I3 * (accel_psd * d1)
    Q[o : o + 3, o : o + 3] = _I3 * (angacc_psd * d3)
    Q[o : o + 3, o + 9 : o + 12] = Q[o + 9 : o + 12, o : o + 3] = _I3 * (angacc_psd * d2)
    Q[o + 9 : o + 12, o + 9 : o + 12] = _I3 * (angacc_psd * d1)


__all__ = ["CHI2_3_999", "DIM", "GateResult", "ObjectFilter", "ProcessNoise", "exp_so3"]
