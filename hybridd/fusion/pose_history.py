"""The recent poses of one component, to ask for its pose at any instant within them.

A camera's image is stamped on the host's monotonic clock, in general
between two fixture poses. `PoseHistory` keeps the fixture's poses of the
last `span_ns` (bounded: older ones are dropped as new ones come) and
interpolates between the two around a query instant, the way
`hybridd.geometry.interpolation` blends poses: rotation by slerp, position
linearly; velocities and covariance blend linearly too (the covariance of
an interpolated pose is between those of its neighbours, which is what a
filter's covariance does over 10 ms). Source, outage timer: the worse of
the two neighbours. An instant outside the kept span, or in a gap between
two poses wider than `max_gap_ns` (the tracker lost the object), is refused
with `OutsideHistoryError`, never extrapolated.

Pure and deterministic (no clock); the daemon feeds it from the tracker's
output and answers `pose_at` queries from it.
"""

from __future__ import annotations

import bisect
from collections import deque

from hybridd.fusion.observations import SOURCE_RANK, PoseEstimate
from hybridd.geometry.interpolation import interpolate

UNBOUNDED_NS = 2**62  # a span no session reaches: keep every pose added


class OutsideHistoryError(ValueError):
    """No pose at that instant: outside the kept span, or (`in_gap`) in a tracking gap."""

    def __init__(self, message: str, in_gap: bool = False) -> None:
        super().__init__(message)
        self.in_gap = in_gap


class PoseHistory:
    """Poses of one (object, component), oldest first, at most `span_ns` apart end to end."""

    def __init__(self, span_ns: int) -> None:
        if span_ns <= 0:
            raise ValueError("a pose history needs a positive span")
        self.span_ns = int(span_ns)
        self._t: deque[int] = deque()
        self._poses: deque[PoseEstimate] = deque()

    def __len__(self) -> int:
        return len(self._t)

    @property
    def first_ns(self) -> int | None:
        return self._t[0] if self._t else None

    @property
    def last_ns(self) -> int | None:
        return self._t[-1] if self._t else None

    def add(self, p: PoseEstimate) -> None:
        """Keep `p`; a pose at an instant already kept replaces it; late ones are sorted in."""
        t, ts = p.t_ns, self._t
        if not ts or t > ts[-1]:
            ts.append(t)
            self._poses.append(p)
        else:
            k = bisect.bisect_left(ts, t)
            if k < len(ts) and ts[k] == t:
                self._poses[k] = p
            elif t >= ts[-1] - self.span_ns:
                ts.insert(k, t)
                self._poses.insert(k, p)
        horizon = ts[-1] - self.span_ns
        while ts[0] < horizon:
            ts.popleft()
            self._poses.popleft()

    def at(self, t_ns: int, max_gap_ns: int) -> PoseEstimate:
        """The pose at `t_ns`: a kept one, or blended between its two neighbours."""
        ts = self._t
        if not ts or t_ns < ts[0] or t_ns > ts[-1]:
            span = f"{ts[0]}..{ts[-1]}" if ts else "empty"
            raise OutsideHistoryError(f"t_ns {t_ns} is outside the pose history ({span})")
        k = bisect.bisect_left(ts, t_ns)
        if ts[k] == t_ns:
            return self._poses[k]
        t0, t1 = ts[k - 1], ts[k]
        if t1 - t0 > max_gap_ns:
            raise OutsideHistoryError(
                f"t_ns {t_ns} is in a tracking gap of {(t1 - t0) / 1e6:.1f} ms "
                f"(more than {max_gap_ns / 1e6:.1f} ms between poses)",
                in_gap=True,
            )
        return blend(self._poses[k - 1], self._poses[k], t_ns)


def blend(p0: PoseEstimate, p1: PoseEstimate, t_ns: int) -> PoseEstimate:
    """The pose at `t_ns` between `p0` (earlier) and `p1` (later) of the same component."""
    f = (t_ns - p0.t_ns) / (p1.t_ns - p0.t_ns)
    T = interpolate(p0.T_world(), p1.T_world(), f)
    g = 1.0 - f
    worse = p0 if SOURCE_RANK[p0.source] >= SOURCE_RANK[p1.source] else p1
    return PoseEstimate(
        object=p0.object,
        component=p0.component,
        t_ns=int(t_ns),
        R_world=T[:3, :3].copy(),
        p_world_m=T[:3, 3].copy(),
        v_world_m_s=g * p0.v_world_m_s + f * p1.v_world_m_s,
        w_world_rad_s=g * p0.w_world_rad_s + f * p1.w_world_rad_s,
        cov=g * p0.cov + f * p1.cov,
        source=worse.source,
        bridged_ms=g * p0.bridged_ms + f * p1.bridged_ms,  # inf (never seen) if either is
        accuracy_ok=bool(p0.accuracy_ok and p1.accuracy_ok),
    )
