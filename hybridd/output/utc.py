"""Host monotonic time to UTC: one offset, measured once at start.

Poses are stamped on `time.monotonic_ns()` (arrival-based, never steps);
their UTC time is that plus an offset measured when the daemon starts, as the
midpoint of the tightest of a few (monotonic, realtime, monotonic) triples.
One fixed offset keeps UTC stamps as smooth as the monotonic ones: an NTP
step of the wall clock while the daemon runs does not move them (Linux slews
CLOCK_MONOTONIC with NTP's frequency corrections, so the two stay within
the NTP slew of each other). A restart of the daemon takes a fresh offset.
"""

from __future__ import annotations

import time


def utc_offset_ns(tries: int = 7) -> int:
    """`time.time_ns() - time.monotonic_ns()`, from the tightest of `tries` readings."""
    best: tuple[int, int] | None = None
    for _ in range(tries):
        a = time.monotonic_ns()
        wall = time.time_ns()
        b = time.monotonic_ns()
        if best is None or b - a < best[0]:
            best = (b - a, wall - (a + b) // 2)
    assert best is not None
    return best[1]
