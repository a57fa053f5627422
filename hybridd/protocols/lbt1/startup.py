"""LBT-1 start-up, probe and stop sequences, as action generators (sans-I/O).

Each function returns a generator in the vocabulary of
`hybridd.protocols.actions`: it yields `Send`, `FlushInput` and `Await`
actions, is sent the matching event (or None on time-out) after each
`Await`, and returns a `StartupResult`. The transport that runs it owns the
port and the clock; these functions own only the order of the dialogue and
the wording of its errors.

Start-up, step by step:

1. `$LBCMD,STOP`, then wait for `$LBACK,STOP`: the controller may still be
   streaming from an earlier session. A time-out here is harmless (a
   silent port is diagnosed by the next step).
2. FlushInput: drop whatever arrived so far, decoder state included.
3. `$LBCMD,INFO` → `$LBINF` (model, serial, firmware, beacons, period_us).
4. `$LBCMD,CLOCK,0` → `$LBACK,CLOCK` (unless `reset_clock=False`); the
   decoder restarts its `t_us` unwrap.
5. `$LBCMD,START` → `$LBACK,START`; `$LBPOS` follows.

A `$LBNAK` with code 2 (bad CRC: the command was hit by line noise) makes a
step resend its command, up to `_RESENDS` times. Any other NAK, or a time-out
in steps 3-5, ends the start-up with an error that names the command and the
NAK's meaning. A failure after START was sent sends STOP, so that a
controller that did start without its ack getting through falls silent.
"""

from __future__ import annotations

from collections.abc import Callable, Generator

from hybridd.protocols.actions import Action, Await, FlushInput, Send, Startup, StartupResult
from hybridd.records import LaserAck, LaserInfo, LaserNak

from .decoder import LaserDecoder
from .sentences import CMD_CLOCK_RESET, CMD_INFO, CMD_START, CMD_STOP, NAK_MEANINGS

_RESENDS = 2  # extra attempts after a NAK code 2
_NAK_BAD_CRC = 2

_ANSWERED_INFO = "it did answer INFO: line noise, or did the controller reset?"


def laser_startup(
    decoder: LaserDecoder | None, timeout_s: float = 1.0, reset_clock: bool = True
) -> Startup:
    """Stop, identify, reset the clock and start the controller.

    On success `info` holds model, serial, firmware, beacons and period_us.
    `decoder` is the decoder fed from this port: its clock unwrap is reset
    with the controller clock (it also does so itself on `$LBACK,CLOCK`).
    """
    yield Send(CMD_STOP)
    yield Await(_ack_or_nak("STOP"), timeout_s, "$LBACK,STOP (harmless if none)")
    yield FlushInput()

    info_or_error = yield from _identify(timeout_s)
    if isinstance(info_or_error, str):
        return StartupResult(ok=False, error=info_or_error)
    info = info_or_error

    if reset_clock:
        reply = yield from _command(CMD_CLOCK_RESET, _ack_or_nak("CLOCK"), timeout_s)
        if not isinstance(reply, LaserAck):
            error = _failure(reply, "$LBCMD,CLOCK,0", timeout_s, _ANSWERED_INFO)
            return StartupResult(ok=False, info=info, error=error)
        if decoder is not None:
            decoder.reset_clock()

    reply = yield from _command(CMD_START, _ack_or_nak("START"), timeout_s)
    if not isinstance(reply, LaserAck):
        yield Send(CMD_STOP)
        error = _failure(reply, "$LBCMD,START", timeout_s, _ANSWERED_INFO)
        return StartupResult(ok=False, info=info, error=error)
    return StartupResult(ok=True, info=info)


def laser_probe(decoder: LaserDecoder | None = None, timeout_s: float = 1.0) -> Startup:
    """Only ask `$LBCMD,INFO`: is an LBT-1 controller on this port at this baud rate?

    Changes nothing on the controller (it keeps streaming if it was).
    `decoder` is accepted for symmetry with `laser_startup` and not used.
    """
    yield FlushInput()
    info_or_error = yield from _identify(timeout_s)
    if isinstance(info_or_error, str):
        return StartupResult(ok=False, error=info_or_error)
    return StartupResult(ok=True, info=info_or_error)


def laser_stop(timeout_s: float = 1.0) -> Startup:
    """Shutdown: `$LBCMD,STOP`, then wait for `$LBACK,STOP` (after which the line is quiet)."""
    reply = yield from _command(CMD_STOP, _ack_or_nak("STOP"), timeout_s)
    if isinstance(reply, LaserAck):
        return StartupResult(ok=True)
    hint = "the controller may still be streaming, or is gone"
    return StartupResult(ok=False, error=_failure(reply, "$LBCMD,STOP", timeout_s, hint))


# ---------------------------------------------------------------- steps


def _identify(timeout_s: float) -> Generator[Action, object | None, dict[str, object] | str]:
    """INFO → the controller's identity as an info dict, or an error message."""
    reply = yield from _command(CMD_INFO, _info_or_nak, timeout_s)
    if not isinstance(reply, LaserInfo):
        return _failure(
            reply, "$LBCMD,INFO", timeout_s, "is the controller on this port, at this baud rate?"
        )
    return {
        "model": reply.model,
        "serial": reply.serial,
        "firmware": reply.firmware,
        "beacons": reply.beacons,
        "period_us": reply.period_us,
    }


def _command(
    command: bytes, match: Callable[[object], bool], timeout_s: float
) -> Generator[Action, object | None, object | None]:
    """Send `command` and await its reply (None: time-out); resend after a bad-CRC NAK."""
    reply: object | None = None
    for _attempt in range(1 + _RESENDS):
        yield Send(command)
        reply = yield Await(match, timeout_s, f"reply to {command.split(b'*')[0].decode()}")
        if not (isinstance(reply, LaserNak) and reply.code == _NAK_BAD_CRC):
            break
    return reply


def _nak_for(event: object, verb: str) -> bool:
    """Is `event` a NAK of our command? Its verb is `verb`, or empty (the
    controller could not read one), or anything at all with code 2 (bad CRC:
    the verb it read may be garbled). Only one command is ever outstanding."""
    return isinstance(event, LaserNak) and (event.verb in (verb, "") or event.code == _NAK_BAD_CRC)


def _info_or_nak(event: object) -> bool:
    return isinstance(event, LaserInfo) or _nak_for(event, "INFO")


def _ack_or_nak(verb: str) -> Callable[[object], bool]:
    """Match the ack of `verb`, or a NAK of it."""

    def match(event: object) -> bool:
        if isinstance(event, LaserAck):
            return event.verb == verb
        return _nak_for(event, verb)

    return match


def _failure(reply: object | None, command: str, timeout_s: float, hint: str) -> str:
    """The error message for a reply that is not the expected one (None: time-out)."""
    if isinstance(reply, LaserNak):
        meaning = NAK_MEANINGS.get(reply.code, "a code LBT-1 does not define")
        return f"controller refused {command}: $LBNAK code {reply.code} ({meaning})"
    if reply is None:
        return f"no reply to {command} within {float(timeout_s)} s: {hint}"
    return f"unexpected reply to {command}: {reply!r}"
