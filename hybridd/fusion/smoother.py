"""Offline smoothing of a recorded session: every pose estimated from the whole session.

The live estimator can only use what has already arrived. In a laser outage
its error grows until the laser is back, and a head pose between two laser
cycles is extrapolated from the older one. A recording also holds the
future. `SessionSmoother` runs the object's estimator over the session's
observations in measurement order, then once more backward in time, and
fuses the two estimates of every pose: the two-filter smoother (Fraser and
Potter 1969). The forward pass runs once over the session; the backward one
a segment at a time (`SEGMENT_S`, ending at a laser fix, starting `PAD_S`
past it), so that a recording of any length fits in memory and its poses
come out as it is read (`fused_segment`). In an outage the backward pass
starts from the fix that ended it, so the error no longer grows until the
laser is back (by how much it gains where, bench/accuracy.py and the README
say); with the laser in sight every head pose lies between two cycles.
This is what `hybridd replay --smooth` writes, for uses that can wait for
the recording to end: 3-D reconstruction from camera images, motion
analysis, ground truth for other sensors.

The backward pass is the very estimator, fed the observations mirrored in
time (`t -> t_first + t_last - t`, in reverse order). Its motion models
(constant velocity and Gauss-Markov accelerations, the transmitter coming to
rest in an outage, the gait prior's walking direction) read the same either
way; its velocities come out negated. Why not filterpy's
`KalmanFilter.rts_smoother`: it wants the linear state, transition matrices
and priors of every step, while this estimator is an error-state filter on
SO(3) with gating, Schmidt updates and a separate laser-only head filter; a
second run of the same code needs none of that, and keeps the same gating
and outlier rules.

The fusion is the information-weighted mean of the two estimates on the
pose manifold (rotation as a left, world-frame perturbation, as in
`observations.COV_LAYOUT`), each observation counted once where it
matters. A head pose fuses the forward pass's estimate, which has applied
the observation at its instant, with the backward pass's prediction to that
instant, which has not (`ObjectEstimator.predicted_head`): that
observation (a laser cycle, a 2 mm reference reading) is most of the head
pose's information, and counting it twice would make the fused covariance
overconfident (the head's NEES in its 95 % band 85 % of the time instead
of 92 %). A component's (a hand's) pose fuses the two passes' estimates
after its reading: both include that one reading, but its noise (0.4 mm at
a hand's range) is small beside the transmitter's error, which dominates
either pass's covariance, while the backward prediction of a hand over a
reading interval, 15 ms of free hand motion, would throw away what the
reading says of the hand relative to the transmitter (the hands' error
doubles). The two passes' hand errors are correlated (the same transmitter,
from the same readings): the mean is the information-weighted one, its
covariance their covariance intersection (`_intersection`). Velocities
are the plain mean of the two passes' (published poses carry no velocity
covariance). Where only one pass has a pose (the
first and last instants), that pose is kept as it is. A surveyed
distortion zone's bias (`fusion.distortion`) is the same bias on both
passes, not two independent errors: the passes run without the zones and
each smoothed component pose gets the zone's share once, after the fusion,
reckoned at the head's smoothed place (the head, which either pass bridges
from its own side's fix, gets none).

Pure and deterministic, like the estimator.
"""

from __future__ import annotations

import bisect
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from operator import attrgetter

import numpy as np
from scipy.spatial.transform import Rotation

from hybridd.fusion.distortion import bias_cov, component_bias_var
from hybridd.fusion.estimator import AccuracyLimit, EstimatorConfig, ObjectEstimator
from hybridd.fusion.observations import SOURCE_RANK, LaserObservation, Observation, PoseEstimate
from hybridd.fusion.tracker import LaserSpec, ObjectSpec, Tracker

SEGMENT_S = 60.0  # poses are smoothed a segment at a time: memory is bounded by it
PAD_S = 15.0  # the backward pass over a segment starts this far past its end
_FIRST_NS = -(2**63)  # before any instant
_LAST_NS = 2**63 - 1  # after any instant
SETTLE_S = 0.25  # observations this much older than the newest have all arrived (a laser
# cycle arrives some 15-35 ms after its epoch; the estimator itself keeps 250 ms of history)


