"""Host monotonic time to UTC: one offset, kept up with the wall clock's steps.

Poses are stamped on `time.monotonic_ns()` (arrival-based, never steps);
their UTC time is that plus an offset, measured as the midpoint of the
tightest of a few (monotonic, realtime, monotonic) triples. On Linux the two
clocks tick at the same rate (NTP's frequency corrections and slews move
both), so the offset changes only when the wall clock is stepped: NTP's
first sync on a PC that booted with a wrong clock (the shop-floor PC starts
the daemon before the network is up), `date -s`, a leap second. Then every
UTC stamp would be off by the step until a restart, and a consumer matching
poses to camera images by UTC time would match the wrong ones.

So the daemon measures the offset again at every status (`follow`, 1 Hz by
default) and takes a change of more than `STEP_NS` (measurements agree to a
few microseconds; a step is at least milliseconds) as a step: from then on
poses are stamped with the new offset, the status counts the step, and a
warning says so. Between steps the offset stays fixed, so UTC stamps are as
smooth as the monotonic ones (a stamp read per pose from the wall clock
would not be: it would carry the read's own jitter).
"""

from __future__ import annotations

import time
from collections.abc import Callable

STEP_NS = 500_000  # a change of the offset beyond this is the wall clock stepped
TRIES = 7  # readings a measurement takes the tightest of


def _tightest(
    tries: int, monotonic_ns: Callable[[], int], wall_ns: Callable[[], int]
) -> tuple[int, int]:
    """`time.time_ns() - time.monotonic_ns()` from the tightest of `tries` readings, and
    that reading's width (ns): the offset is known to half the width."""
    best: tuple[int, int] | None = None
    for _ in range(tries):
        a = monotonic_ns()
        wall = wall_ns()
        b = monotonic_ns()
        if best is None or b - a < best[1]:
            best = (wall - (a + b) // 2, b - a)
    assert best is not None
    return best


class UtcClock:
    """The offset from host monotonic to UTC nanoseconds, and the wall clock's steps."""

    def __init__(
        self,
        monotonic_ns: Callable[[], int] = time.monotonic_ns,
        wall_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self._monotonic_ns = monotonic_ns
        self._wall_ns = wall_ns
        self.offset_ns = _tightest(TRIES, monotonic_ns, wall_ns)[0]
        self.steps = 0
        self.last_step_ns = 0  # the last step's size (UTC minus what it was), ns
        self.last_step_at_ns: int | None = None  # when it was seen, host monotonic ns

    @classmethod
    def fixed(cls, offset_ns: int) -> UtcClock:
        """A clock whose offset is `offset_ns` exactly, and never steps (replays, tests)."""
        return cls(monotonic_ns=lambda: 0, wall_ns=lambda: offset_ns)

    def follow(self) -> int | None:
        """Measure the offset again; a change beyond `STEP_NS` is adopted as a step of
        the wall clock, and returned (ns). None when the wall clock has not stepped, or
        when every reading was stretched (the thread preempted between its clock reads)
        too much to tell a step from the stretch."""
        offset_ns, width_ns = _tightest(TRIES, self._monotonic_ns, self._wall_ns)
        step_ns = offset_ns - self.offset_ns
        if abs(step_ns) <= STEP_NS or width_ns > STEP_NS // 4:
            return None
        self.offset_ns = offset_ns
        self.steps += 1
        self.last_step_ns = step_ns
        self.last_step_at_ns = self._monotonic_ns()
        return step_ns

    def as_dict(self, now_ns: int) -> dict[str, object]:
        """The status's `utc` block."""
        age_s = None
        if self.last_step_at_ns is not None:
            age_s = round((now_ns - self.last_step_at_ns) / 1e9, 3)
        return {
            "offset_ns": self.offset_ns,
            "steps": self.steps,
            "last_step_ms": round(self.last_step_ns / 1e6, 3) if self.steps else None,
            "last_step_age_s": age_s,
        }
