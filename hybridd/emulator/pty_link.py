"""A pseudo-terminal standing in for a serial cable, with a stable path and unplug.

The host opens `path`, a symlink to the pty's slave side (as udev's
/dev/serial/by-id links do for USB adapters), so that an unplug and replug,
which makes a new pty, keeps the path the host was configured with. Both
sides are put in raw mode: a fresh pty translates CR/LF and echoes, which
would corrupt binary records.
"""

from __future__ import annotations

import contextlib
import errno
import os
import tty
from pathlib import Path


class PtyLink:
    """The device end of one emulated serial port."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.master_fd: int | None = None
        self._slave_fd: int | None = None
        self.bytes_written = 0
        self.bytes_dropped = 0
        self.plug()

    @property
    def plugged(self) -> bool:
        return self.master_fd is not None

    def plug(self) -> None:
        """Create a new pty and point `path` at it."""
        if self.master_fd is not None:
            return
        master, slave = os.openpty()
        tty.setraw(master)
        tty.setraw(slave)
        os.set_blocking(master, False)
        self.master_fd, self._slave_fd = master, slave
        tmp = self.path.with_name(self.path.name + ".new")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        tmp.symlink_to(os.ttyname(slave))
        tmp.replace(self.path)

    def unplug(self) -> None:
        """Close the pty: the host's reads fail, and the path dangles until `plug`."""
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()
        for fd in (self.master_fd, self._slave_fd):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self.master_fd = self._slave_fd = None

    def write(self, data: bytes) -> int:
        """Write what fits; bytes the host is too slow to take are dropped and counted."""
        if self.master_fd is None:
            self.bytes_dropped += len(data)
            return 0
        try:
            n = os.write(self.master_fd, data)
        except BlockingIOError:
            n = 0
        except OSError as exc:
            if exc.errno not in (errno.EIO, errno.EAGAIN):
                raise
            n = 0
        self.bytes_written += n
        self.bytes_dropped += len(data) - n
        return n

    def read(self) -> bytes:
        """Whatever the host has sent (b"" if nothing)."""
        if self.master_fd is None:
            return b""
        try:
            return os.read(self.master_fd, 4096)
        except (BlockingIOError, OSError):
            return b""

    def close(self) -> None:
        self.unplug()