class ObservationLog:
    """An estimator's stand-in for a `Tracker`: keeps the observations, gives no pose.

    The tracker's feeds still do the work of a live run (clock mapping,
    frames, which PTs belong to which object), so the smoother sees exactly
    the observations the live estimator saw."""

    def __init__(self, name: str, config: EstimatorConfig) -> None:
        self.name = name
        self.config = config
        self.observations: list[Observation] = []  # for the backward pass
        self.pending: list[Observation] = []  # not yet through the forward pass
        self.newest_ns: int | None = None
        self.fixes_ns: list[int] = []  # laser cycles with 3 PTs or more: a full fix
        # the segment being smoothed starts here: an observation older than that comes too
        # late to be smoothed (one older than the forward pass's progress only is applied
        # late, as the live estimator applies it)
        self.floor_ns = _FIRST_NS
        self.late = 0
        self.fresh = False  # observations came since the smoother last looked

    def observe(self, obs: Observation) -> list[PoseEstimate]:
        if obs.t_ns < self.floor_ns:
            self.late += 1
            return []
        self.fresh = True
        self.observations.append(obs)
        self.pending.append(obs)
        if self.newest_ns is None or obs.t_ns > self.newest_ns:
            self.newest_ns = obs.t_ns
        if isinstance(obs, LaserObservation) and len(obs.pt_ids) >= 3:
            bisect.insort(self.fixes_ns, obs.t_ns)  # several lasers: arrival is not time
        return []

    def within(self, lo_ns: int, hi_ns: int) -> list[Observation]:
        """The observations with `lo_ns <= t_ns < hi_ns`, in time-stamp order (ties in
        arrival order)."""
        obs = [o for o in self.observations if lo_ns <= o.t_ns < hi_ns]
        obs.sort(key=attrgetter("t_ns"))
        return obs

    def forget_before(self, t_ns: int) -> None:
        self.observations = [o for o in self.observations if o.t_ns >= t_ns]
        self.fixes_ns = [t for t in self.fixes_ns if t >= t_ns]


@dataclass(slots=True)
class _Object:
    """One object's progress through the session."""

    log: ObservationLog
    forward: ObjectEstimator  # the forward pass: one run over the whole session
    ahead: dict[tuple[int, str], PoseEstimate] = field(default_factory=dict)  # its poses
    fed_ns: int = _FIRST_NS  # the forward pass has had every observation before this
    start_ns: int | None = None  # the segment being collected starts here (None: idle)
    ready: list[PoseEstimate] = field(default_factory=list)  # smoothed, not given out


