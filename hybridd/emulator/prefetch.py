"""Blocks of emulated readings computed ahead of time, off the event loop.

Sampling the body model costs a few milliseconds per call whatever the block
size, so the real-time emulator samples in blocks; computing the next block
in a worker thread while the current one is consumed keeps those
milliseconds off the device timing (a stall would show up as arrival jitter
the real device does not have). Offline runs pass no executor and compute
synchronously, which keeps them deterministic.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Executor, Future
from typing import Generic, TypeVar

B = TypeVar("B")


class BlockCache(Generic[B]):
    """Readings for consecutive indices k, `size` at a time: `compute(k0)` gives k0..k0+size-1."""

    def __init__(self, compute: Callable[[int], B], size: int, executor: Executor | None) -> None:
        self._compute = compute
        self.size = size
        self._executor = executor
        self._k0: int | None = None
        self._block: B | None = None
        self._next: tuple[int, Future[B]] | None = None

    def clear(self) -> None:
        """Forget every block (the schedule changed); a pending computation is dropped."""
        if self._next is not None:
            self._next[1].cancel()
        self._k0, self._block, self._next = None, None, None

    def get(self, k: int) -> tuple[B, int]:
        """The block holding index k, and k's position in it."""
        if self._k0 is None or not self._k0 <= k < self._k0 + self.size:
            if self._next is not None and self._next[0] == k:
                self._block = self._next[1].result()
            else:
                if self._next is not None:
                    self._next[1].cancel()
                self._block = self._compute(k)
            self._k0, self._next = k, None
        i = k - self._k0
        if self._executor is not None and self._next is None and i >= self.size // 2:
            k_next = self._k0 + self.size
            self._next = (k_next, self._executor.submit(self._compute, k_next))
        assert self._block is not None
        return self._block, i
