"""One device driver per protocol: its decoder, start-up, probe and stop bytes.

This is the seam between a port's settings (which protocol, which receivers,
which baud rate) and the sans-I/O protocol packages; the transport, the CLI
and the daemon build drivers here and never import a protocol directly, so a
third protocol (another laser vendor) is added in one place.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from hybridd.protocols.actions import Startup
from hybridd.protocols.ascension import commands as asc_commands
from hybridd.protocols.ascension.decoder import AscensionDecoder
from hybridd.protocols.ascension.startup import ascension_probe, ascension_startup
from hybridd.protocols.ascension.wire import DataFormat, record_size
from hybridd.protocols.lbt1 import CMD_STOP, LaserDecoder, laser_probe, laser_startup
from hybridd.protocols.serial_line import byte_ns

ProtocolName = Literal["ascension", "lbt1"]

DATA_FORMATS = {
    "pq": DataFormat.POSITION_QUATERNION,
    "pm": DataFormat.POSITION_MATRIX,
    "pa": DataFormat.POSITION_ANGLES,
}


def record_bytes(opts: DriverOptions) -> int:
    """The bytes of one magnetic record on the wire as `opts` set the tracker up."""
    return record_size(
        DATA_FORMATS[opts.data_format], button_mode=opts.button_mode, group_mode=opts.group_mode
    )


@dataclass(frozen=True, slots=True)
class DriverOptions:
    """What a driver needs to know about the device on a port."""

    protocol: ProtocolName
    baudrate: int = 115200
    addresses: tuple[int, ...] = (1, 2, 3)  # ascension: FBB addresses of the receivers
    group_mode: bool = True
    data_format: str = "pq"
    button_mode: bool = False
    scale_inch: int = 36
    hemisphere: str = "front"
    settle_s: float | None = None  # ascension: waits in the start-up (None: the spec's)
    timeout_s: float = 1.0  # how long to wait for each reply


@dataclass(frozen=True, slots=True)
class Driver:
    decoder: LaserDecoder | AscensionDecoder
    startup: Callable[[object], Startup]
    probe: Callable[[object], Startup]
    shutdown: bytes  # written before the port is closed


def make_decoder(opts: DriverOptions) -> LaserDecoder | AscensionDecoder:
    if opts.protocol == "lbt1":
        return LaserDecoder(byte_ns=byte_ns(opts.baudrate))
    return AscensionDecoder(
        group_mode=opts.group_mode,
        addresses=opts.addresses,
        data_format=DATA_FORMATS[opts.data_format],
        button_mode=opts.button_mode,
        scale_inch=opts.scale_inch,
        byte_ns=byte_ns(opts.baudrate),
    )


def make_driver(opts: DriverOptions) -> Driver:
    decoder = make_decoder(opts)
    if opts.protocol == "lbt1":
        return Driver(
            decoder=decoder,
            startup=lambda d: laser_startup(d, timeout_s=opts.timeout_s),  # type: ignore[arg-type]
            probe=lambda d: laser_probe(d, timeout_s=opts.timeout_s),  # type: ignore[arg-type]
            shutdown=CMD_STOP,
        )
    extra = {} if opts.settle_s is None else {"settle_s": opts.settle_s}

    def startup(d: object) -> Startup:
        return ascension_startup(
            d,  # type: ignore[arg-type]
            list(opts.addresses),
            hemisphere=opts.hemisphere,
            data_format=DATA_FORMATS[opts.data_format],
            group_mode=opts.group_mode,
            button_mode=opts.button_mode,
            reply_timeout_s=opts.timeout_s,
            **extra,
        )

    def probe(d: object) -> Startup:
        return ascension_probe(d, reply_timeout_s=opts.timeout_s, **extra)  # type: ignore[arg-type]

    return Driver(decoder=decoder, startup=startup, probe=probe, shutdown=asc_commands.point())
