"""Measurement times of magnetic records, from their place in the tracker's cycle.

The tracker measures its K receivers one after another in slots of a fixed
length (5 ms on the MotionStar) and sends each record as its slot ends; the
wire carries no time. Each record gets a slot number: consecutive records
follow the receivers' order (group mode names each record's bird). Arrival
gaps alone cannot tell a lost cycle from a late burst (an FTDI adapter holds
bytes up to 16 ms, longer than a three-receiver cycle), so cycles are only
counted as lost when the decoder says bytes were lost (`maybe_lost`), and
then from how far the record lags the fitted cycle, or when every record
over `LATE_WINDOW_NS` (a dozen FTDI latency timers: some of them come
promptly, the last of each USB batch; long enough that a host or an
emulator falling behind for a moment is not taken for it) lags it by more
than `LATE_MIN_NS`
and half a cycle: whole records lost with the framing intact (a tracker
that skips records on a line too slow for it), which the numbering would
otherwise run on past, stamping every reading early until the lost records
left the fit's window (seconds). The envelope fit of
first-byte arrivals against slot numbers follows the tracker's crystal; less
the configured latency (measurement instant to first byte: half a slot and
processing), it gives each reading's instant. A silence longer than
`restart_gap_ns` means the stream was restarted: numbering starts again.
"""

from __future__ import annotations

import itertools
from collections import deque
from collections.abc import Sequence

from hybridd.records import MagneticRecord
from hybridd.timebase.envelope import EnvelopeFit

LATE_WINDOW_NS = 200_000_000  # every record this long late: whole cycles lost unflagged
LATE_MIN_NS = 4_000_000  # ... late by more than this (and half a cycle)


class SlotClock:
    """Host monotonic ns of each magnetic reading's measurement instant."""

    def __init__(
        self,
        addresses: Sequence[int],
        slot_ns: int,
        latency_ns: int,
        byte_ns: int,
        record_bytes: int,
    ) -> None:
        self.order = {a: i for i, a in enumerate(addresses)}
        self.k = len(addresses)
        self.slot_ns = int(slot_ns)
        self.latency_ns = int(latency_ns)
        self.record_wire_ns = record_bytes * int(byte_ns)
        self._fit = EnvelopeFit(nominal_ns_per_unit=float(slot_ns), window=1024)
        self.restart_gap_ns = 500_000_000
        self.cycle_ns = self.k * self.slot_ns
        # lags of the last records (ns), to see whole cycles lost without a flag
        self._lags: deque[int] = deque(maxlen=max(2, -(-LATE_WINDOW_NS // self.slot_ns)))
        self._late_ns = max(self.cycle_ns // 2, LATE_MIN_NS)
        self._late_run = 0  # records late by that in a row, the newest of `_lags`
        self.silent_losses = 0  # times whole cycles were found lost that way
        self._slot: int | None = None
        self._last_index = 0
        self._last_first_byte_ns = 0

    def reset(self) -> None:
        """The stream restarted: slot numbers start again."""
        self._fit.reset()
        self._slot = None
        self._forget_lags()

    def _forget_lags(self) -> None:
        """The slot numbers were corrected, or start again: the lags so far say nothing."""
        self._lags.clear()
        self._late_run = 0

    def measured_ns(self, record: MagneticRecord, maybe_lost: bool = False) -> int:
        """Feed one record (in arrival order); return its measurement instant in host ns.

        `maybe_lost`: the decoder discarded bytes since the previous record.
        """
        first_byte_ns = record.t_rx_ns - self.record_wire_ns
        index = self.order.get(record.address, 0)
        if (
            self._slot is not None
            and first_byte_ns - self._last_first_byte_ns > self.restart_gap_ns
        ):
            self.reset()
        if self._slot is None:
            self._slot = index
        else:
            step = (index - self._last_index) % self.k or self.k
            self._slot += step
            if maybe_lost:
                lag = first_byte_ns - self._fit.host_ns(self._slot)
                self._slot += max(0, round(lag / self.cycle_ns)) * self.k
                self._forget_lags()
            elif self._fit.ready:
                lag = first_byte_ns - self._fit.host_ns(self._slot)
                lags = self._lags
                lags.append(lag)
                self._late_run = self._late_run + 1 if lag > self._late_ns else 0
                if self._late_run >= lags.maxlen:  # every lag of the window late
                    # by the newest half: the oldest may be a straggler from before the loss
                    recent = min(itertools.islice(lags, len(lags) // 2, None))
                    self._slot += max(1, round(recent / self.cycle_ns)) * self.k
                    self.silent_losses += 1
                    self._forget_lags()
        self._last_index = index
        self._last_first_byte_ns = first_byte_ns
        self._fit.add(self._slot, first_byte_ns)
        return self._fit.host_ns(self._slot) - self.latency_ns
