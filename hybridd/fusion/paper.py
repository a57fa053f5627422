"""Baseline `mode = "paper"`: the seed paper's own scheme, as a comparison for the estimator.

What the paper does (Sections III.B and III.C), in our `T_a_b` notation:

1. Frames are the laser's: everything is computed once per laser cycle, at
   its epoch. The magnetic readings of each receiver measured since the
   previous laser cycle are averaged (a 22 ms box filter on each receiver's
   `T_transmitter_rx`: arithmetic mean of positions, chordal mean of
   rotations). The average is treated as taken at the laser epoch, which
   it is not (about 11 ms of lag): that lag is part of the scheme.
2. While the laser sees three or more PTs, the fixture pose is the
   paired-point registration; the components follow by eq. (1) with the
   averaged readings.
3. While the line of sight is violated (fewer than three PTs), eq. (6)
   anchored at the last fix a:
   `T_world_fixture(b) = T_world_fixture(a) @ X @ A_ab @ inv(X)`, with
   `A_ab = inv(T_transmitter_refrx(a)) @ T_transmitter_refrx(b)` from the
   averaged reference readings; the components by eq. (1) with that fixture.
4. A Kalman filter on each output position (filterpy's `KalmanFilter`,
   constant velocity, 6 states `[p, v]` per component), whose measurement
   noise is scaled up during the LOS violation "to account for the
   transmitter's motion". Orientations pass through unfiltered.

The measurement noise is the first-order variance of each output given the
laser's and the magnetic noise models (`hold.component_cov`); the scale
factor during a violation is ours (`PaperOptions.los_noise_scale`): the seed
text we have stops before Section IV's numbers. The output covariance is the
Kalman filter's position block and the unfiltered rotation variance (scaled
alike): it does not grow with the outage's length, which is exactly what the
paper's scheme cannot tell, and what `bench/accuracy.py` shows.

filterpy fits here (a linear filter on a 1-D vector state, once per laser
cycle per component); its `Q_continuous_white_noise` goes through scipy's
`block_diag` at tens of µs a call, so Q is cached per time step.

Same interface as `ObjectEstimator`. Pure and deterministic: no clock, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter

from hybridd.fusion.estimator import EstimatorConfig
from hybridd.fusion.hold import LaserFix, T_of, component_cov, laser_fix, make_pose
from hybridd.fusion.observations import (
    LaserObservation,
    MagneticObservation,
    Observation,
    PoseEstimate,
)
from hybridd.fusion.so3 import orthonormalize
from hybridd.geometry.chain import A_refrx_motion, T_world_rx, los_recovery

_H = np.hstack([np.eye(3), np.zeros((3, 3))])


@dataclass(frozen=True, slots=True)
class PaperOptions:
    """Settings of the paper's scheme that the paper leaves open."""

    los_noise_scale: float = 10.0  # sigma factor on the measurement noise while LOS is violated
    head_accel_psd: float = 30.0  # (m/s^2)^2/Hz, white acceleration of the output KF (head)
    component_accel_psd: float = 2000.0  # the same for hands (as the main estimator's)
    kalman: bool = True  # False: publish eq. (1) / eq. (6) unfiltered


@dataclass(frozen=True, slots=True)
class Averaged:
    """One receiver's readings between two laser cycles, box-averaged."""

    T_tx_rx: np.ndarray
    n: int


@dataclass(slots=True)
class PaperStats:
    frames: int = 0
    fixes: int = 0
    bridged_frames: int = 0
    late_magnetic: int = 0  # readings measured before an already processed laser epoch
    late_laser: int = 0


@dataclass(slots=True)
class _Anchor:
    fix: LaserFix
    ref: Averaged  # the averaged reference reading of the fix's frame


@dataclass(slots=True)
class _Track:
    kf: KalmanFilter
    t_ns: int
    accel_psd: float
    q_cache: dict[int, np.ndarray] = field(default_factory=dict)


def box_average(readings: list[MagneticObservation]) -> Averaged:
    """Mean `T_transmitter_rx` of a receiver's readings (chordal mean rotation)."""
    if len(readings) == 1:
        r = readings[0]
        return Averaged(T_of(r.R_tx_rx, r.p_tx_rx_m), 1)
    R = orthonormalize(np.sum([r.R_tx_rx for r in readings], axis=0))
    p = np.mean([r.p_tx_rx_m for r in readings], axis=0)
    return Averaged(T_of(R, p), len(readings))


