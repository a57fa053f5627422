"""Start-up and probe sequences for an Ascension flock, as action generators.

`ascension_startup` is the spec's "start-up sequence that works" (VRPN's),
written against `hybridd.protocols.actions` so that any transport can drive
it: leave stream mode, FBB auto-config, group mode, each receiver's data
format, hemisphere and button mode, then EXAMINE the model id, software
revision, position scaling, bird status, error code and flock system status,
check that every receiver is accessible and running, and start the stream.

The sequence also sets the decoder up to match: `decoder.configure(...)` with
the layout it asks the device for, and `decoder.scale_inch` from what the
device reports (POSITION SCALING 0: 36 inch, 1: 72 inch; 144 inch when the
flock status shows an extended-range controller) unless the caller fixes the
scale. `info["scale_inch"]` says which scale was applied.

`ascension_probe` only asks (for a `probe` command line): it stops a stream,
examines everything it can and changes nothing.

Waits: `settle_s` is spent after leaving stream mode and after auto-config
(the spec asks for at least 300 ms around auto-config; real hardware needs
300-600 ms). An emulator answers at once: pass `settle_s=0`.
"""

from __future__ import annotations

from collections.abc import Callable, Generator, Sequence

from hybridd.protocols.actions import Action, Await, FlushInput, Send, Sleep, Startup, StartupResult
from hybridd.records import ExamineReply

from . import commands
from .decoder import DECODABLE_FORMATS, AscensionDecoder
from .examine import (
    FLOCK_ACCESSIBLE,
    FLOCK_ERC,
    BirdStatus,
    addressing_name,
    flock_unit,
    reply_size,
)
from .wire import (
    HEMISPHERES,
    DataFormat,
    Parameter,
    check_scale,
    error_text,
    flock_status_size,
    parameter_name,
    scale_from_position_scaling,
)

DEFAULT_SETTLE_S = 0.5
DEFAULT_REPLY_TIMEOUT_S = 1.0

_NOT_THERE_HINT = "is the device on this port, at this baud rate?"

_Examine = Generator[Action, object | None, ExamineReply | None]


def reply_to(parameter: int) -> Callable[[object], bool]:
    """An `Await` match for the reply to `O parameter`."""

    def match(event: object) -> bool:
        return isinstance(event, ExamineReply) and event.parameter == parameter

    return match


def _examine(
    decoder: AscensionDecoder, parameter: int, timeout_s: float, n_bytes: int | None = None
) -> _Examine:
    """Announce, send and wait for one EXAMINE reply; None on time-out."""
    decoder.expect_reply(parameter, n_bytes)
    yield Send(commands.examine(parameter))
    event = yield Await(
        match=reply_to(parameter),
        timeout_s=timeout_s,
        what=f"reply to EXAMINE {parameter_name(parameter)}",
    )
    if not isinstance(event, ExamineReply):
        decoder.cancel_replies()
        return None
    return event


def _no_reply(parameter: int, first: bool) -> StartupResult:
    what = f"no reply to EXAMINE {parameter_name(parameter)} (parameter {parameter})"
    if first:
        return StartupResult(ok=False, error=f"{what}: {_NOT_THERE_HINT}")
    return StartupResult(
        ok=False, error=f"{what}, though the device answered before: is the line noisy?"
    )


def _scale_inch(position_scaling: object, flock_status: tuple[int, ...]) -> int:
    """Full scale from POSITION SCALING, or 144 inch with an extended-range controller."""
    if any(b & FLOCK_ERC and b & FLOCK_ACCESSIBLE for b in flock_status):
        return 144
    return scale_from_position_scaling(position_scaling if isinstance(position_scaling, int) else 0)


def check_receivers(flock_status: tuple[int, ...], addresses: Sequence[int]) -> str | None:
    """Why the flock status says a receiver cannot report, or None if all can."""
    for a in addresses:
        unit = flock_unit(flock_status, a)
        if unit is None:
            return (
                f"receiver at FBB address {a}: the flock status covers addresses "
                f"1-{len(flock_status)} only (FBB addressing mode?)"
            )
        raw = flock_status[a - 1]
        if not unit.accessible:
            return (
                f"receiver at FBB address {a} is not accessible (flock status 0x{raw:02x}): "
                "is that unit powered, cabled on the FBB and set to that address?"
            )
        if not unit.running:
            return (
                f"receiver at FBB address {a} is not running (flock status 0x{raw:02x}): "
                "did auto-config include it, is its receiver plugged in?"
            )
        if not unit.has_receiver:
            return (
                f"unit at FBB address {a} has no receiver (flock status 0x{raw:02x}): "
                "list only receiver addresses"
            )
    return None


