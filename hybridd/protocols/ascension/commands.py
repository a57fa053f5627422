"""Host-to-device commands as bytes: the encoder side of the host driver.

Each function returns the exact bytes of one command, data included; prefix
any of them with `to_bird(address, ...)` to send it to one bird of a flock
(in group mode the data-format, hemisphere and button commands must be sent
this way, one bird at a time).
"""

from __future__ import annotations

from .wire import (
    HEMISPHERES,
    REPORT_RATE_COMMANDS,
    Command,
    DataFormat,
    Parameter,
    fbb_prefix,
)


def _cmd(command: int, *data: int) -> bytes:
    return bytes((command, *data))


def stream() -> bytes:
    """STREAM `@`: records continuously until another command."""
    return _cmd(Command.STREAM)


def point() -> bytes:
    """POINT `B`: one record (one per bird in group mode); also ends STREAM."""
    return _cmd(Command.POINT)


def stop_stream() -> bytes:
    """What ends a stream: POINT `B` (VR Juggler's `?` is not used)."""
    return point()


def run() -> bytes:
    """RUN `F`: wake the bird from SLEEP."""
    return _cmd(Command.RUN)


def sleep() -> bytes:
    """SLEEP `G`: stop measuring (the transmitter goes off)."""
    return _cmd(Command.SLEEP)


def hemisphere(name: str) -> bytes:
    """HEMISPHERE `L axis sign` for front, aft, upper, lower, left or right."""
    try:
        return _cmd(Command.HEMISPHERE) + HEMISPHERES[name]
    except KeyError:
        raise ValueError(f"hemisphere {name!r}: one of {', '.join(HEMISPHERES)}") from None


def button_mode(on: bool) -> bytes:
    """BUTTON MODE `M 0/1`: 1 appends a button byte to each record."""
    return _cmd(Command.BUTTON_MODE, int(bool(on)))


def examine(parameter: int) -> bytes:
    """EXAMINE VALUE `O p`: the device replies with the parameter's bytes."""
    return _cmd(Command.EXAMINE, parameter)


def change_value(parameter: int, data: bytes) -> bytes:
    """CHANGE VALUE `P p data`."""
    return _cmd(Command.CHANGE, parameter) + bytes(data)


def group_mode(on: bool) -> bytes:
    """`P 35 1`: every bird's record in turn, each ending with its address byte."""
    return change_value(Parameter.GROUP_MODE, bytes((int(bool(on)),)))


def auto_config(units: int) -> bytes:
    """`P 50 N`: configure N units of the flock (wait 300 ms before and after)."""
    if not 1 <= units <= 126:
        raise ValueError(f"FBB auto-config of {units} units: 1 to 126")
    return change_value(Parameter.FBB_AUTO_CONFIG, bytes((units,)))


def position_scaling(scale_inch: int) -> bytes:
    """`P 3 w`: 36 inch (w = 0) or 72 inch (w = 1) position full scale."""
    if scale_inch not in (36, 72):
        raise ValueError(f"POSITION SCALING sets 36 or 72 inch, not {scale_inch}")
    return change_value(Parameter.POSITION_SCALING, bytes((int(scale_inch == 72), 0)))


def report_rate(every: int) -> bytes:
    """`Q` `R` `S` `T`: report every 1st / 2nd / 8th / 32nd measurement when streaming."""
    try:
        return _cmd(REPORT_RATE_COMMANDS[every])
    except KeyError:
        raise ValueError(f"report rate: every 1, 2, 8 or 32 measurements, not {every}") from None


def data_format(fmt: DataFormat) -> bytes:
    """The command byte selecting a data format (`V` ... `]`)."""
    return _cmd(DataFormat(fmt).command)


def position() -> bytes:
    return data_format(DataFormat.POSITION)


def angles() -> bytes:
    return data_format(DataFormat.ANGLES)


def matrix() -> bytes:
    return data_format(DataFormat.MATRIX)


def position_angles() -> bytes:
    return data_format(DataFormat.POSITION_ANGLES)


def position_matrix() -> bytes:
    return data_format(DataFormat.POSITION_MATRIX)


def quaternion() -> bytes:
    return data_format(DataFormat.QUATERNION)


def position_quaternion() -> bytes:
    return data_format(DataFormat.POSITION_QUATERNION)


def fbb_reset() -> bytes:
    """FBB RESET `/`: wait about 600 ms after."""
    return _cmd(Command.FBB_RESET)


def to_bird(address: int, command: bytes) -> bytes:
    """`command` prefixed with RS232 TO FBB, so that bird `address` takes it."""
    return fbb_prefix(address) + command
