"""One tracked object's estimator: observations in, component poses out.

SCAAT style (Welch & Bishop 1997): every observation is applied at its own
measurement instant, predict then update, never averaged with its
neighbours. A laser cycle usually arrives after magnetic readings measured
later than its epoch (it spends ~12 ms on the wire); a short history of
filter snapshots lets it be applied at its own time and the later readings
re-applied after it, so nothing is applied at the wrong time and nothing
waits for the slowest stream.

Poses come out as observations are applied: the head (the fixture) at each
reference reading and each laser cycle newer than the last head pose, every
other component at each of its own readings. Each carries where it came
from: `laser` while the laser constrains the object, `bridged` during an
outage (with its length), `magnetic-only` once an outage has lasted longer
than `max_bridge_s`, and the accuracy flag: whether the predicted error is
inside the component's configured limit.

Pure and deterministic: no clock reads, no I/O, no threads.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from hybridd.fusion import kernels
from hybridd.fusion.component_filter import ComponentFilter
from hybridd.fusion.distortion import (
    DistortionZone,
    bias_cov,
    component_bias_var,
    head_bias_var,
)
from hybridd.fusion.noise import MagneticNoiseModel
from hybridd.fusion.object_filter import FIX, ObjectFilter, ProcessNoise
from hybridd.fusion.observations import (
    LaserObservation,
    MagneticObservation,
    Observation,
    PoseEstimate,
    Source,
)
from hybridd.geometry.fixture import FixtureGeometry, TooFewTranspondersError

_DIAG3 = np.arange(3)
_ROT6 = np.diag([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])
_POS6 = np.diag([0.0, 0.0, 0.0, 1.0, 1.0, 1.0])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


HEAD = "head"
Placement = Literal["awaiting-laser", "awaiting-transmitter", "placed"]
DISAGREEMENT_WINDOW_NS = 5_000_000


@dataclass(frozen=True, slots=True)
class AccuracyLimit:
    """The uncertainty a component's user can accept (predicted RMS error)."""

    pos_m: float = 0.010
    rot_rad: float = math.radians(2.0)

    def admits(self, cov: np.ndarray) -> bool:
        """Is a pose with this covariance (`COV_LAYOUT`) within the limit: predicted RMS
        position and rotation errors both inside it?"""
        d = cov.diagonal().tolist()
        return d[3] + d[4] + d[5] <= self.pos_m**2 and d[0] + d[1] + d[2] <= self.rot_rad**2


_DEFAULT_LIMIT = AccuracyLimit()


@dataclass(frozen=True, slots=True)
class EstimatorConfig:
    """Everything one object's estimator needs to know (mirrors the config file)."""

    X_fixture_refrx: np.ndarray
    fixture: FixtureGeometry
    reference_address: int = 1
    components: dict[int, str] = field(default_factory=lambda: {2: "left_hand", 3: "right_hand"})
    head_name: str = HEAD
    laser_sigma_m: float = 0.0002
    magnetic: MagneticNoiseModel = field(default_factory=MagneticNoiseModel)
    process: ProcessNoise = field(default_factory=ProcessNoise)
    limits: dict[str, AccuracyLimit] = field(default_factory=dict)
    laser_fresh_ns: int = 50_000_000  # the laser counts as seeing the object this long
    max_bridge_s: float = 30.0
    history_ns: int = 250_000_000
    reacquire_after_ns: int = 150_000_000  # an absence this long ends with a trusted fix
    # while the laser sees the fixture fully, head poses come from the laser alone (a
    # reference reading, 2 mm of noise at the head's range, only blurs them)
    head_from_laser: bool = True
    # the gait prior (`_gait`): while the worker walks, the transmitter keeps its orientation
    # relative to the walking direction within its sway; learnt with the fixture in full
    # sight, applied while the laser sees only part of it
    gait_prior: bool = True
    gait_min_speed_m_s: float = 0.5  # walking above this (the smoothed transmitter speed)
    gait_tau_s: float = 3.0  # the mean offset's and the sway variance's averaging time
    gait_v_tau_s: float = 0.5  # the walking direction: the transmitter velocity smoothed
    gait_corr_s: float = 0.1  # the sway's correlation time (the prior's noise is inflated
    # by it over the reading interval: one reading's worth of information per correlation time)
    # where a site survey found the field bent (`fusion.distortion`): components' published
    # covariances grow there by what the bias may add
    distortion_zones: tuple[DistortionZone, ...] = ()
    head_process: ProcessNoise = field(
        default_factory=lambda: ProcessNoise(
            fixture_accel=0.003, fixture_angacc=0.01, fixture_jerk=30.0, fixture_angjerk=80.0
        )
    )