def ascension_startup(
    decoder: AscensionDecoder,
    addresses: Sequence[int],
    hemisphere: str = "front",
    data_format: DataFormat = DataFormat.POSITION_QUATERNION,
    group_mode: bool = True,
    stream: bool = True,
    settle_s: float = DEFAULT_SETTLE_S,
    *,
    button_mode: bool = False,
    units: int | None = None,
    reply_timeout_s: float = DEFAULT_REPLY_TIMEOUT_S,
    scale_inch: int | None = None,
) -> Startup:
    """The start-up sequence for receivers `addresses` of one flock.

    `addresses` empty (or `[0]`) means a standalone unit: no auto-config, no
    group mode, no prefixes, no flock status check. Without group mode give
    exactly one address. `units` is N for FBB AUTO-CONFIG (default: the
    highest address). With `stream=False` the device is left in point mode:
    poll with `commands.point()`. `scale_inch` given overrides the scale the
    device reports (`info["device_scale_inch"]` keeps the latter). Raises
    ValueError for a request that cannot work (before yielding anything).
    """
    addrs = [int(a) for a in addresses if int(a) != 0]
    standalone = not addrs
    if hemisphere not in HEMISPHERES:
        raise ValueError(f"hemisphere {hemisphere!r}: one of {', '.join(HEMISPHERES)}")
    fmt = DataFormat(data_format)
    if fmt not in DECODABLE_FORMATS:
        raise ValueError(f"data format {fmt.name} carries no full pose")
    if not standalone and not group_mode and len(addrs) != 1:
        raise ValueError(f"without group mode one receiver per line, not {addrs}")
    if len(set(addrs)) != len(addrs):
        raise ValueError(f"receiver addresses {addrs} repeat")
    n_units = max(addrs, default=1) if units is None else int(units)
    if addrs and n_units < max(addrs):
        raise ValueError(f"auto-config of {n_units} units does not reach address {max(addrs)}")
    limit = flock_status_size(decoder.addressing)
    if addrs and max(addrs) > limit:
        raise ValueError(
            f"address {max(addrs)} is beyond {decoder.addressing} FBB addressing (1-{limit})"
        )
    if scale_inch is not None:
        check_scale(scale_inch)
    group = group_mode and not standalone
    decoder.configure(group_mode=group, addresses=addrs, data_format=fmt, button_mode=button_mode)
    return _startup(
        decoder,
        addrs,
        hemisphere,
        fmt,
        group,
        stream,
        settle_s,
        button_mode,
        n_units,
        reply_timeout_s,
        scale_inch,
    )


def _startup(
    decoder: AscensionDecoder,
    addrs: list[int],
    hemisphere: str,
    fmt: DataFormat,
    group: bool,
    stream: bool,
    settle_s: float,
    button_mode: bool,
    n_units: int,
    timeout_s: float,
    scale_inch: int | None,
) -> Startup:
    standalone = not addrs

    def to(address: int, command: bytes) -> bytes:
        return command if standalone else commands.to_bird(address, command)

    # 1. Leave stream mode; let what was on its way arrive, then forget it.
    yield Send(commands.point())
    yield Sleep(settle_s)
    yield FlushInput()
    decoder.reset()
    # 2.-3. Configure the flock, then group mode.
    if not standalone:
        yield Send(commands.auto_config(n_units))
        yield Sleep(settle_s)
        yield Send(commands.group_mode(group))
    # 4. Each receiver's record layout and hemisphere.
    for a in addrs or [0]:
        yield Send(to(a, commands.data_format(fmt)))
        yield Send(to(a, commands.hemisphere(hemisphere)))
        yield Send(to(a, commands.button_mode(button_mode)))
    # 5. Ask what the device is and whether every receiver runs.
    replies: dict[int, ExamineReply] = {}
    wanted = [
        Parameter.MODEL_ID,
        Parameter.SOFTWARE_REVISION,
        Parameter.POSITION_SCALING,
        Parameter.BIRD_STATUS,
        Parameter.ERROR_CODE,
    ]
    if not standalone:
        wanted.append(Parameter.FLOCK_SYSTEM_STATUS)
    for k, p in enumerate(wanted):
        reply = yield from _examine(decoder, p, timeout_s)
        if reply is None:
            return _no_reply(p, first=k == 0)
        replies[p] = reply
    info = _info(replies)
    status = info.get("flock_status", ())
    flock_status = status if isinstance(status, tuple) else ()
    if not standalone:
        why = check_receivers(flock_status, addrs)
        if why is not None:
            return StartupResult(ok=False, info=info, error=why)
    device_scale = _scale_inch(info.get("position_scaling"), flock_status)
    scale = device_scale if scale_inch is None else scale_inch
    decoder.scale_inch = scale
    info.update(
        scale_inch=scale,
        device_scale_inch=device_scale,
        receivers=list(addrs) or [0],
        data_format=fmt.name,
        group_mode=group,
        hemisphere=hemisphere,
        button_mode=button_mode,
        streaming=stream,
    )
    # 6. Stream (or leave the host to poll with POINT).
    if stream:
        if group or standalone:
            yield Send(commands.stream())
        else:
            yield Send(commands.to_bird(addrs[0], commands.stream()))
    return StartupResult(ok=True, info=info)


