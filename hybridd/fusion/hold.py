"""Baseline "hold": keep the last laser pose of the fixture through an outage.

The simplest thing a hybrid tracker can do when the laser loses the
fixture: publish the head where the laser last saw it, and put every other
component in the world by eq. (1) with that held fixture and the *current*
magnetic readings,

    T_world_rxi = T_world_fixture(last fix) @ X @ inv(T_transmitter_refrx(now))
                  @ T_transmitter_rxi(now).

Its error through an outage is the head's own motion since the last fix
(for the head) and that motion carried onto the transmitter (for the
components). It exists to be beaten: `bench/accuracy.py` sets the main
estimator and the paper's scheme against it.

Same interface as `ObjectEstimator` (`observe(obs) -> list[PoseEstimate]`,
constructor `(name, EstimatorConfig)`). The helpers that the baselines share
(a laser fix from three or more PTs, the source of a pose, building a
`PoseEstimate` with its accuracy flag) live here too, because this is the
smallest of the baselines. Pure and deterministic: no clock, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hybridd.fusion.estimator import AccuracyLimit, EstimatorConfig
from hybridd.fusion.observations import (
    LaserObservation,
    MagneticObservation,
    Observation,
    PoseEstimate,
    Source,
)
from hybridd.geometry.fixture import TooFewTranspondersError


@dataclass(frozen=True, slots=True)
class LaserFix:
    """The fixture's world pose registered from one laser cycle's PTs."""

    t_ns: int
    T_world_fixture: np.ndarray  # (4, 4)
    cov: np.ndarray  # (6, 6), COV_LAYOUT: [rot world rad, pos world m]


def laser_fix(config: EstimatorConfig, obs: LaserObservation) -> LaserFix | None:
    """Paired-point registration of the fixture from >= 3 PTs, or None.

    The PTs arrive in the world frame (the laser feed applied the site
    survey), so the registration's "beacon" frame is the world here. The
    fixture-frame right-perturbation covariance of the registration is
    rotated into the world-frame left form of `COV_LAYOUT`. A fit that fails
    the registration's chi-square test (a reflection, a moved PT) is no fix.
    """
    geo = config.fixture
    index = {pid: i for i, pid in enumerate(geo.ids)}
    pts = np.full(geo.pts_fixture_m.shape, np.nan)
    for pid, p in zip(obs.pt_ids, np.asarray(obs.pts_world_m, float), strict=True):
        if pid in index:
            pts[index[pid]] = p
    if int(np.isfinite(pts[:, 0]).sum()) < 3:
        return None
    try:
        fix = geo.register(pts, sigma_m=config.laser_sigma_m)
    except TooFewTranspondersError:
        return None
    if not fix.consistent:
        return None
    return LaserFix(obs.t_ns, fix.T_beacon_fixture.copy(), fix.cov_beacon())


def source_of(config: EstimatorConfig, age_ns: int | None) -> tuple[Source, float]:
    """Source and bridged ms of a pose whose last laser fix is `age_ns` old (as the main one)."""
    if age_ns is None:
        return "magnetic-only", math.inf
    if age_ns <= config.laser_fresh_ns:
        return "laser", 0.0
    if age_ns > config.max_bridge_s * 1e9:
        return "magnetic-only", age_ns / 1e6
    return "bridged", age_ns / 1e6


def make_pose(
    obj: str,
    config: EstimatorConfig,
    component: str,
    t_ns: int,
    T_world: np.ndarray,
    cov: np.ndarray,
    age_ns: int | None,
    v_world_m_s: np.ndarray | None = None,
) -> PoseEstimate:
    """A `PoseEstimate` with the main estimator's source and accuracy-flag rules."""
    source, bridged_ms = source_of(config, age_ns)
    limit = config.limits.get(component, AccuracyLimit())
    ok = np.trace(cov[3:, 3:]) <= limit.pos_m**2 and np.trace(cov[:3, :3]) <= limit.rot_rad**2
    return PoseEstimate(
        object=obj,
        component=component,
        t_ns=t_ns,
        R_world=T_world[:3, :3].copy(),
        p_world_m=T_world[:3, 3].copy(),
        v_world_m_s=np.zeros(3) if v_world_m_s is None else np.asarray(v_world_m_s).copy(),
        w_world_rad_s=np.zeros(3),
        cov=cov,
        source=source,
        bridged_ms=bridged_ms,
        accuracy_ok=bool(ok),
    )