class PaperEstimator:
    """The seed paper's hybrid scheme for one tracked object."""

    def __init__(
        self, name: str, config: EstimatorConfig, options: PaperOptions | None = None
    ) -> None:
        self.name = name
        self.config = config
        self.options = options or PaperOptions()
        self.X = np.asarray(config.X_fixture_refrx, float)
        self.addresses = {config.reference_address, *config.components}
        self.pending: dict[int, list[MagneticObservation]] = {a: [] for a in self.addresses}
        self.averages: dict[int, Averaged] = {}
        self.frame_ns: int | None = None
        self.anchor: _Anchor | None = None
        self.tracks: dict[str, _Track] = {}
        self.raw: dict[str, np.ndarray] = {}  # last frame's eq. (1) / eq. (6) poses, pre-KF
        self.stats = PaperStats()

    def observe(self, obs: Observation) -> list[PoseEstimate]:
        """Apply one observation; return the poses it produced (possibly none)."""
        if isinstance(obs, MagneticObservation):
            if obs.address in self.pending:
                if self.frame_ns is not None and obs.t_ns <= self.frame_ns:
                    self.stats.late_magnetic += 1
                else:
                    self.pending[obs.address].append(obs)
            return []
        if self.frame_ns is not None and obs.t_ns <= self.frame_ns:
            self.stats.late_laser += 1
            return []
        return self._frame(obs)

    # ------------------------------------------------------------ one laser frame

    def _take_averages(self, t_ns: int) -> None:
        """Average each receiver's readings measured up to `t_ns`; later ones wait."""
        for a, lst in self.pending.items():
            now = [r for r in lst if r.t_ns <= t_ns]
            if now:
                self.averages[a] = box_average(now)
                self.pending[a] = [r for r in lst if r.t_ns > t_ns]

    def _frame(self, obs: LaserObservation) -> list[PoseEstimate]:
        cfg, t = self.config, obs.t_ns
        self.frame_ns = t
        self.stats.frames += 1
        self._take_averages(t)
        ref = self.averages.get(cfg.reference_address)
        fix = laser_fix(cfg, obs)
        scale2 = 1.0
        if fix is not None:
            self.stats.fixes += 1
            if ref is not None:
                self.anchor = _Anchor(fix, ref)
            T_wf, cov_f = fix.T_world_fixture, fix.cov
            age = 0
        elif self.anchor is not None and ref is not None:
            self.stats.bridged_frames += 1
            a = self.anchor
            A_ab = A_refrx_motion(a.ref.T_tx_rx, ref.T_tx_rx)
            # eq. (6); the fix is already in the world frame (T_world_beacon folded in)
            T_wf = los_recovery(a.fix.T_world_fixture, self.X, A_ab)
            cov_f = self._eq6_cov(a, ref)
            age = t - a.fix.t_ns
            scale2 = self.options.los_noise_scale**2
        else:
            return []
        out = [self._publish(cfg.head_name, t, T_wf, cov_f, age, scale2, head=True)]
        if ref is None:
            return out
        for addr, name in cfg.components.items():
            rx = self.averages.get(addr)
            if rx is None:
                continue
            T_w_rx = T_world_rx(np.eye(4), T_wf, self.X, ref.T_tx_rx, rx.T_tx_rx)
            cov = component_cov(
                cfg, cov_f, T_wf, T_w_rx, ref.T_tx_rx[:3, 3], rx.T_tx_rx[:3, 3], ref.n, rx.n
            )
            out.append(self._publish(name, t, T_w_rx, cov, age, scale2, head=False))
        return out

    def _eq6_cov(self, a: _Anchor, ref: Averaged) -> np.ndarray:
        """First-order variance of eq. (6): the anchor fix and two averaged reference readings."""
        sp_a, sr_a = self.config.magnetic.sigmas(a.ref.T_tx_rx[:3, 3])
        sp_b, sr_b = self.config.magnetic.sigmas(ref.T_tx_rx[:3, 3])
        rot_mag = sr_a**2 / a.ref.n + sr_b**2 / ref.n
        lever = float(np.linalg.norm(self.X[:3, 3]))
        pos_mag = sp_a**2 / a.ref.n + sp_b**2 / ref.n + rot_mag * lever**2
        return a.fix.cov + np.diag([rot_mag] * 3 + [pos_mag] * 3)

    # ------------------------------------------------------------ output filter

    def _publish(
        self,
        name: str,
        t_ns: int,
        T_world: np.ndarray,
        cov: np.ndarray,
        age_ns: int,
        scale2: float,
        head: bool,
    ) -> PoseEstimate:
        self.raw[name] = T_world
        Rm = cov[3:, 3:] * scale2
        out_cov = np.zeros((6, 6))
        out_cov[:3, :3] = cov[:3, :3] * scale2
        if not self.options.kalman:
            out_cov[3:, 3:] = Rm
            return make_pose(self.name, self.config, name, t_ns, T_world, out_cov, age_ns)
        o = self.options
        track = self.tracks.get(name)
        z = T_world[:3, 3]
        if track is None:
            kf = KalmanFilter(dim_x=6, dim_z=3)
            kf.x = np.concatenate([z, np.zeros(3)])  # 1-D: see the field notes on filterpy
            kf.P = np.diag([*np.diag(Rm), 1.0, 1.0, 1.0])
            kf.H = _H.copy()
            psd = o.head_accel_psd if head else o.component_accel_psd
            self.tracks[name] = track = _Track(kf, t_ns, psd)
        else:
            kf = track.kf
            dt_ns = t_ns - track.t_ns
            dt = dt_ns * 1e-9
            F = np.eye(6)
            F[:3, 3:] = np.eye(3) * dt
            key = dt_ns // 1000  # µs
            Q = track.q_cache.get(key)
            if Q is None:
                Q = Q_continuous_white_noise(
                    2, key * 1e-6, track.accel_psd, block_size=3, order_by_dim=False
                )
                if len(track.q_cache) < 256:
                    track.q_cache[key] = Q
            kf.predict(F=F, Q=Q)
            kf.update(z, R=Rm)
            track.t_ns = t_ns
        out_cov[3:, 3:] = kf.P[:3, :3]
        T_out = T_of(T_world[:3, :3], kf.x[:3])
        return make_pose(self.name, self.config, name, t_ns, T_out, out_cov, age_ns, kf.x[3:])