def _info(replies: dict[int, ExamineReply]) -> dict[str, object]:
    """The examined values under readable keys."""
    info: dict[str, object] = {}
    for p, r in replies.items():
        v = r.value
        if p == Parameter.MODEL_ID:
            info["model"] = v
        elif p == Parameter.SOFTWARE_REVISION and isinstance(v, tuple):
            info["revision"] = v
            info["revision_text"] = f"{v[0]}.{v[1]}"
        elif p == Parameter.POSITION_SCALING:
            info["position_scaling"] = v
        elif p == Parameter.BIRD_STATUS and isinstance(v, int):
            info["bird_status"] = v
            info["bird_status_bits"] = BirdStatus.from_word(v)
        elif p == Parameter.ERROR_CODE and isinstance(v, int):
            info["error_code"] = v
            info["error_text"] = error_text(v)
        elif p == Parameter.FLOCK_SYSTEM_STATUS:
            info["flock_status"] = v
        elif p == Parameter.CRYSTAL_SPEED:
            info["crystal_mhz"] = v
        elif p == Parameter.FBB_ADDRESSING_MODE and isinstance(v, int):
            info["addressing_mode"] = v
            info["addressing"] = addressing_name(v)
        elif p == Parameter.FBB_ADDRESS:
            info["fbb_address"] = v
        elif p == Parameter.GROUP_MODE:
            info["group_mode"] = bool(v)
    return info


def ascension_probe(
    decoder: AscensionDecoder,
    settle_s: float = DEFAULT_SETTLE_S,
    *,
    reply_timeout_s: float = DEFAULT_REPLY_TIMEOUT_S,
) -> Startup:
    """Ask the device what it is, changing nothing but stopping a stream.

    Examines model id, software revision, crystal speed, position scaling,
    bird status, error code, FBB addressing mode, FBB address, group mode and
    (with the length the addressing mode implies) the flock system status.
    `info["scale_inch"]` is the full scale a decoder should use.
    """
    yield Send(commands.point())
    yield Sleep(settle_s)
    yield FlushInput()
    decoder.reset()
    replies: dict[int, ExamineReply] = {}
    wanted = [
        Parameter.MODEL_ID,
        Parameter.SOFTWARE_REVISION,
        Parameter.CRYSTAL_SPEED,
        Parameter.POSITION_SCALING,
        Parameter.BIRD_STATUS,
        Parameter.ERROR_CODE,
        Parameter.FBB_ADDRESSING_MODE,
        Parameter.FBB_ADDRESS,
        Parameter.GROUP_MODE,
    ]
    for k, p in enumerate(wanted):
        reply = yield from _examine(decoder, p, reply_timeout_s)
        if reply is None:
            return _no_reply(p, first=k == 0)
        replies[p] = reply
    info = _info(replies)
    addressing = info.get("addressing") or decoder.addressing
    standalone = info.get("fbb_address") == 0
    flock_status: tuple[int, ...] = ()
    if not standalone:
        n = reply_size(Parameter.FLOCK_SYSTEM_STATUS, str(addressing))
        reply = yield from _examine(decoder, Parameter.FLOCK_SYSTEM_STATUS, reply_timeout_s, n)
        if reply is None:
            return _no_reply(Parameter.FLOCK_SYSTEM_STATUS, first=False)
        flock_status = reply.value if isinstance(reply.value, tuple) else ()
        info["flock_status"] = flock_status
        info["receivers"] = [
            a
            for a in range(1, len(flock_status) + 1)
            if (u := flock_unit(flock_status, a)) is not None and u.accessible and u.has_receiver
        ]
    info["scale_inch"] = _scale_inch(info.get("position_scaling"), flock_status)
    return StartupResult(ok=True, info=info)