def T_of(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


@dataclass(frozen=True, slots=True)
class HoldOptions:
    """How fast a held pose is assumed to go stale (its covariance growth).

    A crude allowance, sigma growing linearly with the fix's age: the hold
    baseline knows nothing of the motion, so its covariance cannot either.
    """

    speed_m_s: float = 0.3
    turn_rad_s: float = 0.5


class HoldEstimator:
    """Hold the last laser fix; components by eq. (1) with the current readings."""

    def __init__(
        self, name: str, config: EstimatorConfig, options: HoldOptions | None = None
    ) -> None:
        self.name = name
        self.config = config
        self.options = options or HoldOptions()
        self.fix: LaserFix | None = None
        self.ref: MagneticObservation | None = None
        self.X = np.asarray(config.X_fixture_refrx, float)

    def observe(self, obs: Observation) -> list[PoseEstimate]:
        """Apply one observation; return the poses it produced (possibly none)."""
        cfg = self.config
        if isinstance(obs, LaserObservation):
            fix = laser_fix(cfg, obs)
            if fix is None:
                return []
            if self.fix is not None and fix.t_ns < self.fix.t_ns:
                return []  # older than the fix we hold
            self.fix = fix
            return [self._head(fix.t_ns)]
        if obs.address == cfg.reference_address:
            self.ref = obs
            if self.fix is None or obs.t_ns - self.fix.t_ns <= cfg.laser_fresh_ns:
                return []  # the laser itself publishes the head while it sees it
            return [self._head(obs.t_ns)]
        name = cfg.components.get(obs.address)
        if name is None or self.fix is None or self.ref is None:
            return []
        return [self._component(name, obs)]

    # ------------------------------------------------------------ outputs

    def _growth(self, t_ns: int) -> tuple[float, float]:
        """(rot var, pos var) per axis added for the fix's age at `t_ns`."""
        assert self.fix is not None
        age_s = max(t_ns - self.fix.t_ns, 0) * 1e-9
        o = self.options
        return (o.turn_rad_s * age_s) ** 2, (o.speed_m_s * age_s) ** 2

    def _head(self, t_ns: int) -> PoseEstimate:
        assert self.fix is not None
        g_rot, g_pos = self._growth(t_ns)
        cov = self.fix.cov + np.diag([g_rot] * 3 + [g_pos] * 3)
        age = t_ns - self.fix.t_ns
        return make_pose(
            self.name, self.config, self.config.head_name, t_ns, self.fix.T_world_fixture, cov, age
        )

    def _component(self, name: str, obs: MagneticObservation) -> PoseEstimate:
        assert self.fix is not None and self.ref is not None
        ref = self.ref
        T_tx_ref = T_of(ref.R_tx_rx, ref.p_tx_rx_m)
        T_tx_rx = T_of(obs.R_tx_rx, obs.p_tx_rx_m)
        T_wf = self.fix.T_world_fixture
        # eq. (1) with T_world_beacon folded into the fix (the PTs came in world coordinates)
        T_w_rx = T_wf @ self.X @ np.linalg.inv(T_tx_ref) @ T_tx_rx
        cov = component_cov(
            self.config, self.fix.cov, T_wf, T_w_rx, ref.p_tx_rx_m, obs.p_tx_rx_m, 1, 1
        )
        g_rot, g_pos = self._growth(obs.t_ns)
        lever = float(np.linalg.norm(T_w_rx[:3, 3] - T_wf[:3, 3]))
        cov = cov + np.diag([g_rot] * 3 + [g_pos + g_rot * lever**2] * 3)
        return make_pose(
            self.name, self.config, name, obs.t_ns, T_w_rx, cov, obs.t_ns - self.fix.t_ns
        )


def component_cov(
    config: EstimatorConfig,
    cov_fixture: np.ndarray,
    T_world_fixture: np.ndarray,
    T_world_rx: np.ndarray,
    p_tx_refrx_m: np.ndarray,
    p_tx_rx_m: np.ndarray,
    n_ref: int,
    n_rx: int,
) -> np.ndarray:
    """First-order, isotropic covariance of eq. (1)'s output for a component.

    The fixture's uncertainty (its rotation levered out to the component),
    the reference reading's (its rotation levered over the reference to
    component distance) and the component reading's, each magnetic reading
    an average of `n` readings; the range-dependent sigmas of the configured
    magnetic noise model. Cross terms are dropped: a baseline's honesty, not
    the main estimator's.
    """
    sp_ref, sr_ref = config.magnetic.sigmas(np.asarray(p_tx_refrx_m))
    sp_rx, sr_rx = config.magnetic.sigmas(np.asarray(p_tx_rx_m))
    rot_fix = np.trace(cov_fixture[:3, :3]) / 3.0
    pos_fix = np.trace(cov_fixture[3:, 3:]) / 3.0
    lever_fix = float(np.linalg.norm(T_world_rx[:3, 3] - T_world_fixture[:3, 3]))
    lever_ref = float(np.linalg.norm(np.asarray(p_tx_rx_m) - np.asarray(p_tx_refrx_m)))
    rot = rot_fix + sr_ref**2 / n_ref + sr_rx**2 / n_rx
    pos = (
        pos_fix
        + rot_fix * lever_fix**2
        + (sp_ref**2 + sr_ref**2 * lever_ref**2) / n_ref
        + sp_rx**2 / n_rx
    )
    return np.diag([rot] * 3 + [pos] * 3)