class SessionSmoother:
    """A recorded session's records in (as a `Tracker` takes them), its smoothed poses out:
    every object's, with its rigid mounts', in time-stamp order.

    The forward pass runs once over each object's whole session, as the live
    estimator did (but on observations in time order: it takes them `SETTLE_S`
    after the newest). The backward pass runs a segment of about `segment_s` at
    a time, from `pad_s` past the segment's end back to its start; a cut waits
    for the first full laser fix after the nominal end (up to a segment more),
    so that the backward pass starts near the laser. A segment's poses come out
    of `on_record` once every object still being recorded is past it, the rest
    from `finish()`; an object that has had no observation for a segment and
    its pad (its tracker unplugged, its laser gone) is finished where its
    observations end and holds no one back. Memory holds about a segment and
    its pad per object, whatever the session's length. An observation that
    arrives after the forward pass has passed it (more than `SETTLE_S` late) is
    applied late, as the live estimator applied it; one older than the segment
    being smoothed is counted in `late` and left out."""

    def __init__(
        self,
        lasers: Sequence[LaserSpec],
        objects: Sequence[ObjectSpec],
        segment_s: float = SEGMENT_S,
        pad_s: float = PAD_S,
    ) -> None:
        if not segment_s > 0 or not pad_s > SETTLE_S:
            raise ValueError(f"segments need segment_s > 0 and pad_s > {SETTLE_S} s")
        self._objects: list[_Object] = []  # in the objects' order

        def log_for(name: str, config: EstimatorConfig) -> ObservationLog:
            log = ObservationLog(name, config)
            self._objects.append(_Object(log, ObjectEstimator(name, without_zones(config))))
            return log

        self.tracker = Tracker(lasers, objects, estimator_factory=log_for)
        self.segment_ns = int(segment_s * 1e9)
        self.pad_ns = int(pad_s * 1e9)
        self.settle_ns = int(SETTLE_S * 1e9)
        self._released_ns = _FIRST_NS  # every pose before this instant has been given out

    @property
    def late(self) -> int:
        """Observations that came after their segment had been smoothed, left out."""
        return sum(st.log.late for st in self._objects)

    def on_record(self, port: str, record: object, maybe_lost: bool = False) -> list[PoseEstimate]:
        """Keeps `record`'s observations; the poses it completes, if any."""
        self.tracker.on_record(port, record, maybe_lost)
        newest = max((st.log.newest_ns for st in self._objects if st.log.newest_ns is not None),
                     default=None)  # fmt: skip
        if newest is None:
            return []
        idle_ns = newest - self.segment_ns - self.pad_ns
        for st in self._objects:
            if st.log.fresh:  # only the objects this record was about have anything new
                st.log.fresh = False
                self._forward(st, st.log.newest_ns)
                while (cut := self._cut(st)) is not None:
                    self._segment(st, cut)
            quiet_since = st.log.newest_ns
            if st.start_ns is not None and quiet_since is not None and quiet_since < idle_ns:
                self._finish(st)  # nothing from it for long: do not hold the others back
        return self._release(final=False)

    def reset_port(self, port: str) -> None:
        self.tracker.reset_port(port)

    def finish(self) -> list[PoseEstimate]:
        """The poses not given yet: every object's last segment."""
        for st in self._objects:
            self._finish(st)
        return self._release(final=True)

    def _forward(self, st: _Object, newest_ns: int | None) -> None:
        """Feed the forward pass every observation settled by `newest_ns` (None: all)."""
        log = st.log
        if not log.pending:
            return
        if st.start_ns is None:  # its first observations, or the first after a silence
            st.start_ns = log.floor_ns = min(o.t_ns for o in log.pending)
        until = _LAST_NS if newest_ns is None else newest_ns - self.settle_ns
        if until <= st.fed_ns:
            return
        due = sorted((o for o in log.pending if o.t_ns < until), key=attrgetter("t_ns"))
        log.pending = [o for o in log.pending if o.t_ns >= until]
        for o in due:  # one older than fed_ns (it came late) goes in late, as it did live
            st.ahead.update(((p.t_ns, p.component), p) for p in st.forward.observe(o))
        st.fed_ns = until

    def _cut(self, st: _Object) -> int | None:
        """Where `st`'s segment ends, if its observations reach far enough past it."""
        log = st.log
        if st.start_ns is None or log.newest_ns is None:
            return None
        nominal = st.start_ns + self.segment_ns
        settled = log.newest_ns - self.pad_ns  # the backward pass has its pad up to here
        if settled < nominal:
            return None
        k = bisect.bisect_left(log.fixes_ns, nominal)
        if k < len(log.fixes_ns) and log.fixes_ns[k] <= settled:
            return log.fixes_ns[k]
        return nominal if settled >= nominal + self.segment_ns else None  # no laser for long

    def _segment(self, st: _Object, end_ns: int | None) -> None:
        """Smooth `st`'s segment up to `end_ns` (None: all it has) into `st.ready`."""
        log = st.log
        assert st.start_ns is not None
        hi = _LAST_NS if end_ns is None else end_ns + self.pad_ns
        poses = fused_segment(log.name, log.config, st.ahead, log.within(st.start_ns, hi),
                              st.start_ns, end_ns)  # fmt: skip
        st.ready.extend(self.tracker.with_mounts(poses))
        if end_ns is None:
            st.ahead.clear()
            log.forget_before(_LAST_NS)
            st.start_ns = None
        else:
            st.ahead = {k: p for k, p in st.ahead.items() if k[0] >= end_ns}
            log.forget_before(end_ns)
            st.start_ns = log.floor_ns = end_ns

    def _finish(self, st: _Object) -> None:
        """`st`'s last segment: what is left of its observations (it may come back)."""
        if st.start_ns is None and not st.log.pending:
            return
        self._forward(st, None)
        if st.start_ns is not None:
            self._segment(st, None)
        st.fed_ns = st.log.floor_ns = (st.log.newest_ns or st.fed_ns) + 1

    def _release(self, final: bool) -> list[PoseEstimate]:
        """The poses every object is done with, in time-stamp order (objects in their
        configured order at equal stamps, a mount after its parent)."""
        if final:
            until = _LAST_NS
        else:
            # an object in a segment has given every pose before that segment's start
            active = [st.start_ns for st in self._objects if st.start_ns is not None]
            until = min(active) if active else max(self._released_ns, self._newest_ready())
            if until <= self._released_ns:
                return []
        self._released_ns = until
        out: list[PoseEstimate] = []
        for st in self._objects:
            k = bisect.bisect_left(st.ready, until, key=attrgetter("t_ns"))
            out.extend(st.ready[:k])
            del st.ready[:k]
        out.sort(key=attrgetter("t_ns"))  # stable
        return out

    def _newest_ready(self) -> int:
        return max((st.ready[-1].t_ns + 1 for st in self._objects if st.ready), default=_FIRST_NS)


