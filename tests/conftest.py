"""The end-to-end tests run in real time: the emulator, the daemon and a subscriber, each a
process, share the host's two cores. On a shared host a stretch of stolen CPU shows up as
late stamps, samples Zenoh dropped, or a shorter window, which fail their figures' asserts
(the same tests passed in 10 min on this host, and failed six of fifteen in a run where the
host had slowed by a third). A test marked `e2e` is run again, up to twice, when it fails on
an assert or a time-out: a wrong result fails every run."""

from __future__ import annotations

import pytest

REAL_TIME_RERUNS = 2


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.get_closest_marker("e2e") is not None:
            item.add_marker(
                pytest.mark.flaky(
                    reruns=REAL_TIME_RERUNS, only_rerun=["AssertionError", "TimeoutError"]
                )
            )
