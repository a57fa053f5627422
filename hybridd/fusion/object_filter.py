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
that injection. The linear algebra is the textbook update (Joseph form for
the Schmidt variant), run in the compiled `kernels` (this module keeps the
state and says what each step means; the kernels do the arithmetic).

Pure and deterministic: time comes in with the measurements; no clock, no
I/O, no randomness.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hybridd.fusion import kernels
from hybridd.fusion.motion import BODY_DIM, Body
from hybridd.fusion.so3 import exp_so3, orthonormalize, skew

FIX_DIM = BODY_DIM + 6  # the fixture also carries its linear and angular acceleration
TX0 = FIX_DIM  # where the transmitter's block starts
DIM = FIX_DIM + BODY_DIM
F_TH, F_P, F_V, F_W = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)
F_A, F_AL = slice(12, 15), slice(15, 18)
T_TH, T_P, T_V, T_W = (slice(TX0 + k, TX0 + k + 3) for k in (0, 3, 6, 9))
T_POSE, T_VEL = slice(TX0, TX0 + 6), slice(TX0 + 6, TX0 + 12)
FIX, TX = slice(0, FIX_DIM), slice(TX0, DIM)

CHI2_3_999 = 16.266  # 3 degrees of freedom, 99.9 %
# A reference reading this far from the state's prediction, while the laser sees the fixture,
# says the transmitter is lost, not the field bent (the metal zone bends it by centimetres
# and degrees); this many in a row re-anchor it (`tx_lost`): one garbled reading does not.
# A fixture turned this far from a rigid fix at a reacquisition is lost too (`fixture_lost`)
TX_LOST_M = 0.25
TX_LOST_RAD = math.radians(15.0)
TX_LOST_READINGS = 3


