"""The systemd notification protocol, by hand: one datagram per message.

`sd_notify(3)`: a service started with `Type=notify` finds an AF_UNIX
datagram socket in `$NOTIFY_SOCKET` (a path, or an abstract name when it
starts with '@') and sends newline-separated `KEY=VALUE` assignments:
`READY=1` once it serves, `STATUS=...` for `systemctl status`,
`WATCHDOG=1` at least every `$WATCHDOG_USEC` when `WatchdogSec=` is set,
`EXTEND_TIMEOUT_USEC=...` for a start-up that may outlast `TimeoutStartSec=`
(the kernels' first compilation), `STOPPING=1` when it begins to shut down. Outside systemd (no
`$NOTIFY_SOCKET`) every call is a no-op. A failure to send is logged once
and never raised: the daemon's job is tracking, not reporting to systemd.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping

log = logging.getLogger("hybridd.systemd")


def _address(name: str) -> str | bytes:
    if name.startswith("@"):
        return b"\0" + name[1:].encode()
    return name


class Notifier:
    """Sends to `$NOTIFY_SOCKET` (or the socket given); no-op without one."""

    def __init__(self, socket_name: str | None = None, *, env: Mapping[str, str] | None = None):
        env = os.environ if env is None else env
        name = socket_name if socket_name is not None else env.get("NOTIFY_SOCKET")
        self._address = _address(name) if name else None
        self._sock: socket.socket | None = None
        self._warned = False
        self.sent: int = 0

    @property
    def enabled(self) -> bool:
        return self._address is not None

    def notify(self, **fields: object) -> bool:
        """Send `KEY=VALUE` lines (READY=1 as `notify(READY=1)`); True if sent."""
        if self._address is None:
            return False
        text = "\n".join(f"{k}={v}" for k, v in fields.items())
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)
            self._sock.sendto(text.encode(), self._address)
        except OSError as exc:
            if not self._warned:
                log.warning("sd_notify to %r failed: %s", self._address, exc)
                self._warned = True
            return False
        self.sent += 1
        return True

    def ready(self, status: str = "") -> bool:
        return self.notify(READY=1, **({"STATUS": status} if status else {}))

    def status(self, text: str) -> bool:
        return self.notify(STATUS=text)

    def watchdog(self) -> bool:
        return self.notify(WATCHDOG=1)

    def extend_timeout(self, seconds: float) -> bool:
        """Ask systemd for `seconds` more, from now, before the start-up counts as failed."""
        return self.notify(EXTEND_TIMEOUT_USEC=int(seconds * 1e6))

    def stopping(self) -> bool:
        return self.notify(STOPPING=1)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def watchdog_interval_s(env: Mapping[str, str] | None = None) -> float | None:
    """systemd's watchdog period, if it watches this process (`$WATCHDOG_USEC`, `$WATCHDOG_PID`)."""
    env = os.environ if env is None else env
    usec = env.get("WATCHDOG_USEC")
    if not usec:
        return None
    pid = env.get("WATCHDOG_PID")
    if pid and pid.isdigit() and int(pid) != os.getpid():
        return None
    try:
        value = int(usec)
    except ValueError:
        return None
    return value / 1e6 if value > 0 else None
