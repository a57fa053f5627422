"""Per-port counters and the measured record rate and arrival jitter.

The transport owns these; the status output reports them. Rate and jitter
are measured per source (a magnetic receiver address, or the laser) over the
last few hundred arrivals, because a port's health is judged by whether each
source keeps its nominal cycle, not by the byte count.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from hybridd.records import DecoderCounters

WINDOW = 256  # arrivals kept per source for rate and jitter


@dataclass(slots=True)
class SourceTiming:
    """Arrival times of one source's records (host monotonic ns)."""

    arrivals_ns: deque[int] = field(default_factory=lambda: deque(maxlen=WINDOW))

    def add(self, t_ns: int) -> None:
        self.arrivals_ns.append(t_ns)

    def rate_hz(self) -> float:
        a = self.arrivals_ns
        if len(a) < 2 or a[-1] == a[0]:
            return 0.0
        return (len(a) - 1) * 1e9 / (a[-1] - a[0])

    def jitter_ms(self) -> float:
        """Standard deviation of the inter-arrival interval, milliseconds."""
        if len(self.arrivals_ns) < 3:
            return 0.0
        d = np.diff(np.fromiter(self.arrivals_ns, dtype=np.int64, count=len(self.arrivals_ns)))
        return float(np.std(d) / 1e6)


@dataclass(slots=True)
class PortStats:
    """Everything a port has counted since the daemon started."""

    # idle, opening, starting, streaming, silent, disconnected, backoff, stopped
    state: str = "idle"
    state_since_ns: int = 0
    opens: int = 0
    reconnects: int = 0
    startup_failures: int = 0
    silences: int = 0
    chunks: int = 0
    last_rx_ns: int = 0  # last byte of any kind
    last_record_ns: int = 0  # last data record
    last_error: str = ""
    decoder: DecoderCounters = field(default_factory=DecoderCounters)
    sources: dict[str, SourceTiming] = field(default_factory=dict)

    def set_state(self, state: str, t_ns: int) -> None:
        if state != self.state:
            self.state = state
            self.state_since_ns = t_ns

    def record_arrival(self, source: str, t_ns: int) -> None:
        timing = self.sources.get(source)
        if timing is None:
            timing = self.sources[source] = SourceTiming()
        timing.add(t_ns)
        self.last_record_ns = t_ns

    def as_dict(self) -> dict[str, object]:
        return {
            "state": self.state,
            "opens": self.opens,
            "reconnects": self.reconnects,
            "startup_failures": self.startup_failures,
            "silences": self.silences,
            "chunks": self.chunks,
            "last_error": self.last_error,
            **self.decoder.as_dict(),
            "sources": {
                k: {"rate_hz": round(v.rate_hz(), 3), "jitter_ms": round(v.jitter_ms(), 3)}
                for k, v in sorted(self.sources.items())
            },
        }