@dataclass(frozen=True, slots=True)
class ProcessNoise:
    """White-acceleration spectral densities of the two bodies."""

    fixture_accel: float = 1.0  # (m/s^2)^2 / Hz: a head walking and turning, laser in sight
    fixture_angacc: float = 20.0  # (rad/s^2)^2 / Hz
    # in an outage only the magnetic readings follow the head (a worker bends, turns):
    # a stiff motion model would lag them
    fixture_accel_outage: float = 30.0
    fixture_angacc_outage: float = 300.0
    tx_accel_moving: float = 0.5  # the lower back while walking
    tx_angacc_moving: float = 0.2
    tx_accel_still: float = 2e-5  # the lower back of a worker standing or bent
    tx_angacc_still: float = 2e-3
    tx_moving_speed_m_s: float = 0.3  # the transmitter counts as moving above this
    fixture_w_tau_s: float = 0.2  # angular velocity relaxation time constants
    tx_w_tau_s: float = 0.1
    # in an outage the transmitter is taken to come to rest (the seed paper's assumption):
    # its velocity, estimated from noisy readings, must not be extrapolated for seconds;
    # the time constant is scaled by the motion class (a transmitter already still stops at
    # once: the few cm/s left over from slowing down would carry it mm away)
    tx_v_tau_outage_s: float = 0.3
    # ... and once the laser is back its velocity is open again (the worker may walk off:
    # a velocity the outage has pinned to zero would keep it from following), per axis
    tx_v_reacquire_m_s: float = 0.1
    fixture_jerk: float = 400.0  # (m/s^3)^2 / Hz, drives the fixture's acceleration
    fixture_angjerk: float = 4000.0  # (rad/s^3)^2 / Hz
    fixture_acc_tau_s: float = 0.3  # acceleration correlation time, laser in sight
    fixture_acc_tau_outage_s: float = 0.03
    # ... and to drift, in an outage, within bounds (a bending worker's lower back moves
    # up to ~15 mm and 3 degrees, over the bend): the uncertainty grows over a couple of
    # seconds, then saturates; in an outage this is the transmitter's only uncertainty
    # growth (its process noise is not applied there, see `_bounded_drift`). It changes
    # the published covariances (and the accuracy flags) only, never the estimates: 1.3
    # deg over 2 s (were 1.0 over 1 s; the first ~0.4 s of an outage it is now narrower,
    # then wider) leave every pose as it was and bring the head's NEES in outages closer
    # to its band (in band 86.3 -> 87.6 %, held-out seeds 88.4 -> 89.1 %), the flag goal
    # still met in every outage, and the offline smoother, which weighs its two passes by
    # them, 8-17 % closer in outages
    tx_drift_pos_m: float = 0.005  # per axis
    tx_drift_rot_rad: float = math.radians(1.3)  # per axis
    tx_drift_tau_s: float = 2.0
    # An outage that begins while the worker walks (the laser's beams left behind, a gap
    # between two beacon pairs, a shelf passed) is no stop-and-bend: the worker walks on.
    # Above `tx_walking_speed_m_s` (fully at twice it) the transmitter keeps its horizontal
    # velocity for `tx_v_tau_walking_s` instead of coming to rest (`walk`, `_walk_cov`).
    # Where the walk goes nothing in an outage can see: the published covariance is the
    # mean square error of that guess if the worker walks on (probability
    # `tx_walk_on_probability`, straight on within `tx_walk_heading_sigma_rad`) or stops
    # at once. An avatar that stops dead, then jumps metres at the next fix, is what this
    # spares.
    tx_walking_speed_m_s: float = 0.4
    tx_v_tau_walking_s: float = 8.0
    tx_walk_on_probability: float = 0.8
    tx_walk_heading_sigma_rad: float = 0.3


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
        self._q = kernels.process_params(self.noise)
        # the nominal state, one vector (kernels.X_DIM); the bodies are views into it
        self.x = np.zeros(kernels.X_DIM)
        x = self.x
        self._fixture = Body(x[0:9].reshape(3, 3), x[9:12], x[12:15], x[15:18])
        self._tx = Body(x[24:33].reshape(3, 3), x[33:36], x[36:39], x[39:42])
        self._has_fixture = False
        self._has_tx = False
        self.P = np.zeros((DIM, DIM))
        self.t_ns = 0
        self.tx_moving = 1.0  # 0 still .. 1 walking, from the transmitter's speed
        self.freeze_motion = False  # during an outage the motion class is not re-estimated
        self._updates = 0
        self.version = 0  # bumped whenever P changes (outputs cache what they derive from it)
        self.drift_rot_var = 0.0  # unobservable transmitter drift in an outage, per axis
        self.drift_pos_var = 0.0
        # the outage under way (`_outage_begins`): begun walking how far (0..1,
        # `ProcessNoise.tx_walking_speed_m_s`), at what speed and heading (world xy), for how
        # long so far, and the walk's position covariance (world xy, m^2)
        self.in_outage = False
        self.walk = 0.0
        self.walk_rate_per_s = 0.0  # the horizontal velocity's decay rate then (0: at rest)
        self.walk_speed_m_s = 0.0
        self.walk_heading_xy = (1.0, 0.0)
        self.outage_s = 0.0
        self.walk_cov_xy = np.zeros((2, 2))
        self.tx_lost_readings = 0  # reference readings in a row that say it is lost

    # ------------------------------------------------------------ state

    @property
    def fixture(self) -> Body | None:
        """The fixture's nominal state (views into `x`), None before the first fix."""
        return self._fixture if self._has_fixture else None

    @fixture.setter
    def fixture(self, body: Body | None) -> None:
        self._has_fixture = body is not None
        if body is not None:
            _copy_into(self._fixture, body)

    @property
    def tx(self) -> Body | None:
        """The transmitter's nominal state (views into `x`), None before it is placed."""
        return self._tx if self._has_tx else None

    @tx.setter
    def tx(self, body: Body | None) -> None:
        self._has_tx = body is not None
        if body is not None:
            _copy_into(self._tx, body)

    @property
    def f_acc(self) -> np.ndarray:
        """The fixture's linear acceleration, world, m/s^2 (a view into `x`)."""
        return self.x[18:21]

    @f_acc.setter
    def f_acc(self, value: np.ndarray) -> None:
        self.x[18:21] = value

    @property
    def f_alpha(self) -> np.ndarray:
        """The fixture's angular acceleration, world, rad/s^2 (a view into `x`)."""
        return self.x[21:24]

    @f_alpha.setter
    def f_alpha(self, value: np.ndarray) -> None:
        self.x[21:24] = value

    @property
    def initialised(self) -> bool:
        return self._has_fixture and self._has_tx

    def snapshot(self) -> tuple:
        return (
            self.x.copy(),
            self.P.copy(),
            self._has_fixture,
            self._has_tx,
            self.t_ns,
            self.tx_moving,
            self.freeze_motion,
            self.drift_rot_var,
            self.drift_pos_var,
            (self.in_outage, self.walk, self.walk_rate_per_s, self.walk_speed_m_s,
             self.walk_heading_xy, self.outage_s, self.walk_cov_xy.copy()),
            self.tx_lost_readings,
        )  # fmt: skip

    def restore(self, snap: tuple) -> None:
        x, P, self._has_fixture, self._has_tx, self.t_ns, self.tx_moving = snap[:6]
        self.freeze_motion, self.drift_rot_var, self.drift_pos_var, walk = snap[6:10]
        self.tx_lost_readings = snap[10]
        self.in_outage, self.walk, self.walk_rate_per_s, self.walk_speed_m_s = walk[:4]
        self.walk_heading_xy, self.outage_s, self.walk_cov_xy = walk[4], walk[5], walk[6].copy()
        self.x[:] = x
        self.P = P.copy()
        self.version += 1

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
        """Place the transmitter from one reference reading and the current fixture (with
        the fixture's velocity: a worker walks with their head)."""
        self.version += 1
        assert self.fixture is not None
        f = self.fixture
        R_w_refrx = f.R @ self.R_X
        p_w_refrx = f.p + f.R @ self.p_X
        R_wt = R_w_refrx @ R_tx_refrx.T
        p_wt = p_w_refrx - R_wt @ p_tx_refrx
        self.tx = Body(R_wt, p_wt, f.v.copy(), np.zeros(3))
        self.tx_lost_readings = 0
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
        if dt <= 0 or not self._has_fixture:
            self.t_ns = max(self.t_ns, t_ns)
            return
        if self._has_tx and self.freeze_motion and not self.in_outage:
            self._outage_begins()
        self.tx_moving = kernels.predict_x(
            self.P, self.x, self._has_tx, dt, self._q, self.freeze_motion, self.tx_moving,
            self.walk_rate_per_s,
        )  # fmt: skip
        self.version += 1
        if self._has_tx and self.freeze_motion:
            self._bounded_drift(dt)
        self.t_ns = t_ns

    def _outage_begins(self) -> None:
        """Is the worker walking on into this outage (`ProcessNoise.tx_walking_speed_m_s`)?
        If so, the transmitter walks on, level. (Its velocity smoothed over the sway's
        swings was tried: it lags a worker who has just set off, and walked on too slowly.)"""
        self.in_outage = True
        vx, vy = float(self.x[36]), float(self.x[37])  # the transmitter's, world xy
        speed = math.hypot(vx, vy)
        lo = self.noise.tx_walking_speed_m_s
        # only a velocity the filter knows better than walking from standing: one that has
        # had no reference reading yet (its prior is 1 m/s) holds whatever the fixture's
        # last motion left in it, and a worker bending over as a late-started tracker's
        # first readings came would walk on at metres a second, unseen (walking, it is
        # known to 0.1-0.2 m/s)
        v_var = self.P[T_V, T_V][:2, :2]
        known = math.sqrt(max(float(np.linalg.eigvalsh(v_var)[-1]), 0.0)) < lo
        self.walk = min(1.0, max(0.0, (speed - lo) / lo)) if known else 0.0
        self.walk_speed_m_s = speed
        self.walk_heading_xy = (vx / speed, vy / speed) if speed > 0 else (1.0, 0.0)
        self.outage_s = 0.0
        self.walk_rate_per_s = 0.0
        if self.walk > 0.0:
            self.x[36:39] = (vx, vy, 0.0)
            # the rate of its decay blended from coming to rest's towards the walk's: a worker
            # at a walk's lower speeds is taken to be slowing down
            tau_rest = self.noise.tx_v_tau_outage_s * self.tx_moving
            self.walk_rate_per_s = self.walk / self.noise.tx_v_tau_walking_s + (
                (1.0 - self.walk) / tau_rest if tau_rest > 0 else 0.0
            )

    def _bounded_drift(self, dt: float) -> None:
        """Grow the transmitter's unobservable drift variance towards its bound (outage only).

        Kept apart from P: nothing in an outage can tell this drift from the
        head's own motion, so it must not steer the estimate (in P it would
        let the transmitter soak up the head's bending); it only widens the
        covariance every published pose carries (`drift_cov`). For the same
        reason the transmitter's process noise is off in an outage: this is
        its only uncertainty growth there.
        """
        n = self.noise
        k = min(1.0, 2.0 * dt / n.tx_drift_tau_s)
        self.drift_rot_var += k * (n.tx_drift_rot_rad**2 - self.drift_rot_var)
        self.drift_pos_var += k * (n.tx_drift_pos_m**2 - self.drift_pos_var)
        self.outage_s += dt
        if self.walk > 0.0:
            self.walk_cov_xy = self._walk_cov()

    def end_outage(self) -> None:
        """The laser sees the fixture again: the drift is measured, not guessed, from now on.

        After an outage (any gap in the laser longer than `laser_fresh_ns` that
        the filter predicted across) the transmitter's velocity is open again
        (`tx_v_reacquire_m_s`, its cross-covariances dropped): the outage held
        it at rest, and the worker may walk off.
        """
        if self.drift_rot_var > 0.0 and self._has_tx:  # the end of an outage
            var_v = np.maximum(np.diag(self.P[T_V, T_V]), self.noise.tx_v_reacquire_m_s**2)
            self.P[T_V, :] = 0.0
            self.P[:, T_V] = 0.0
            self.P[T_V, T_V] = np.diag(var_v)  # at least reopened; a walk's, if more
            self.version += 1
        self.drift_rot_var = 0.0
        self.drift_pos_var = 0.0
        self.in_outage = False
        self.walk = self.walk_rate_per_s = self.walk_speed_m_s = self.outage_s = 0.0
        self.walk_cov_xy = np.zeros((2, 2))

    def absorb_drift(self) -> None:
        """The laser is back: the transmitter's drift, kept out of P through the outage
        (`_bounded_drift`), into P, for the transmitter and the fixture riding on it
        together, so that the first fix explains its jump by where the transmitter went;
        with a walk on, the walk's velocity too (the worker walked on, or stopped), so that
        it corrects the velocity the outage walked them on at. Without it the gate of one
        or two PTs refused those of a worker who had walked on or stopped (P knew nothing
        of it), and the update of a full fix explained the jump by the fixture's velocity
        (metres a second off, the first laser poses overconfident). `end_outage` then ends
        the drift's bookkeeping."""
        if self.tx is None or not self.in_outage:
            return
        # the error of [theta_f, p_f, v_f, ..., theta_t, p_t, v_t] per drift (phi, rho, nu)
        J = np.zeros((DIM, 9))
        J[F_TH, 0:3] = np.eye(3)
        J[F_P, 0:3] = -skew(self.fixture.p - self.tx.p)  # the fixture's lever on the rotation
        J[F_P, 3:6] = J[F_V, 6:9] = np.eye(3)
        J[T_TH, 0:3] = J[T_P, 3:6] = J[T_V, 6:9] = np.eye(3)
        C = np.zeros((9, 9))
        C[0:3, 0:3] = np.eye(3) * self.drift_rot_var
        C[3:6, 3:6] = np.eye(3) * self.drift_pos_var
        if self.walk > 0.0:
            pos, cross, vel = self._walk_joint()
            C[3:5, 3:5] += pos
            C[3:5, 6:8] = C[6:8, 3:5] = cross
            C[6:8, 6:8] = vel
        self.P += J @ C @ J.T
        self.version += 1

    def _walk_cov(self) -> np.ndarray:
        """The position covariance (world xy) of walking on, `outage_s` into the outage."""
        return self._walk_joint()[0]

    def _walk_joint(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The walk on's error now, world xy: its position, position-velocity and velocity
        covariances.

        The transmitter's mean walks `D_mean` at a speed decaying at `walk_rate_per_s`; had
        the worker stopped at once it would have gone `D_rest` (its speed decaying as coming
        to rest's), had they walked on, `v t` at their speed `v`. Along the heading the
        covariances are those of the errors over the two cases (`tx_walk_on_probability`
        of walking on, the rest of stopping); across it, the walk's heading uncertainty
        over `v t` and `v`.
        """
        n, t, v, walk = self.noise, self.outage_s, self.walk_speed_m_s, self.walk

        def walked(tau: float) -> tuple[float, float]:  # the distance gone, the speed now
            if tau <= 0:
                return 0.0, 0.0
            return v * tau * -math.expm1(-t / tau), v * math.exp(-t / tau)

        tau_rest = n.tx_v_tau_outage_s * self.tx_moving
        (d_mean, v_mean), (d_rest, v_rest) = walked(1.0 / self.walk_rate_per_s), walked(tau_rest)
        p = walk * n.tx_walk_on_probability
        # (probability, position error, velocity error) of stopping, and of walking on
        cases = ((1.0 - p, d_rest - d_mean, v_rest - v_mean), (p, v * t - d_mean, v - v_mean))
        var_p = sum(w * dp * dp for w, dp, _ in cases)
        cov_pv = sum(w * dp * dv for w, dp, dv in cases)
        var_v = sum(w * dv * dv for w, _, dv in cases)
        h2 = p * n.tx_walk_heading_sigma_rad**2  # across: the heading's spread
        u = np.array(self.walk_heading_xy)
        along, across = np.outer(u, u), np.eye(2) - np.outer(u, u)
        return (
            var_p * along + h2 * (v * t) ** 2 * across,
            cov_pv * along + h2 * v * t * v * across,
            var_v * along + h2 * v * v * across,
        )

    def drift_cov(self, p_world: np.ndarray) -> np.ndarray | None:
        """The drift's covariance at a point riding on the transmitter (6x6), or None."""
        if self.tx is None or not self.in_outage:
            return None
        lever = p_world - self.tx.p
        L = skew(lever)
        C = np.zeros((6, 6))
        C[:3, :3] = np.eye(3) * self.drift_rot_var
        C[:3, 3:] = C[:3, :3] @ L  # cov(dtheta, -L dtheta)^T pattern: rot x (lever)
        C[3:, :3] = C[:3, 3:].T
        C[3:, 3:] = self.drift_rot_var * (L @ L.T) + np.eye(3) * self.drift_pos_var
        C[3:5, 3:5] += self.walk_cov_xy  # the walk on, horizontal
        return C

    # ------------------------------------------------------------ updates

    def _apply(
        self, H: np.ndarray, y: np.ndarray, Rm: np.ndarray, consider_fixture: bool = False
    ) -> None:
        dx = kernels.kalman_update(self.P, H, y, Rm, consider_fixture)
        self.version += 1
        self.inject(dx)

    def inject(self, dx: np.ndarray) -> None:
        """Fold a full error-state estimate into the nominal state."""
        assert self._has_fixture
        kernels.inject_x(dx, self.x, self._has_tx)

    def laser_points(
        self, s_fixture: np.ndarray, z_world: np.ndarray, sigma_m: float, gate: bool = True
    ) -> np.ndarray:
        """Update with PTs seen in the world; return which ones passed the gate."""
        assert self._has_fixture
        ok = kernels.laser_update(
            self.P, self.x, self._has_tx, s_fixture, z_world, sigma_m * sigma_m, gate
        )
        self.version += 1
        return ok

    def predicted_refrx(self) -> tuple[np.ndarray, np.ndarray]:
        """`T_transmitter_refrx` as the state predicts it: rotation, position."""
        assert self.fixture is not None and self.tx is not None
        f, t = self.fixture, self.tx
        R_hat = t.R.T @ f.R @ self.R_X
        p_hat = t.R.T @ (f.p + f.R @ self.p_X - t.p)
        return R_hat, p_hat

    def fixture_lost(self, R_wf: np.ndarray) -> bool:
        """Is the fixture's orientation `TX_LOST_RAD` from a rigid registration's (R_wf)?
        Asked at a reacquisition: nothing in an outage bounds the fixture's error but the
        transmitter's, and a lost transmitter takes the fixture with it. Its position is
        not asked: however far off, the PTs' update corrects it at once (it enters them
        linearly), and placing the fixture anew would forget its velocity (a walk through
        a gap between two beacon pairs came back metres off and was then 1-3 mm worse
        over its first 40 poses); an orientation tens of degrees off is not linear."""
        f = self.fixture
        assert f is not None
        cos = (float(np.trace(f.R.T @ R_wf)) - 1.0) / 2.0
        return math.acos(max(-1.0, min(1.0, cos))) > TX_LOST_RAD

    def tx_lost(self, R_tx_refrx: np.ndarray, p_tx_refrx: np.ndarray, suspect: bool) -> bool:
        """Is the transmitter lost? True at the `TX_LOST_READINGS`th reading in a row that
        is `suspect` (down-weighted by the gate, with a fresh rigid fix of the fixture: the
        caller's to say) and, after its update, further than `TX_LOST_M` or `TX_LOST_RAD` from the
        state's prediction (a down-weighted update moves the state to the gate's edge
        only: a gross error stays gross). Readings the gate took cost nothing here.

        After a long outage the transmitter can be metres and tens of degrees off (it was
        placed from an extrapolated head, or walked on where the worker stopped); the
        laser's first fix then corrects the fixture, and the transmitter through their
        correlation only in part, while its covariance shrinks to centimetres. The robust
        gate would take the readings that follow for a distortion and down-weight them:
        the hands stayed metres off for seconds. The caller re-anchors instead."""
        if not suspect:
            self.tx_lost_readings = 0
            return False
        R_hat, p_hat = self.predicted_refrx()
        dp = float(np.linalg.norm(p_hat - p_tx_refrx))
        cos = (float(np.trace(R_hat.T @ R_tx_refrx)) - 1.0) / 2.0
        far = dp > TX_LOST_M or math.acos(max(-1.0, min(1.0, cos))) > TX_LOST_RAD
        self.tx_lost_readings = self.tx_lost_readings + 1 if far else 0
        return self.tx_lost_readings >= TX_LOST_READINGS

    def refrx_model(
        self, R_tx_refrx: np.ndarray, p_tx_refrx: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(innovation [rot, pos], Jacobian 6x30) of a reference reading."""
        assert self.fixture is not None and self.tx is not None
        f, t = self.fixture, self.tx
        return kernels.refrx_model(f.R, f.p, t.R, t.p, self.R_X, self.p_X, R_tx_refrx, p_tx_refrx)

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
        assert self._has_fixture and self._has_tx
        accepted, d2_rot, d2_pos, inflation = kernels.refrx_update(
            self.P, self.x, self.R_X, self.p_X, R_tx_refrx, p_tx_refrx,
            sig_r * sig_r, sig_p * sig_p, robust, consider_fixture,
        )  # fmt: skip
        if not accepted:
            return GateResult(False, d2_rot, d2_pos)
        self.version += 1
        self._updates += 1
        if self._updates % 1024 == 0:  # rounding creeps into the rotations over many steps
            self._fixture.R[:] = orthonormalize(self._fixture.R)
            self._tx.R[:] = orthonormalize(self._tx.R)
        return GateResult(True, d2_rot, d2_pos, inflation)

    # ------------------------------------------------------------ outputs

    def fixture_at(self, t_ns: int) -> tuple[Body, np.ndarray]:
        """The fixture (and its pose covariance) predicted to `t_ns`, the filter untouched
        (new arrays: the state's own change in place)."""
        assert self.fixture is not None
        f = self.fixture
        dt = (t_ns - self.t_ns) * 1e-9
        if dt <= 0:
            return f.copy(), self.P[:6, :6].copy()
        kin, cov = kernels.fixture_at_x(self.P, self.x, dt, self._q, self.freeze_motion)
        return Body(*kernels.unpack_kinematics(kin)), cov

    def fixture_cov6(self) -> np.ndarray:
        """Fixture pose covariance, [rotation, position], world frame."""
        return self.P[:6, :6].copy()

    def tx_cov(self) -> np.ndarray:
        """Transmitter 12x12 block."""
        return self.P[TX, TX].copy()


def _copy_into(view: Body, body: Body) -> None:
    view.R[:] = body.R
    view.p[:] = body.p
    view.v[:] = body.v
    view.w[:] = body.w


__all__ = ["CHI2_3_999", "DIM", "GateResult", "ObjectFilter", "ProcessNoise", "exp_so3"]
