"""The device side of the Ascension wire, sans-I/O: what the emulator runs.

`AscensionDeviceProtocol` parses the host's command bytes (split across reads
anywhere, RS232-TO-FBB prefixes included), keeps the flock's state, answers
EXAMINE VALUE at once (`receive_data` returns the reply bytes) and encodes
records in each bird's configured format (`encode_record`). It does not
produce records by itself: the emulator reads `streaming`,
`take_point_requests()` and `reporting_addresses()` and paces the records
at its measurement and line rates.

Behaviour, modelled on the real flock as the spec describes it:

- Power-up: every bird in POSITION/ANGLES, front hemisphere, no buttons,
  group mode off, point mode. A flock (not `standalone`) does not measure
  until FBB AUTO-CONFIG (`P 50 N`) has configured it; `@` before that sets
  error 9 (not initialised) and sends nothing, `B` is ignored. A standalone unit runs
  from power-up.
- STREAM `@` starts the stream: in group mode every running bird in turn,
  each record ending with its address byte; without group mode only the
  bird that took the command (the master, unless prefixed), no address byte.
- While streaming the device takes no command but `B`, which ends the
  stream. Any other command also ends it and is itself dropped (counted in
  `ignored_commands`), as the spec says the host must send `B` first.
- POINT `B` (not streaming) asks for one record per reporting bird: the
  emulator collects them with `take_point_requests()`.
- Commands without prefix go to the master (the first address); data format,
  hemisphere and button mode must be prefixed per bird in group mode. A
  prefix for an address that is not on the bus sets error 13 and drops the
  command.
- An unknown command byte, EXAMINE of an unknown parameter, a bad hemisphere
  or button byte set error 6 (invalid RS-232 command). ERROR CODE (`O 10`)
  and EXPANDED ERROR CODE (`O 16`) return the last error and clear it.
- `not_running` birds are on the bus (accessible) but never run: the flock
  status shows them without the running bit and they send no records.
- With `mirror_hemisphere`, `encode_record` reports a position outside the
  selected hemisphere through the origin (-p), the real device's hemisphere
  ambiguity. Off by default so that emulated truth and decoded data agree.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass

from .encoding import encode_record as _encode_record
from .examine import (
    FLOCK_ACCESSIBLE,
    FLOCK_ERC,
    FLOCK_RECEIVER,
    FLOCK_RUNNING,
    BirdStatus,
    encode_model_id,
    encode_word,
)
from .wire import (
    ADDRESSING_MODES,
    CHANGE_DATA_BYTES,
    HEMISPHERE_AXES,
    HEMISPHERE_BY_BYTES,
    SUPER_EXPANDED_PREFIX,
    Command,
    DataFormat,
    Parameter,
    check_scale,
    record_size,
)

ERR_INVALID_COMMAND = 6
ERR_NOT_MASTER = 7
ERR_NOT_INITIALISED = 9
ERR_NO_FBB_RESPONSE = 13
ERR_INVALID_FBB_COMMAND = 14

_REPORT_EVERY = {
    Command.REPORT_EVERY_1: 1,
    Command.REPORT_EVERY_2: 2,
    Command.REPORT_EVERY_8: 8,
    Command.REPORT_EVERY_32: 32,
}

_SIMPLE = frozenset(
    {Command.STREAM, Command.POINT, Command.RUN, Command.SLEEP, Command.FBB_RESET}
    | set(_REPORT_EVERY)
    | {f.command for f in DataFormat}
)


@dataclass(slots=True)
class BirdState:
    """What one bird has been told."""

    data_format: DataFormat = DataFormat.POSITION_ANGLES
    hemisphere: str = "front"
    button_mode: bool = False


def _prefix_address(buf: bytes | bytearray) -> tuple[int, int] | None:
    """(prefix length, address) if `buf` starts with an RS232 TO FBB prefix.

    (0, 0) if it does not; None if more bytes are needed to tell.
    """
    b = buf[0]
    if 0xF1 <= b <= 0xFF:
        return 1, b - 0xF0
    if 0xE0 <= b <= 0xEE:
        return 1, b - 0xE0 + 16
    if b == SUPER_EXPANDED_PREFIX:
        if len(buf) < 2:
            return None
        return 2, buf[1]
    return 0, 0


def _body_length(buf: bytes | bytearray, start: int) -> int | None:
    """Bytes of the command starting at `buf[start]`; None if not yet known."""
    if start >= len(buf):
        return None
    c = buf[start]
    if c == Command.HEMISPHERE:
        return 3
    if c in (Command.BUTTON_MODE, Command.EXAMINE):
        return 2
    if c == Command.CHANGE:
        if start + 1 >= len(buf):
            return None
        return 2 + CHANGE_DATA_BYTES.get(buf[start + 1], 0)
    return 1


class AscensionDeviceProtocol:
    """An Ascension flock (or one standalone bird) as seen from its RS-232 port.

    `addresses`: the FBB addresses of the birds (each with a receiver); the
    first is the master, the unit on the RS-232 line. `scale_inch` 144 means
    an extended-range transmitter: the master then shows the ERC bit in the
    flock status.
    """

    def __init__(
        self,
        addresses: Sequence[int] = (1,),
        *,
        model_id: str = "MOTIONSTAR",
        revision: tuple[int, int] = (3, 67),
        scale_inch: int = 36,
        addressing: str = "normal",
        standalone: bool = False,
        crystal_mhz: int = 40,
        not_running: Collection[int] = (),
        mirror_hemisphere: bool = False,
    ) -> None:
        if addressing not in ADDRESSING_MODES:
            raise ValueError(f"FBB addressing {addressing!r}: one of {', '.join(ADDRESSING_MODES)}")
        self.addressing = addressing
        self.max_address = ADDRESSING_MODES[addressing][1]
        self.standalone = bool(standalone)
        if self.standalone:
            addrs = [0]
        else:
            addrs = [int(a) for a in addresses]
            if not addrs:
                raise ValueError("a flock needs at least one bird address")
            bad = [a for a in addrs if not 1 <= a <= self.max_address]
            if bad or len(set(addrs)) != len(addrs):
                raise ValueError(
                    f"bird addresses {addrs}: distinct, 1-{self.max_address} "
                    f"in {addressing} addressing"
                )
        self.addresses = addrs
        self.master = addrs[0]
        self.model_id = model_id
        self.revision = revision
        self.crystal_mhz = crystal_mhz
        self.scale_inch = check_scale(scale_inch)
        self.not_running = frozenset(not_running)
        self.mirror_hemisphere = mirror_hemisphere
        self.ignored_commands = 0
        self.reset()

    # ------------------------------------------------------------ state

    def reset(self) -> None:
        """Power-up state (the hardware reset line, or a power cycle)."""
        self.birds: dict[int, BirdState] = {a: BirdState() for a in self.addresses}
        self.group_mode = False
        self.configured = self.standalone
        self.units = 1 if self.standalone else 0
        self.streaming = False
        self.sleeping = False
        self.report_every = 1
        self.error_code = 0
        self.error_address = 0
        self.measurement_rate_count = 0
        self._target = self.master  # the bird that reports without group mode
        self._points = 0
        self._pending = bytearray()

    @property
    def running(self) -> bool:
        """The flock measures: configured and not asleep."""
        return self.configured and not self.sleeping

    def bird_running(self, address: int) -> bool:
        """This bird measures: the flock runs and auto-config reached it."""
        return (
            self.running
            and address in self.birds
            and address not in self.not_running
            and (self.standalone or address <= self.units)
        )

    def data_format(self, address: int) -> DataFormat:
        return self.birds[address].data_format

    def hemisphere(self, address: int) -> str:
        return self.birds[address].hemisphere

    def button_mode(self, address: int) -> bool:
        return self.birds[address].button_mode

    @property
    def point_requested(self) -> bool:
        """A POINT request waits for `take_point_requests()`."""
        return self._points > 0

    def take_point_requests(self) -> int:
        """POINT requests since the last call (each: one record per reporting bird)."""
        n = self._points
        self._points = 0
        return n

    def reporting_addresses(self) -> list[int]:
        """The birds whose records the device sends, in order, one cycle's worth."""
        if self.group_mode:
            return [a for a in sorted(self.birds) if self.bird_running(a)]
        return [self._target] if self.bird_running(self._target) else []

    def record_size(self, address: int) -> int:
        """Bytes of one record of bird `address` as currently configured."""
        b = self.birds[address]
        return record_size(b.data_format, button_mode=b.button_mode, group_mode=self.group_mode)

    def encode_record(
        self,
        address: int,
        pos_m: Sequence[float],
        quat_wxyz_rx_in_tx: Sequence[float],
        button: int | None = None,
    ) -> bytes:
        """One record of bird `address` in its format, from `T_transmitter_rx`.

        The orientation goes on the wire in the wire's convention (see
        `encoding.py`); positions beyond full scale saturate. The button byte
        (0 if `button` is None) is added in button mode, the address byte in
        group mode.
        """
        b = self.birds[address]
        pos = tuple(float(p) for p in pos_m)
        if self.mirror_hemisphere:
            axis, sign = HEMISPHERE_AXES[b.hemisphere]
            if pos[axis] * sign < 0:
                pos = (-pos[0], -pos[1], -pos[2])
        return _encode_record(
            b.data_format,
            pos,
            quat_wxyz_rx_in_tx,
            scale_inch=self.scale_inch,
            button=(button or 0) if b.button_mode else None,
            address=address if self.group_mode else None,
        )

    # ------------------------------------------------------------ commands

    def receive_data(self, data: bytes) -> bytes:
        """Take host bytes; return what the device sends back at once (replies)."""
        buf = self._pending
        buf += data
        out = bytearray()
        while buf:
            prefix = _prefix_address(buf)
            if prefix is None:
                break
            plen, address = prefix
            blen = _body_length(buf, plen)
            if blen is None:
                break
            if plen and _prefix_address(buf[plen:]) != (0, 0):
                blen = 0  # a prefix followed by a prefix: drop the first alone
            n = plen + blen
            if len(buf) < n:
                break
            command = bytes(buf[plen:n])
            del buf[:n]
            out += self._take(address if plen else None, command)
        return bytes(out)

    def _error(self, code: int, address: int = 0) -> None:
        self.error_code = code
        self.error_address = address

    def _take(self, address: int | None, command: bytes) -> bytes:
        """One complete command, `address` the prefix's bird or None."""
        if not command:
            self._error(ERR_INVALID_FBB_COMMAND)
            return b""
        c = command[0]
        if self.streaming:
            if c == Command.STREAM and address is None:
                return b""  # already streaming
            self.streaming = False
            if c != Command.POINT:
                self.ignored_commands += 1
            return b""
        if address is not None:
            if self.standalone:
                self._error(ERR_INVALID_FBB_COMMAND)
                return b""
            if address not in self.birds:
                self._error(ERR_NO_FBB_RESPONSE, address)
                return b""
        bird = self.master if address is None else address
        if c in _SIMPLE:
            self._simple(c, bird)
            return b""
        if c == Command.HEMISPHERE:
            name = HEMISPHERE_BY_BYTES.get(command[1:3])
            if name is None:
                self._error(ERR_INVALID_COMMAND)
            else:
                self.birds[bird].hemisphere = name
            return b""
        if c == Command.BUTTON_MODE:
            if command[1] > 1:
                self._error(ERR_INVALID_COMMAND)
            else:
                self.birds[bird].button_mode = bool(command[1])
            return b""
        if c == Command.EXAMINE:
            return self._examine(command[1], bird)
        if c == Command.CHANGE:
            self._change(command[1], command[2:])
            return b""
        self._error(ERR_INVALID_COMMAND)
        return b""

    def _simple(self, c: int, bird: int) -> None:
        fmt = DataFormat.from_command(c)
        if fmt is not None:
            self.birds[bird].data_format = fmt
        elif c in _REPORT_EVERY:
            self.report_every = _REPORT_EVERY[c]
        elif c == Command.STREAM or c == Command.POINT:
            if not self.configured:
                if c == Command.STREAM:  # a `B` is also "leave stream mode": harmless
                    self._error(ERR_NOT_INITIALISED)
                return
            self._target = bird
            if c == Command.STREAM:
                self.streaming = self.running
            elif self.running:
                self._points += 1
        elif c == Command.RUN:
            self.sleeping = False
        elif c == Command.SLEEP:
            self.sleeping = True
        elif c == Command.FBB_RESET:
            self.reset()

    def _change(self, parameter: int, data: bytes) -> None:
        if parameter == Parameter.FBB_AUTO_CONFIG:
            if self.standalone:
                self._error(ERR_NOT_MASTER)
            elif not 1 <= data[0] <= self.max_address:
                self._error(ERR_INVALID_FBB_COMMAND)
            else:
                self.units = data[0]
                self.configured = True
        elif parameter == Parameter.GROUP_MODE:
            if self.standalone:
                self._error(ERR_INVALID_FBB_COMMAND)
            else:
                self.group_mode = bool(data[0])
        elif parameter == Parameter.POSITION_SCALING:
            if self.scale_inch != 144:
                self.scale_inch = 72 if data[0] == 1 else 36
        elif parameter == Parameter.MEASUREMENT_RATE_COUNT:
            self.measurement_rate_count = data[0] | data[1] << 8
        else:
            self._error(ERR_INVALID_COMMAND)

    def _examine(self, parameter: int, bird: int) -> bytes:
        p = parameter
        if p == Parameter.BIRD_STATUS:
            return encode_word(self.bird_status(bird).to_word())
        if p == Parameter.SOFTWARE_REVISION:
            return bytes((self.revision[0] & 0xFF, self.revision[1] & 0xFF))
        if p == Parameter.CRYSTAL_SPEED:
            return bytes((self.crystal_mhz & 0xFF, 0))
        if p == Parameter.POSITION_SCALING:
            return encode_word(int(self.scale_inch == 72))
        if p == Parameter.MEASUREMENT_RATE_COUNT:
            return encode_word(self.measurement_rate_count)
        if p == Parameter.ERROR_CODE:
            code = self.error_code
            self._error(0)
            return bytes((code,))
        if p == Parameter.EXPANDED_ERROR_CODE:
            reply = bytes((self.error_code, self.error_address))
            self._error(0)
            return reply
        if p == Parameter.MODEL_ID:
            return encode_model_id(self.model_id)
        if p == Parameter.FBB_ADDRESSING_MODE:
            return bytes((ADDRESSING_MODES[self.addressing][0],))
        if p == Parameter.FBB_ADDRESS:
            return bytes((bird,))
        if p == Parameter.GROUP_MODE:
            return bytes((int(self.group_mode),))
        if p == Parameter.FLOCK_SYSTEM_STATUS:
            return bytes(self.flock_status_byte(a) for a in range(1, self.max_address + 1))
        self._error(ERR_INVALID_COMMAND)
        return b""

    def bird_status(self, bird: int) -> BirdStatus:
        """BIRD STATUS of one bird, as `O 0` reports it."""
        return BirdStatus(
            master=bird == self.master,
            initialised=self.configured,
            error=self.error_code != 0,
            running=self.bird_running(bird),
            sleeping=self.sleeping,
            data_format=self.birds[bird].data_format,
            streaming=self.streaming,
        )

    def flock_status_byte(self, address: int) -> int:
        """FLOCK SYSTEM STATUS byte of one address (0 where there is no unit)."""
        if self.standalone or address not in self.birds:
            return 0
        b = FLOCK_ACCESSIBLE | FLOCK_RECEIVER
        if self.bird_running(address):
            b |= FLOCK_RUNNING
        if address == self.master:
            b |= 0x01  # the transmitter hangs on the master
            if self.scale_inch == 144:
                b |= FLOCK_ERC
        return b
