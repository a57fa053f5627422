"""The vocabulary of start-up sequences: what a driver asks its transport to do.

A start-up sequence is a generator that yields these actions and is sent the
outcome of each `Await` (the matching event, or None on time-out); it returns
a `StartupResult`. Any transport (a live serial port, a test harness, a
capture replayer) can drive it, which keeps the protocol logic free of I/O.
"""

from __future__ import annotations

from collections.abc import Callable, Generator
from dataclasses import dataclass, field


@dataclass(frozen=True, slots=True)
class Send:
    """Write these bytes to the device."""

    data: bytes


@dataclass(frozen=True, slots=True)
class Sleep:
    """Wait this long (the device needs time, e.g. after an FBB reset)."""

    seconds: float


@dataclass(frozen=True, slots=True)
class FlushInput:
    """Discard whatever the device sent so far (decoder state included)."""


@dataclass(frozen=True, slots=True)
class Await:
    """Wait for the first decoded event for which `match(event)` is true.

    The generator is sent that event, or None when `timeout_s` passes first.
    Events that do not match are dropped while a start-up runs.
    """

    match: Callable[[object], bool]
    timeout_s: float
    what: str = ""  # for log lines: what we are waiting for


Action = Send | Sleep | FlushInput | Await


@dataclass(frozen=True, slots=True)
class StartupResult:
    """How a start-up ended. `info` holds what the device told about itself."""

    ok: bool
    info: dict[str, object] = field(default_factory=dict)
    error: str | None = None


Startup = Generator[Action, object | None, StartupResult]
