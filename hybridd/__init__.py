"""hybridd: an extended-range hybrid tracking service.

A laser beacon system gives absolute poses over a factory floor; magnetic
trackers carried on each tracked object give every component's pose relative
to a body-worn transmitter and bridge the laser's line-of-sight outages.
hybridd reads both over serial ports, aligns them in time, fuses them per
object and publishes world-frame poses over Zenoh.

Sub-packages follow the data flow: `protocols` (sans-I/O decoders and
encoders, both sides of each wire), `transport` (serial ports, time stamps,
reconnects), `emulator` (devices and a ground-truth shop floor for tests and
the demo).
"""

__version__ = "0.1.0"
