"""The process's own CPU use, for the status: busy fraction of one core since the last look."""

from __future__ import annotations

import resource
import time


class CpuMeter:
    def __init__(self) -> None:
        self._t_wall = time.monotonic()
        self._t_cpu = time.process_time()

    def sample(self) -> dict[str, float]:
        """CPU seconds so far, percent of one core since the previous sample, max RSS (MiB)."""
        wall, cpu = time.monotonic(), time.process_time()
        dt = wall - self._t_wall
        pct = 100.0 * (cpu - self._t_cpu) / dt if dt > 0 else 0.0
        self._t_wall, self._t_cpu = wall, cpu
        rss_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
        return {"process_s": round(cpu, 3), "percent": round(pct, 1), "max_rss_mib": rss_kib / 1024}
