"""The garbage collector's start-up heap frozen, and its pauses counted for the status."""

from __future__ import annotations

import gc

from hybridd.daemon.gc_pauses import GcPauses, freeze_startup_heap


def test_freezing_takes_the_start_up_heap_out_of_full_collections():
    try:
        frozen = freeze_startup_heap()
        assert frozen == gc.get_freeze_count() > 1000
        tracked = len(gc.get_objects())
        # a frozen object is no longer one the collector traverses
        assert tracked < frozen
    finally:
        gc.unfreeze()


def test_pauses_are_counted_and_reset_by_each_sample():
    pauses = GcPauses()
    pauses.start()
    try:
        pauses.start()  # twice: one callback
        assert gc.callbacks.count(pauses._callback) == 1
        gc.collect()
        gc.collect(0)
        got = pauses.sample()
        assert got["gc_collections"] >= 2
        assert got["gc_max_pause_ms"] > 0.0
        assert pauses.sample() == {"gc_collections": 0, "gc_max_pause_ms": 0.0}
    finally:
        pauses.stop()
    assert pauses._callback not in gc.callbacks
    gc.collect()
    assert pauses.sample()["gc_collections"] == 0
