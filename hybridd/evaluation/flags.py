"""Does the "uncertainty above limit" flag go up when the true error does?

For each full outage and component: `t_cross`, the first pose in
[outage start, outage end + tolerance] whose true error exceeds the
component's accuracy limit (position error above `pos_m`, or orientation
error above `rot_rad`, the two limits the estimator's flag tests its
predicted RMS errors against), and `t_flag`, the first pose in the same
window published with `accuracy_ok == False`. One window for both: an error
that crosses while the laser is being reacquired is the outage's doing, and
a flag raised for it is no false alarm (nor is a missing one excused).
Outcomes:

- `hit`: the error crossed and the flag was up no later than `tolerance_s`
  after it (a flag ahead of the crossing is a hit: conservative, not wrong);
- `late`: crossed, flagged, but more than `tolerance_s` after the crossing;
- `miss`: crossed, never flagged;
- `false-alarm`: flagged although the error never crossed;
- `quiet`: neither.

Success is `hit` or `quiet`. The flag of a pose can also be recomputed from
its covariance for another limit (`flag_from_cov`, the estimator's own rule)
to probe limits the run was not configured with.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hybridd.emulator.scenario import Outage
from hybridd.evaluation.metrics import ErrorSeries
from hybridd.fusion.estimator import AccuracyLimit

TOLERANCE_S = 0.1
OUTCOMES = ("hit", "late", "miss", "false-alarm", "quiet")


@dataclass(frozen=True, slots=True)
class FlagCase:
    component: str
    outage_start_s: float
    outage_s: float
    t_cross_s: float | None
    t_flag_s: float | None
    outcome: str

    @property
    def success(self) -> bool:
        return self.outcome in ("hit", "quiet")

    @property
    def delay_s(self) -> float | None:
        """Flag time minus crossing time (negative: flagged ahead of the crossing)."""
        if self.t_cross_s is None or self.t_flag_s is None:
            return None
        return self.t_flag_s - self.t_cross_s


def flag_from_cov(series: ErrorSeries, limit: AccuracyLimit) -> np.ndarray:
    """The flag (True = raised) the estimator's rule gives for `limit`, from the covariances."""
    tr_rot = np.trace(series.cov[:, :3, :3], axis1=1, axis2=2)
    tr_pos = np.trace(series.cov[:, 3:, 3:], axis1=1, axis2=2)
    return (tr_pos > limit.pos_m**2) | (tr_rot > limit.rot_rad**2)


def flag_cases(
    series: ErrorSeries,
    outages: Sequence[Outage],
    limit: AccuracyLimit,
    flag: np.ndarray | None = None,
    tolerance_s: float = TOLERANCE_S,
) -> list[FlagCase]:
    """One case per outage for this component; `flag` defaults to `~accuracy_ok`."""
    raised = ~series.accuracy_ok if flag is None else np.asarray(flag, bool)
    over = (series.pos_mm > limit.pos_m * 1e3) | (np.radians(series.rot_deg) > limit.rot_rad)
    t = series.t_s
    cases = []
    for o in outages:
        window = (t >= o.start_s) & (t <= o.end_s + tolerance_s)
        crossed = np.flatnonzero(window & over)
        t_cross = float(t[crossed[0]]) if crossed.size else None
        flagged = np.flatnonzero(window & raised)
        t_flag = float(t[flagged[0]]) if flagged.size else None
        if t_cross is None:
            outcome = "quiet" if t_flag is None else "false-alarm"
        elif t_flag is None:
            outcome = "miss"
        else:
            outcome = "hit" if t_flag <= t_cross + tolerance_s + 1e-9 else "late"
        cases.append(FlagCase(series.component, o.start_s, o.seconds, t_cross, t_flag, outcome))
    return cases


@dataclass(frozen=True, slots=True)
class FlagSummary:
    cases: int
    counts: dict[str, int]
    success_rate: float
    median_delay_s: float  # over hits and lates; NaN without any

    def describe(self) -> str:
        parts = ", ".join(f"{k} {self.counts.get(k, 0)}" for k in OUTCOMES)
        return f"{self.success_rate * 100:.0f}% of {self.cases} ({parts})"


def summarise(cases: Sequence[FlagCase]) -> FlagSummary:
    counts = Counter(c.outcome for c in cases)
    delays = [c.delay_s for c in cases if c.delay_s is not None]
    n = len(cases)
    return FlagSummary(
        n,
        dict(counts),
        float(sum(c.success for c in cases) / n) if n else float("nan"),
        float(np.median(delays)) if delays else float("nan"),
    )
