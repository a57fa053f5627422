"""Python's cyclic garbage collector, kept from stalling the event loop, and its pauses timed.

After start-up the process holds some 110 thousand long-lived objects
(numpy, scipy, numba, Zenoh, pydantic and the configuration). Every
oldest-generation collection traverses them all: about 35 ms on the
shop-floor PC, during which no record is read and no pose is published.
Such collections are rare (the hot path allocates few objects the collector
tracks: a 60 s replay of one worker triggers 35 young collections, 3 middle
ones and no full one), so they touch the latency's far tail over hours, not
its p99 over seconds; but each one is a 35 ms hole. `freeze_startup_heap` moves them
into the collector's permanent generation once start-up is done (the
documented use of `gc.freeze`), so a collection only looks at what the
running daemon allocated since. The collector stays on: the running
daemon's own garbage is freed by reference counting and has no cycles to
speak of, but a cycle among objects made after start-up must not leak. A
frozen object is never collected, even once it is garbage: the start-up
heap is the configuration, the modules and the sessions, kept for the
process's life.

`GcPauses` times every collection through `gc.callbacks`, for the status
document: collections and the longest pause since the previous look.
"""

from __future__ import annotations

import gc
import time


def freeze_startup_heap() -> int:
    """Collect once, then move every object alive into the permanent generation; returns
    how many objects were frozen."""
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()


class GcPauses:
    """Counts collections and keeps the longest pause, from `start` until `stop`."""

    def __init__(self) -> None:
        self._t0_ns = 0
        self.collections = 0
        self.max_pause_ms = 0.0

    def start(self) -> None:
        if self._callback not in gc.callbacks:
            gc.callbacks.append(self._callback)

    def stop(self) -> None:
        if self._callback in gc.callbacks:
            gc.callbacks.remove(self._callback)

    def sample(self) -> dict[str, float]:
        """Collections and the longest pause (ms) since the previous sample."""
        out = {"gc_collections": self.collections, "gc_max_pause_ms": round(self.max_pause_ms, 3)}
        self.collections = 0
        self.max_pause_ms = 0.0
        return out

    def _callback(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._t0_ns = time.perf_counter_ns()
            return
        self.collections += 1
        self.max_pause_ms = max(self.max_pause_ms, (time.perf_counter_ns() - self._t0_ns) / 1e6)