def mirrored(observations: Sequence[Observation], mirror_ns: int) -> list[Observation]:
    """The observations backward in time: each at `mirror_ns - t_ns`, the last one first."""
    return [replace(o, t_ns=mirror_ns - o.t_ns) for o in reversed(observations)]


def unmirrored(p: PoseEstimate, mirror_ns: int) -> PoseEstimate:
    """A pose of the backward pass back in forward time: its instant, its velocities."""
    return replace(
        p, t_ns=mirror_ns - p.t_ns, v_world_m_s=-p.v_world_m_s, w_world_rad_s=-p.w_world_rad_s
    )


def fused_segment(
    name: str,
    config: EstimatorConfig,
    ahead: Mapping[tuple[int, str], PoseEstimate],
    observations: Sequence[Observation],
    lo_ns: int,
    hi_ns: int | None,
) -> list[PoseEstimate]:
    """Object `name`'s smoothed poses with `lo_ns <= t_ns < hi_ns` (None: no end), in
    time-stamp order: the forward pass's (`ahead`, by (t_ns, component)) fused with a backward pass
    over `observations` (in time-stamp order, from `lo_ns` to past `hi_ns`); where only
    one pass has a pose (the other had not yet seen the laser), that pose is kept."""
    hi = _LAST_NS if hi_ns is None else hi_ns
    head, ref = config.head_name, config.reference_address
    prior: dict[tuple[int, str], PoseEstimate] = {}  # the head's, from the backward pass
    behind: dict[tuple[int, str], PoseEstimate] = {}  # every pose of the backward pass
    mirror_ns = 0
    if observations:
        mirror_ns = observations[0].t_ns + observations[-1].t_ns
        backward = ObjectEstimator(name, without_zones(config))
        for o in mirrored(observations, mirror_ns):
            if isinstance(o, LaserObservation) or o.address == ref:
                # the head: the backward pass's prior, what the observations after this say
                p = backward.predicted_head(o.t_ns)
                if p is not None:
                    prior[(mirror_ns - o.t_ns, head)] = p
            for p in backward.observe(o):
                behind[(mirror_ns - p.t_ns, p.component)] = p
    keys = sorted(k for k in ahead.keys() | behind.keys() if lo_ns <= k[0] < hi)
    pairs: list[tuple[PoseEstimate, PoseEstimate | None]] = []
    for k in keys:
        f = ahead.get(k)
        b = (prior if k[1] == head else behind).get(k)
        if f is None:  # before the forward pass's first fix: the backward pass alone
            pairs.append((unmirrored(behind[k], mirror_ns), None))
        else:
            pairs.append((f, b))
    both = [(f, b) for f, b in pairs if b is not None]
    shared = [f.component != head for f, _ in both]  # the passes' errors are correlated
    it = iter(fuse([f for f, _ in both], [b for _, b in both], config.limits, shared))  # type: ignore[misc]
    poses = [f if b is None else next(it) for f, b in pairs]
    return with_zones(poses, config) if config.distortion_zones else poses


def without_zones(config: EstimatorConfig) -> EstimatorConfig:
    """The passes' configuration: a zone's bias is added once, to the fused poses."""
    return replace(config, distortion_zones=()) if config.distortion_zones else config


def with_zones(poses: Sequence[PoseEstimate], config: EstimatorConfig) -> list[PoseEstimate]:
    """`poses` (one object's, in time-stamp order) with the surveyed zones' bias added to
    each component's covariance, as the live estimator adds it, the head taken where its
    nearest pose in time has it (a few ms away: millimetres, beside a metre's falloff)."""
    head = config.head_name
    heads = [p for p in poses if p.component == head]
    if not heads:
        return list(poses)
    head_t = np.array([p.t_ns for p in heads])
    default = AccuracyLimit()
    out = []
    for p in poses:
        if p.component == head:
            out.append(p)
            continue
        k = int(np.searchsorted(head_t, p.t_ns))
        if k == len(heads) or (k > 0 and p.t_ns - head_t[k - 1] < head_t[k] - p.t_ns):
            k -= 1
        bias_p, bias_r = component_bias_var(
            config.distortion_zones, p.p_world_m.tolist(), heads[k].p_world_m.tolist()
        )
        if not (bias_p or bias_r):
            out.append(p)
            continue
        cov = p.cov + bias_cov(bias_p, bias_r)
        ok = config.limits.get(p.component, default).admits(cov)
        out.append(replace(p, cov=cov, accuracy_ok=ok))
    return out


