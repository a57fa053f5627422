"""Measurement times of laser cycles, from the controller's clock.

A cycle's epoch is `t_us` on the controller clock; its sentence's first byte
leaves the controller a fixed latency later (about 2 ms, configured). The
host has the first byte's arrival (the decoder back-dates the last byte's by
the sentence's wire time), so the envelope fit of first-byte arrivals
against `t_device_us`, less the latency, is the epoch on the host clock.
"""

from __future__ import annotations

from hybridd.records import LaserCycle
from hybridd.timebase.envelope import EnvelopeFit


class LaserClock:
    """Host monotonic ns of each cycle's epoch."""

    def __init__(self, latency_ns: int, byte_ns: int) -> None:
        self.latency_ns = int(latency_ns)
        self.byte_ns = int(byte_ns)
        self._fit = EnvelopeFit(nominal_ns_per_unit=1000.0)
        self._last_device_us: int | None = None
        self.cycles_mapped = 0  # since the clock was last (re)started

    def reset(self) -> None:
        """The controller clock was set again (CLOCK,0, reconnect)."""
        self._fit.reset()
        self._last_device_us = None
        self.cycles_mapped = 0

    def epoch_ns(self, cycle: LaserCycle) -> int:
        """Feed one cycle; return its epoch in host ns."""
        if self._last_device_us is not None and cycle.t_device_us < self._last_device_us:
            self.reset()  # the unwrap restarted: a new clock
        self._last_device_us = cycle.t_device_us
        self.cycles_mapped += 1
        first_byte_ns = cycle.t_rx_ns - cycle.wire_bytes * self.byte_ns
        self._fit.add(cycle.t_device_us, first_byte_ns)
        return self._fit.host_ns(cycle.t_device_us) - self.latency_ns

    @property
    def drift_ppm(self) -> float:
        """How much faster the host clock runs than the controller's, in ppm."""
        return (self._fit.slope / 1000.0 - 1.0) * 1e6
