"""Measurement times of magnetic records, from their place in the tracker's cycle.

The tracker measures its K receivers one after another in slots of a fixed
length (5 ms on the MotionStar) and sends each record as its slot ends; the
wire carries no time. Each record gets a slot number: consecutive records
follow the receivers' order (group mode names each record's bird). Arrival
gaps alone cannot tell a lost cycle from a late burst (an FTDI adapter holds
bytes up to 16 ms, longer than a three-receiver cycle), so cycles are only
counted as lost when the decoder says bytes were lost (`maybe_lost`), and
then from how far the record lags the fitted cycle. The envelope fit of
first-byte arrivals against slot numbers follows the tracker's crystal; less
the configured latency (measurement instant to first byte: half a slot and
processing), it gives each reading's instant. A silence longer than
`restart_gap_ns` means the stream was restarted: numbering starts again.
"""

from __future__ import annotations

from collections.abc import Sequence

from hybridd.records import MagneticRecord
from hybridd.timebase.envelope import EnvelopeFit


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
        self._slot: int | None = None
        self._last_index = 0
        self._last_first_byte_ns = 0

    def reset(self) -> None:
        """The stream restarted: slot numbers start again."""
        self._fit.reset()
        self._slot = None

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
                self._slot += max(0, round(lag / (self.k * self.slot_ns))) * self.k
        self._last_index = index
        self._last_first_byte_ns = first_byte_ns
        self._fit.add(self._slot, first_byte_ns)
        return self._fit.host_ns(self._slot) - self.latency_ns