def fuse(
    forward: Sequence[PoseEstimate],
    backward: Sequence[PoseEstimate],
    limits: Mapping[str, AccuracyLimit],
    shared: Sequence[bool] | None = None,
) -> list[PoseEstimate]:
    """Each forward pose fused with the backward pose of the same component and instant
    (`backward` as the backward pass gave it: mirrored time stamp aside, velocities
    negated); `limits`: each component's accuracy limit (the default one if absent);
    `shared`: per pair, whether the passes' errors are correlated (a component's: fused
    by covariance intersection, `_intersection`), else they are taken as independent."""
    n = len(forward)
    if n == 0:
        return []
    R_f = np.array([p.R_world for p in forward])
    R_b = np.array([p.R_world for p in backward])
    P_f = np.array([p.cov for p in forward])
    P_b = np.array([p.cov for p in backward])
    e = np.empty((n, 6))
    e[:, :3] = Rotation.from_matrix(R_b @ np.transpose(R_f, (0, 2, 1))).as_rotvec()
    e[:, 3:] = np.array([b.p_world_m - f.p_world_m for f, b in zip(forward, backward, strict=True)])
    # K = P_f S^-1; with both symmetric, K^T = S^-1 P_f
    K = np.transpose(np.linalg.solve(P_f + P_b, P_f), (0, 2, 1))
    d = np.einsum("nij,nj->ni", K, e)
    P = P_f - K @ P_f
    if shared is not None and any(shared):
        m = np.asarray(shared, bool)
        P[m] = _intersection(P_f[m], P_b[m])
    R = Rotation.from_rotvec(d[:, :3]).as_matrix() @ R_f
    P = 0.5 * (P + np.transpose(P, (0, 2, 1)))
    out = []
    default = AccuracyLimit()
    for k, (f, b) in enumerate(zip(forward, backward, strict=True)):
        better = f if SOURCE_RANK[f.source] <= SOURCE_RANK[b.source] else b
        out.append(
            PoseEstimate(
                f.object,
                f.component,
                f.t_ns,
                R[k],
                f.p_world_m + d[k, 3:],
                0.5 * (f.v_world_m_s - b.v_world_m_s),
                0.5 * (f.w_world_rad_s - b.w_world_rad_s),
                P[k],
                better.source,  # the laser on either side makes it a laser pose
                min(f.bridged_ms, b.bridged_ms),  # to the nearest fix, either side
                limits.get(f.component, default).admits(P[k]),
            )
        )
    return out


CI_WEIGHTS = np.linspace(0.05, 0.95, 19)  # covariance intersection's weights tried


def _intersection(P_f: np.ndarray, P_b: np.ndarray) -> np.ndarray:
    """The covariance of two estimates' fusion whose errors are correlated by an unknown
    amount, by covariance intersection: P^-1 = w P_f^-1 + (1 - w) P_b^-1, `w` the one of
    `CI_WEIGHTS` with the smallest position variance.

    Both passes compose a component with the same transmitter, whose error comes from the
    same reference readings (their static bend above all) and the same hand readings:
    fused as independent, their covariance halved what neither knew better, and a hand's
    NEES was in its band 43 % of the time (55 % above; seed 3, 40 s; live 77 %). The
    intersection bounds the error whatever the correlation; the mean stays the
    information-weighted one (with two like covariances the plain mean, the best whatever
    the correlation: taking the intersection's own mean put the visible hands 11 % further
    off), whose error that bound also covers at both ends (like covariances: the mean's
    worst case is one pass's covariance, the intersection's; one far better: that one).
    It claims less than it could where the passes were in fact independent (mid-outage,
    each bridged from its own fix). Written by hand: no library here does it."""
    I_f, I_b = np.linalg.inv(P_f), np.linalg.inv(P_b)
    w = CI_WEIGHTS[:, None, None, None]
    P_all = np.linalg.inv(w * I_f + (1.0 - w) * I_b)  # (weights, n, 6, 6)
    best = np.argmin(np.trace(P_all[..., 3:, 3:], axis1=-2, axis2=-1), axis=0)
    return P_all[best, np.arange(len(P_f))]
