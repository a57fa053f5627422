"""Running a blocking call off the event loop, in a daemon thread, under a timeout.

Zenoh calls that can block (open, declarations, close) must not run on the
loop; asyncio's default executor would do, but its threads are joined at
exit, so a Zenoh close that hangs (zenoh-python#434) would hang the process
after the time-out had already been reported. A daemon thread per call
cannot: the process exits whatever it is still doing.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


async def in_thread(fn: Callable[[], T], timeout_s: float, name: str = "hybridd-zenoh") -> T:
    """`fn()` in a new daemon thread; TimeoutError if it takes longer than `timeout_s`."""
    loop = asyncio.get_running_loop()
    fut: asyncio.Future[T] = loop.create_future()

    def settle(ok: bool, value: object) -> None:
        if fut.done():
            return
        if ok:
            fut.set_result(value)  # type: ignore[arg-type]
        else:
            fut.set_exception(value)  # type: ignore[arg-type]

    def target() -> None:
        try:
            value: object = fn()
            ok = True
        except BaseException as exc:  # handed to the awaiting coroutine
            value, ok = exc, False
        with contextlib.suppress(RuntimeError):  # the loop closed while we ran
            loop.call_soon_threadsafe(settle, ok, value)

    threading.Thread(target=target, name=name, daemon=True).start()
    return await asyncio.wait_for(asyncio.shield(fut), timeout_s)
