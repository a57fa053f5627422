"""A wildcard advanced subscriber gets every pose the daemon's publishers put back to back.

Without sample-miss detection on the publishers, zenoh-ext's AdvancedSubscriber orders
and de-duplicates samples per source session by their time stamps, and a subscriber on
`hybridd/**/pose` lost some of the poses that sibling publishers of one session put in
quick succession (several objects' records read together, a fixture's pose and its
camera's), history and live alike. `hybridd echo` subscribes that way. A plain
subscriber beside it is the control for the live poses (an express put may be dropped
under congestion, by design, and then neither sees it). Real sessions on loopback, in one
process.
"""

from __future__ import annotations

import asyncio
import threading
import time

import zenoh
import zenoh.ext as zext
from e2e_helpers import free_tcp_port, loopback_session

from hybridd.output.keys import Keys
from hybridd.output.publisher import ZenohOutput
from hybridd.output.zenoh_config import loopback_peer

COMPONENTS = [("worker1", "head"), ("worker1", "left_hand"), ("worker2", "head")]
ROUNDS = 20


def test_a_wildcard_advanced_subscriber_misses_no_pose():
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    conf = loopback_peer(endpoint)
    conf.insert_json5("connect/endpoints", "[]")
    conf.insert_json5("listen/endpoints", f'["{endpoint}"]')
    conf.insert_json5("timestamping/enabled", "true")
    keys = Keys("hybridd", "shopfloor")
    out = ZenohOutput(keys, COMPONENTS, "json", True, conf)
    got: list[bytes] = []  # the advanced subscriber's
    plain: list[bytes] = []  # the control's
    lock = threading.Lock()

    def on_sample(s: zenoh.Sample) -> None:
        with lock:
            got.append(s.payload.to_bytes())

    def on_plain(s: zenoh.Sample) -> None:
        with lock:
            plain.append(s.payload.to_bytes())

    async def main() -> None:
        await out.open()
        try:
            for o, c in COMPONENTS:  # history: one pose each before the subscriber joins
                out.put_pose(o, c, f"h-{o}-{c}".encode())
            sub_session = loopback_session(endpoint)
            try:
                sub = zext.declare_advanced_subscriber(
                    sub_session,
                    "hybridd/**/pose",
                    on_sample,
                    history=zext.HistoryConfig(detect_late_publishers=True, max_samples=1),
                )
                control = sub_session.declare_subscriber("hybridd/**/pose", on_plain)
                t0 = time.monotonic()
                while time.monotonic() - t0 < 10.0:
                    with lock:
                        if len(got) >= len(COMPONENTS):
                            break
                    await asyncio.sleep(0.01)
                for k in range(ROUNDS):  # live: every component's pose back to back
                    for o, c in COMPONENTS:
                        out.put_pose(o, c, f"{k}-{o}-{c}".encode())
                    await asyncio.sleep(0.005)
                want = len(COMPONENTS) * (ROUNDS + 1)
                t0 = time.monotonic()
                while time.monotonic() - t0 < 5.0:
                    with lock:
                        if len(got) >= want:
                            break
                    await asyncio.sleep(0.01)
                sub.undeclare()
                control.undeclare()
            finally:
                sub_session.close()
        finally:
            await out.close(2.0)

    asyncio.run(main())
    payloads = {p.decode() for p in got}
    history = {f"h-{o}-{c}" for o, c in COMPONENTS}
    live = {f"{k}-{o}-{c}" for k in range(ROUNDS) for o, c in COMPONENTS}
    seen_live = {p.decode() for p in plain} & live
    assert history <= payloads, sorted(history - payloads)
    assert len(seen_live) >= 0.8 * len(live)  # the control saw the live poses
    assert seen_live <= payloads, sorted(seen_live - payloads)[:10]
