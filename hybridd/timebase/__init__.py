"""Clock mapping: from what a device says about time to host monotonic nanoseconds.

The laser controller stamps each cycle with its own crystal clock (`t_us`);
the magnetic tracker says nothing, but measures its receivers in a fixed
cycle. Either way the host sees arrival times that are late by the wire time
(removed by the decoders' back-dating), a device latency (configured), and
operating-system and USB delays that are never negative but jitter (a few
hundred microseconds on a pseudo-terminal, up to 16 ms in bursts behind an
FTDI adapter). `EnvelopeFit` maps a device time line onto the host clock
along the lower envelope of the arrivals, which those delays never cross.
"""

from hybridd.timebase.envelope import EnvelopeFit
from hybridd.timebase.laser_clock import LaserClock
from hybridd.timebase.slot_clock import SlotClock

__all__ = ["EnvelopeFit", "LaserClock", "SlotClock"]