@dataclass(slots=True)
class _Entry:
    t_ns: int
    obs: Observation
    snap: tuple


@dataclass(slots=True)
class EstimatorStats:
    laser_cycles: int = 0
    laser_pts_rejected: int = 0
    reacquisitions: int = 0
    tx_reanchored: int = 0  # the transmitter found lost with the laser in sight, placed anew
    fixture_reanchored: int = 0  # the fixture found far off at a reacquisition, placed anew
    refrx_readings: int = 0
    refrx_downweighted: int = 0
    # reference readings set aside while the transmitter waits for its first rigid fix
    # (three or more PTs in sight): meanwhile the object's components are not published
    refrx_awaiting_fix: int = 0
    component_readings: int = 0
    component_downweighted: int = 0
    replayed: int = 0
    too_late: int = 0
    distortion_level: float = 0.0  # EWMA of the reference reading's gate excess
    # per laser, mm: how far its full fixes sit, on average, from where the object was
    # predicted from another laser's fix just before (where two beacon pairs overlap): a
    # survey or latency that disagrees shows here (`hybridd calibrate-beacons` fits both)
    laser_disagreement_mm: dict[str, float] = field(default_factory=dict)


class ObjectEstimator:
    """Fixture + transmitter filter, component filters, history, outputs."""

    def __init__(self, name: str, config: EstimatorConfig) -> None:
        self.name = name
        self.config = config
        self.filter = ObjectFilter(config.X_fixture_refrx, config.process)
        # the same fixture model fed by the laser alone: the head between laser epochs
        self.laser_only = ObjectFilter(config.X_fixture_refrx, config.head_process)
        self.components = {a: ComponentFilter() for a in config.components}
        self.history: deque[_Entry] = deque()
        self.last_laser_ns: int | None = None
        self.last_full_fix_ns: int | None = None  # the last rigid fix from three or more PTs
        self.last_full_fix_laser = ""  # ... and the laser that made it
        # where the head was when the laser last saw it: the transmitter carries the field's
        # bend there through an outage (`fusion.distortion`)
        self.head_at_laser_m: tuple[float, float, float] | None = None
        self.last_head_ns = -1
        self.stats = EstimatorStats()
        # the gait prior's state (in the history's snapshots beside the filter's: a late
        # laser cycle replays the readings after it from the state they had then)
        # the mean R_heading^T R_tx (9, row-major) and the sway variance per heading-frame
        # axis (3, rad^2), one array so that a snapshot is one copy; learnt once
        # `_gait_learnt`
        self._gait_prior = np.zeros(12)
        self._gait_learnt = False
        self._gait_v: tuple[float, float] | None = None  # smoothed transmitter velocity, xy
        self._gait_t: int | None = None
        self._gait_dt = 0.015  # the reference readings' interval, s (tracked)
        self._pt_index = {pid: i for i, pid in enumerate(config.fixture.ids)}
        pts = config.fixture.pts_fixture_m
        self._pt_dist = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=2)
        # per set of seen PT ids: (rows of the observation that are this fixture's PTs, their
        # fixture indices, their fixture coordinates); a handful of sets recur
        self._pt_sets: dict[tuple[int, ...], tuple[list[int] | None, np.ndarray, np.ndarray]] = {}
        # per laser, the mean offset of its fixes from the state another's fix left
        # (`_disagreement`)
        self._disagreement_m: dict[str, np.ndarray] = {}
        # per component: its accuracy limit as (pos m^2, rot rad^2) variance sums
        self._limit_var = self._limit_vars()

    def _limit_vars(self) -> dict[str, tuple[float, float]]:
        c = self.config
        return {
            n: (lim.pos_m**2, lim.rot_rad**2)
            for n in (c.head_name, *c.components.values())
            for lim in (c.limits.get(n, _DEFAULT_LIMIT),)
        }

    def retune(self, limits: dict[str, AccuracyLimit], zones: tuple[DistortionZone, ...]) -> None:
        """New accuracy limits and distortion zones (a reloaded configuration), for the
        observations from now on; the object's track carries on."""
        self.config = replace(self.config, limits=dict(limits), distortion_zones=tuple(zones))
        self._limit_var = self._limit_vars()

    @property
    def _gait_M(self) -> np.ndarray | None:
        """The gait prior's mean R_heading^T R_tx (a view), None before it is learnt."""
        return self._gait_prior[:9].reshape(3, 3) if self._gait_learnt else None

    @property
    def _gait_var(self) -> np.ndarray:
        """The gait prior's sway variance per heading-frame axis, rad^2 (a view)."""
        return self._gait_prior[9:12]

    # ------------------------------------------------------------ public

    def observe(self, obs: Observation) -> list[PoseEstimate]:
        """Apply one observation; return the poses it produced (possibly none)."""
        if isinstance(obs, MagneticObservation) and obs.address != self.config.reference_address:
            return self._component(obs)
        if self.filter.initialised and obs.t_ns < self.filter.t_ns:
            return self._late(obs)
        out = self._apply(obs, publish=True, count=True)
        self._remember(obs)
        return out

    def predicted_head(self, t_ns: int) -> PoseEstimate | None:
        """The head's pose at `t_ns` from the observations applied so far, as the next laser
        cycle or reference reading at `t_ns` would publish it before applying itself;
        nothing changes. None before the filter has a pose, or for an instant before its
        own. The offline smoother's backward pass fuses these, so that the observation at
        a head pose's instant counts once."""
        f = self.filter
        if not f.initialised or t_ns < f.t_ns:
            return None
        frozen = f.freeze_motion
        f.freeze_motion = self.source_at(t_ns)[0] != "laser"  # as `_apply` will set it
        try:
            return self._head_pose(t_ns)
        finally:
            f.freeze_motion = frozen  # a component reading next reads it as it was

    def source_at(self, t_ns: int) -> tuple[Source, float]:
        """Where a pose at `t_ns` comes from, and for how long the laser has been out (ms)."""
        if self.last_laser_ns is None:
            return "magnetic-only", math.inf
        age_ns = t_ns - self.last_laser_ns
        if age_ns <= self.config.laser_fresh_ns:
            return "laser", 0.0
        if age_ns > self.config.max_bridge_s * 1e9:
            return "magnetic-only", age_ns / 1e6
        return "bridged", age_ns / 1e6

    @property
    def placement(self) -> Placement:
        """How far the object is placed: `awaiting-laser` (no fixture yet: nothing is
        published), `awaiting-transmitter` (the head is; its components wait for the
        transmitter, placed at the first reference reading with three or more PTs in
        sight: `stats.refrx_awaiting_fix` counts the readings that came without), `placed`
        (both bodies)."""
        if self.filter.fixture is None:
            return "awaiting-laser"
        return "awaiting-transmitter" if self.filter.tx is None else "placed"

    def _fully_seen(self, t_ns: int) -> bool:
        """Has a rigid fix of three or more PTs come within `laser_fresh_ns` before `t_ns`?"""
        last = self.last_full_fix_ns
        return last is not None and t_ns - last <= self.config.laser_fresh_ns

    # ------------------------------------------------------------ object filter

    def _apply(self, obs: Observation, publish: bool, count: bool) -> list[PoseEstimate]:
        """`publish`: return the poses it gives; `count`: its first application (counted in
        the stats), not a replay of the history."""
        self.filter.freeze_motion = self.source_at(obs.t_ns)[0] != "laser"
        if isinstance(obs, LaserObservation):
            return self._laser(obs, publish, count)
        return self._reference(obs, publish, count)

    def _remember(self, obs: Observation) -> None:
        """Keep the state after `obs`, for a later-arriving, earlier observation to go before."""
        self.history.append(_Entry(obs.t_ns, obs, self._snapshot()))
        horizon = self.filter.t_ns - self.config.history_ns
        while self.history and self.history[0].t_ns < horizon:
            self.history.popleft()

    def _snapshot(self) -> tuple:
        """The object filter's state, the gait prior's and the laser's last sightings (which
        decide, for a replayed observation, whether it falls in an outage), as after the
        last observation."""
        gait = (self._gait_prior.copy(), self._gait_learnt, self._gait_v, self._gait_t)
        seen = (
            self.last_laser_ns,
            self.last_full_fix_ns,
            self.last_full_fix_laser,
            self.head_at_laser_m,
        )
        return self.filter.snapshot(), (*gait, self._gait_dt), seen

    def _restore(self, snap: tuple) -> None:
        filt, (prior, learnt, v, t, dt), seen = snap
        (
            self.last_laser_ns,
            self.last_full_fix_ns,
            self.last_full_fix_laser,
            self.head_at_laser_m,
        ) = seen
        self.filter.restore(filt)
        self._gait_prior[:] = prior
        self._gait_learnt, self._gait_v, self._gait_t, self._gait_dt = learnt, v, t, dt

    def _late(self, obs: Observation) -> list[PoseEstimate]:
        """An observation older than the filter: rewind, apply it, replay what came after."""
        entries = list(self.history)
        k = next((i for i, e in enumerate(entries) if e.t_ns > obs.t_ns), None)
        if k is None or k == 0:
            if k == 0:
                self.stats.too_late += 1
                return []
            k = len(entries)
        self._restore(entries[k - 1].snap)
        self._apply(obs, publish=False, count=True)  # new, though not published by itself
        rebuilt = [*entries[:k], _Entry(obs.t_ns, obs, self._snapshot())]
        for e in entries[k:]:
            self._apply(e.obs, publish=False, count=False)
            rebuilt.append(_Entry(e.t_ns, e.obs, self._snapshot()))
            self.stats.replayed += 1
        self.history = deque(rebuilt)
        out = []
        if isinstance(obs, LaserObservation) and self.filter.t_ns > self.last_head_ns:
            # the head as now corrected, at the newest instant the filter has reached
            out.append(self._head_estimate(self.filter.t_ns))
        return out

    def _laser(self, obs: LaserObservation, publish: bool, count: bool) -> list[PoseEstimate]:
        cfg = self.config
        self.stats.laser_cycles += count
        rows, idx, s = self._pt_set(obs.pt_ids)
        if not len(idx):
            return []
        pts = np.asarray(obs.pts_world_m, float)
        if rows is not None:
            pts = pts[rows]
        f = self.filter
        rigid = len(idx) >= 3 and self._rigid(idx, pts)
        if f.fixture is None:
            fix = self._register(s, pts) if rigid else None
            if fix is None:
                return []
            f.init_fixture(obs.t_ns, *fix)
            self.last_laser_ns = obs.t_ns
            self.head_at_laser_m = tuple(f.fixture.p.tolist())
            return [self._head_estimate(obs.t_ns)] if publish else []
        f.predict(obs.t_ns)
        # back from an outage: the drift the laser now measures into P (`absorb_drift`),
        # undone if the gate turns every PT away
        before_absorbed = f.P.copy() if f.in_outage else None
        f.absorb_drift()
        if rigid:
            # three or more PTs that fit the fixture rigidly: always accepted, never gated,
            # so an overconfident filter cannot lock the laser out after an outage
            absent = (
                self.last_laser_ns is None or obs.t_ns - self.last_laser_ns > cfg.reacquire_after_ns
            )
            self.stats.reacquisitions += count and absent
            if count:
                self._disagreement(obs, s, pts)
            fix = self._register(s, pts) if absent else None
            if fix is not None and f.fixture_lost(fix[0]):
                # back from an absence turned far from where the state has the fixture: a
                # linearised update would take many cycles to turn it round; placed anew, its
                # velocity unknown (the transmitter then re-anchors if lost too, `tx_lost`)
                f.init_fixture(obs.t_ns, *fix)
                self.stats.fixture_reanchored += count
            else:
                f.laser_points(s, pts, cfg.laser_sigma_m, gate=False)
            self.last_full_fix_ns = obs.t_ns
            self.last_full_fix_laser = obs.laser
            self._laser_only(obs.t_ns, s, pts)
            n_accepted = len(idx)
        elif len(idx) >= 3:
            return []  # three PTs that do not fit the fixture: a reflection or a moved PT
        else:
            n_accepted = int(f.laser_points(s, pts, cfg.laser_sigma_m, gate=True).sum())
            self.stats.laser_pts_rejected += (len(idx) - n_accepted) * count
            if not n_accepted and before_absorbed is not None:
                f.P[:] = before_absorbed  # still in the outage: its drift stays apart
        if n_accepted:
            self.last_laser_ns = obs.t_ns
            self.head_at_laser_m = tuple(f.fixture.p.tolist())
            f.end_outage()
        if publish and obs.t_ns > self.last_head_ns and f.fixture is not None:
            return [self._head_estimate(obs.t_ns)]
        return []

    def _disagreement(self, obs: LaserObservation, s: np.ndarray, pts: np.ndarray) -> None:
        """A full fix from one laser right after another's: how far its PTs are from where
        the state, the other's fix carried forward, puts them (`laser_disagreement_mm`).

        Only within `DISAGREEMENT_WINDOW_NS` of the other's fix: a disagreeing fix jerks the
        state, and over a whole cycle the jerk's extrapolation (metres per second in the
        velocity) would swamp the offset itself. Two controllers' epochs slip past each other
        (their crystals differ by tens of ppm), so each pair of them gets its turn."""
        t_other = self.last_full_fix_ns
        if (
            not obs.laser
            or t_other is None
            or self.last_full_fix_laser == obs.laser
            or obs.t_ns - t_other > DISAGREEMENT_WINDOW_NS
        ):
            return
        fixture = self.filter.fixture
        assert fixture is not None
        offset = (pts - (s @ fixture.R.T + fixture.p)).mean(axis=0)
        mean = self._disagreement_m.setdefault(obs.laser, offset)
        mean += 0.05 * (offset - mean)  # over about 20 such fixes (half a second in overlap)
        self.stats.laser_disagreement_mm[obs.laser] = round(1e3 * float(np.linalg.norm(mean)), 2)

    def _laser_only(self, t_ns: int, s: np.ndarray, pts: np.ndarray) -> None:
        """Feed a rigid fix to the laser-only fixture filter (restarted after a gap)."""
        lo = self.laser_only
        f = self.filter
        if lo.fixture is None or t_ns - lo.t_ns > self.config.laser_fresh_ns:
            # (re)start from the main filter, which has just taken this fix: it knows the
            # head's velocity through the gap, a fresh start would not
            assert f.fixture is not None
            lo.fixture = f.fixture.copy()
            lo.f_acc, lo.f_alpha = f.f_acc.copy(), f.f_alpha.copy()
            lo.P[FIX, FIX] = f.P[FIX, FIX]
            lo.t_ns = f.t_ns
            return
        if t_ns <= lo.t_ns:
            return  # a cycle it has already had (the main filter replaying its history)
        lo.predict(t_ns)
        lo.laser_points(s, pts, self.config.laser_sigma_m, gate=False)

    def _pt_set(self, pt_ids: tuple[int, ...]) -> tuple[list[int] | None, np.ndarray, np.ndarray]:
        """(observation rows to keep or None for all, fixture indices, fixture coordinates)."""
        hit = self._pt_sets.get(pt_ids)
        if hit is None:
            keep = [k for k, i in enumerate(pt_ids) if i in self._pt_index]
            idx = np.array([self._pt_index[pt_ids[k]] for k in keep], dtype=np.int64)
            s = self.config.fixture.pts_fixture_m[idx]
            hit = (None if len(keep) == len(pt_ids) else keep, idx, s)
            self._pt_sets[pt_ids] = hit
        return hit

    def _rigid(self, idx: np.ndarray, pts_world: np.ndarray) -> bool:
        """Do the seen PTs keep the fixture's distances (no reflection, no moved PT)?"""
        misfit = kernels.rigid_misfit(pts_world, idx, self._pt_dist)
        # a distance between two PTs with per-axis noise sigma has sigma*sqrt(2) of noise
        return bool(misfit <= 6.0 * math.sqrt(2) * self.config.laser_sigma_m)

    def _register(self, s: np.ndarray, pts_world: np.ndarray) -> tuple | None:
        """(R, p, cov6 in world/left form) of a rigid fix, or None if not consistent."""
        if len(s) < 3:
            return None
        geo = FixtureGeometry(s, tuple(range(len(s))))
        try:
            fix = geo.register(pts_world, sigma_m=self.config.laser_sigma_m)
        except TooFewTranspondersError:
            return None
        if not fix.consistent:
            return None
        return fix.T_beacon_fixture[:3, :3], fix.T_beacon_fixture[:3, 3], fix.cov_beacon()

    def _reference(
        self, obs: MagneticObservation, publish: bool, count: bool
    ) -> list[PoseEstimate]:
        f = self.filter
        if f.fixture is None:
            return []
        sig_p, sig_r = self.config.magnetic.sigmas(obs.p_tx_rx_m)
        if f.tx is None:
            # placed only with a fresh rigid fix (three or more PTs in sight): a tracker
            # whose first readings come in an outage would anchor it to the fixture
            # extrapolated from its last fix (after a bend, metres and half a turn off), in a
            # partial occlusion to a fixture turned unseen about its visible PT (started in
            # one: 24 deg, the hands 0.36 m off); its object waits for a rigid fix instead
            if not self._fully_seen(obs.t_ns):
                self.stats.refrx_awaiting_fix += count
                return []
            f.predict(obs.t_ns)
            f.init_transmitter(obs.R_tx_rx, obs.p_tx_rx_m, sig_p, sig_r)
            return [self._head_estimate(obs.t_ns)] if publish else []
        f.predict(obs.t_ns)
        if self.config.gait_prior:
            self._gait(obs.t_ns)
        gate = f.refrx(obs.R_tx_rx, obs.p_tx_rx_m, sig_p, sig_r, robust=True)
        if gate.inflation > 1.0 or f.tx_lost_readings:
            # only a reading the gate down-weighted can say the transmitter is lost
            # and with a rigid fix in sight: in a partial occlusion the fixture itself can
            # have turned unseen, and a transmitter placed anew on it would be as far off
            suspect = gate.inflation > 1.0 and self._fully_seen(obs.t_ns)
            if f.tx_lost(obs.R_tx_rx, obs.p_tx_rx_m, suspect):
                f.init_transmitter(obs.R_tx_rx, obs.p_tx_rx_m, sig_p, sig_r)  # re-anchored
                self.stats.tx_reanchored += count
                return [self._head_estimate(obs.t_ns)] if publish else []
        if count:
            st = self.stats
            st.refrx_readings += 1
            st.refrx_downweighted += gate.inflation > 1.0
            source, _ = self.source_at(obs.t_ns)
            if source == "laser":  # disagreement with the laser: the field is bent here
                st.distortion_level = 0.98 * st.distortion_level + 0.02 * (gate.inflation - 1.0)
        if publish and obs.t_ns > self.last_head_ns:
            return [self._head_estimate(obs.t_ns)]
        return []

    def _gait(self, t_ns: int) -> None:
        """The transmitter's orientation relative to its walking direction, learnt and applied.

        With one or two PTs in sight the fixture and the transmitter can turn
        together about the visible PT (two: about the PT-PT axis) unseen: the
        laser sees a point that does not move and the reference receiver only
        ties the two bodies to each other; the transmitter's own motion model
        lets that common rotation wander by degrees within a second (it
        sways as it walks). What does not wander is its orientation relative
        to the heading of its walk: a worker's lower back faces the way they
        walk and stays upright, within a sway of a few degrees. While the laser
        sees the whole fixture, the mean `R_heading^T R_tx` and the sway's
        variance about it are averaged; while it sees part of it, each reference
        reading first applies `R_tx ~ R_heading M` as a measurement of the
        transmitter's rotation, its noise the sway's variance inflated to one
        independent sample per correlation time. Not while standing (no
        heading), never in an outage (the transmitter's bounded-drift model).
        """
        cfg = self.config
        f = self.filter
        assert f.tx is not None
        if f.freeze_motion:  # an outage: start afresh once the laser is back
            self._gait_t = None
            self._gait_v = None
            return
        dt = 0.0 if self._gait_t is None else (t_ns - self._gait_t) * 1e-9
        self._gait_t = t_ns
        if 0 < dt < 0.1:  # the reading interval, for the prior's noise
            self._gait_dt += 0.05 * (dt - self._gait_dt)
        tvx, tvy = float(f.x[36]), float(f.x[37])  # the transmitter's velocity, world xy
        if self._gait_v is None:
            vx, vy = tvx, tvy
        else:
            k = min(1.0, dt / cfg.gait_v_tau_s)
            vx, vy = self._gait_v
            vx, vy = vx + k * (tvx - vx), vy + k * (tvy - vy)
        self._gait_v = (vx, vy)
        if (speed := math.hypot(vx, vy)) < cfg.gait_min_speed_m_s:
            return
        c, s = vx / speed, vy / speed
        g = self._gait_prior
        if self._fully_seen(t_ns):
            if not self._gait_learnt:
                g[:9] = (kernels.heading(c, s).T @ f.tx.R).ravel()
                g[9:12] = np.radians(5.0) ** 2
                self._gait_learnt = True
                return
            kernels.gait_learn(g, f.x, c, s, min(1.0, dt / cfg.gait_tau_s))
            return
        if not self._gait_learnt or self.source_at(t_ns)[0] != "laser":
            return
        inflation = max(1.0, cfg.gait_corr_s / max(self._gait_dt, 1e-3))
        kernels.gait_apply(f.P, f.x, g, c, s, inflation)
        f.version += 1

    # ------------------------------------------------------------ components

    def _component(self, obs: MagneticObservation) -> list[PoseEstimate]:
        comp = self.components.get(obs.address)
        if comp is None:
            return []
        self.stats.component_readings += 1
        sig_p, sig_r = self.config.magnetic.sigmas(obs.p_tx_rx_m)
        f = self.filter
        name = self.config.components[obs.address]
        if comp.body is None or not f.initialised:
            if not comp.update(obs.t_ns, obs.R_tx_rx, obs.p_tx_rx_m, sig_p, sig_r):
                self.stats.component_downweighted += 1
            if not f.initialised or comp.body is None:
                return []
            return [self._component_estimate(name, comp, obs.t_ns)]
        # the usual reading: the update and the world pose in one compiled step
        qa, qw = self._tx_psds()
        ok, R, p, v, w, cov = comp.update_in_world(
            obs.t_ns, obs.R_tx_rx, obs.p_tx_rx_m, sig_p, sig_r, f.P, f.x,
            (obs.t_ns - f.t_ns) * 1e-9, qa, qw,
        )  # fmt: skip
        if not ok:
            self.stats.component_downweighted += 1
        return [self._estimate(name, obs.t_ns, R, p, v, w, cov, fresh=True)]

    def _tx_psds(self) -> tuple[float, float]:
        """The transmitter's (acceleration, angular acceleration) PSDs at its motion class now
        (none in an outage, where its bounded drift stands for its motion)."""
        if self.filter.freeze_motion:
            return 0.0, 0.0
        n, m = self.filter.noise, self.filter.tx_moving
        return (
            n.tx_accel_still + m * (n.tx_accel_moving - n.tx_accel_still),
            n.tx_angacc_still + m * (n.tx_angacc_moving - n.tx_angacc_still),
        )

    def _component_estimate(self, name: str, comp: ComponentFilter, t_ns: int) -> PoseEstimate:
        """The component's world pose: the transmitter at `t_ns` composed with its body."""
        f = self.filter
        assert f.initialised and comp.body is not None
        qa, qw = self._tx_psds()
        R, p, v, w, cov = kernels.component_world_c(
            f.P, f.x, (t_ns - f.t_ns) * 1e-9, qa, qw,
            comp.c, comp.Pc, (t_ns - comp.t_ns) * 1e-9, comp.accel_psd, comp.angacc_psd,
        )  # fmt: skip
        return self._estimate(name, t_ns, R, p, v, w, cov, fresh=True)

    # ------------------------------------------------------------ outputs

    def _head_estimate(self, t_ns: int) -> PoseEstimate:
        self.last_head_ns = max(self.last_head_ns, t_ns)
        return self._head_pose(t_ns)

    def _head_pose(self, t_ns: int) -> PoseEstimate:
        """The head at `t_ns`: from the laser alone while it sees the fixture fully."""
        f = self.filter
        lo = self.laser_only
        full = self._fully_seen(t_ns)
        src = lo if (self.config.head_from_laser and full and lo.fixture is not None) else f
        body, cov = src.fixture_at(t_ns)
        return self._estimate(
            self.config.head_name, t_ns, body.R, body.p, body.v, body.w, cov, fresh=True
        )

    def _zone_var(self, name: str, p: np.ndarray, source: Source) -> tuple[float, float]:
        """What the surveyed zones may add to a pose of `name` at `p` (`fusion.distortion`).

        The transmitter took in the bend where the head was at the laser's last fix:
        where it is now with the laser in sight, where the laser left it in an outage.
        The head itself only out of the laser's sight, by how far the bend changed since.
        """
        zones = self.config.distortion_zones
        f = self.filter
        assert f.fixture is not None
        fix_m = self.head_at_laser_m
        at = p.tolist()
        if source == "laser" or fix_m is None:
            if name == self.config.head_name:
                return 0.0, 0.0
            return component_bias_var(zones, at, f.fixture.p.tolist())
        if name != self.config.head_name:
            return component_bias_var(zones, at, fix_m)
        tx_m = (f.tx.p if f.tx is not None else f.fixture.p).tolist()
        return head_bias_var(zones, at, fix_m, math.dist(at, tx_m))

    def _estimate(
        self,
        name: str,
        t_ns: int,
        R: np.ndarray,
        p: np.ndarray,
        v: np.ndarray,
        w: np.ndarray,
        cov: np.ndarray,
        fresh: bool = False,
    ) -> PoseEstimate:
        """The published pose; `fresh`: R, p, v, w are new arrays (no copy needed)."""
        source, bridged_ms = self.source_at(t_ns)
        if source != "laser":
            drift = self.filter.drift_cov(p)
            if drift is not None:
                cov = cov + drift
        if self.config.distortion_zones and self.filter.fixture is not None:
            bias_p, bias_r = self._zone_var(name, p, source)
            if bias_p or bias_r:
                cov = cov + bias_cov(bias_p, bias_r)
        pos_var, rot_var = self._limit_var[name]  # `AccuracyLimit.admits`, squared once
        d = cov.diagonal().tolist()
        ok = d[3] + d[4] + d[5] <= pos_var and d[0] + d[1] + d[2] <= rot_var
        if not fresh:
            R, p, v, w = R.copy(), p.copy(), v.copy(), w.copy()
        # positional: PoseEstimate's field order (keywords cost a third more, per pose)
        return PoseEstimate(self.name, name, t_ns, R, p, v, w, cov, source, bridged_ms, ok)
