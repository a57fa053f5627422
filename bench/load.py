"""Load: N tracked objects x R receivers at full rate through the daemon's pipeline.

What runs, in this process, as in `hybridd run`: per object a production
LBT-1 and Ascension decoder, the tracker (one estimator per object), the
bounded pose queue, the publisher task and a real Zenoh session with one
declared advanced publisher per component; a subscriber in a child process
counts what arrives. The records come from an emulated session captured in
virtual time (`hybridd.emulator.offline`, R receivers, every byte on the
real wire format), replayed for each object with its own phase and paced in
real time on the event loop. The estimator's kernels are loaded (or
compiled) first, as the daemon does. What does not run: the pseudo-terminals
and the serial transport (one per port in the daemon; bench/latency.py
measures that path), the status task.

Figures: records/s fed, poses/s published, the process's CPU (percent of
one core: the loop thread and Zenoh's threads, and apart, the loop thread's
own and the estimator's share of it), how late the replay fell
behind its schedule, queue drops, samples received by the subscriber, and
resident memory at start and end (run --seconds 600 for the 10-minute
flatness check). Goal (issue 5): 50 objects x 6 receivers (~12k records/s)
on one core at <= 70 % CPU, nothing dropped. The last line is a summary.

    .venv/bin/python bench/load.py [--objects 50] [--receivers 6] [--seconds 20]
"""

from __future__ import annotations

import argparse
import asyncio
import heapq
import json
import resource
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import uvloop

from hybridd.config.emulated import emulated_config
from hybridd.config.model import HybriddConfig
from hybridd.config.specs import magnetic_port_id, plan
from hybridd.daemon.pipeline import ComponentState, PosePipeline
from hybridd.daemon.publisher import PosePublisher
from hybridd.drivers import DriverOptions, make_driver
from hybridd.emulator.offline import capture
from hybridd.emulator.shopfloor import ShopFloorOptions
from hybridd.fusion.kernels import warm_up
from hybridd.fusion.tracker import Tracker
from hybridd.output.keys import Keys
from hybridd.output.publisher import ZenohOutput
from hybridd.output.utc import UtcClock
from hybridd.output.zenoh_config import zenoh_config
from hybridd.records import LaserCycle, MagneticRecord

SUBSCRIBER = r"""
import sys, threading, zenoh
from hybridd.output.zenoh_config import loopback_peer
s = zenoh.open(loopback_peer(sys.argv[1]))
n = [0]
lock = threading.Lock()
def on(sample):
    with lock:
        n[0] += 1
sub = s.declare_subscriber(sys.argv[2], on)
print("ready", flush=True)
sys.stdin.readline()
sub.undeclare()
print(n[0], flush=True)
s.close()
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rss_slope(samples: list[tuple[float, float]]) -> float:
    """MiB per minute, least squares over the samples of the run's second half (NaN if few)."""
    if len(samples) < 4:
        return float("nan")
    t, m = np.array(samples[len(samples) // 2 :]).T
    return float(np.polyfit(t, m, 1)[0] * 60) if len(t) >= 2 else float("nan")


def rss_mib() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * resource.getpagesize() / 2**20


def site_config(
    n_objects: int, receivers: int, endpoint: str, tx_queue_size: int | None = None
) -> HybriddConfig:
    """N copies of the emulated worker, each with its own laser (its own PTs)."""
    one = emulated_config({"laser": "bench", "magnetic": "bench"}, receivers=receivers,
                          listen=[endpoint], site="load")  # fmt: skip
    lasers, objects = [], []
    for k in range(n_objects):
        laser = dict(one["laser"][0], name=f"laser{k}", port=f"bench://laser{k}")
        obj = json.loads(json.dumps(one["object"][0]))
        obj["name"] = f"worker{k}"
        obj["lasers"] = [f"laser{k}"]
        obj["magnetic"]["port"] = f"bench://magnetic{k}"
        lasers.append(laser)
        objects.append(obj)
    zenoh = dict(one["zenoh"], **({"tx_queue_size": tx_queue_size} if tx_queue_size else {}))
    return HybriddConfig.model_validate({**one, "zenoh": zenoh, "laser": lasers, "object": objects})


async def run(args: argparse.Namespace) -> dict[str, float]:
    # as the daemon does before it opens its ports: without it, a run after the kernel
    # cache was invalidated spends its first 20 s compiling and stops as saturated
    print(f"estimator kernels ready in {warm_up():.1f} s")
    t_cap = time.monotonic()
    addresses = tuple(range(1, args.receivers + 1))
    options = {
        "laser": DriverOptions("lbt1"),
        "magnetic": DriverOptions("ascension", addresses=addresses, settle_s=0.0),
    }
    drivers = {k: make_driver(o) for k, o in options.items()}
    cap = capture(
        ShopFloorOptions(seconds=args.seconds + 2.0, seed=5, receivers=args.receivers),
        {k: d.startup for k, d in drivers.items()},
        {k: d.decoder for k, d in drivers.items()},
        poses=False,
    )
    print(f"captured {args.seconds + 2:g} s of one worker in {time.monotonic() - t_cap:.1f} s")

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = site_config(args.objects, args.receivers, endpoint, args.tx_queue_size)
    p = plan(cfg, Path("."))
    tracker = Tracker(p.lasers, p.objects)
    pipeline = PosePipeline(tracker, cfg.output.queue_size)
    components = {
        (o.name, c): ComponentState()
        for o in cfg.object
        for c in [o.fixture.component, *(x.name for x in o.component)]
    }
    keys = Keys(cfg.zenoh.key_prefix, cfg.site.name)
    z_conf = zenoh_config(cfg.zenoh, Path("."))
    output = ZenohOutput(keys, list(components), args.encoding, args.express, z_conf)
    await output.open()
    sub = subprocess.Popen(
        [sys.executable, "-c", SUBSCRIBER, endpoint, f"{keys.base}/**"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert sub.stdout is not None and sub.stdin is not None
    assert sub.stdout.readline().strip() == "ready"
    await asyncio.sleep(1.0)  # the subscriber's declaration reaches the publishers
    publisher = PosePublisher(
        pipeline, output, components, cfg.site.name, args.encoding, UtcClock()
    )
    pub_task = asyncio.create_task(publisher.run())

    # every object replays the capture with its own phase and its own decoders
    rng = np.random.default_rng(1)
    streams = []
    decoders = {}
    for k in range(args.objects):
        phase_ns = int(rng.uniform(0, 1e9))
        for name, port_id in (("laser", f"laser{k}"), ("magnetic", magnetic_port_id(f"worker{k}"))):
            decoders[port_id] = make_driver(options[name]).decoder
            streams.append([(t + phase_ns, port_id, data) for t, data in cap.chunks[name]])
    t0_cap = min(s[0][0] for s in streams if s)
    merged = heapq.merge(*streams)
    loop_t0 = time.monotonic_ns()
    end_ns = int(args.seconds * 1e9)
    fed = 0
    max_late_ns = 0
    saturated = False
    tracker_ns = [0]
    on_record = tracker.on_record

    def timed_on_record(*a, **kw):  # how much of the CPU the estimator takes
        t = time.perf_counter_ns()
        try:
            return on_record(*a, **kw)
        finally:
            tracker_ns[0] += time.perf_counter_ns() - t

    tracker.on_record = timed_on_record  # type: ignore[method-assign]
    cpu0, wall0, rss0 = time.process_time(), time.monotonic(), rss_mib()
    loop_cpu0 = time.thread_time()
    rss_samples: list[tuple[float, float]] = [(0.0, rss0)]  # (s, MiB) every 10 s
    for t_cap_ns, port_id, data in merged:
        due = t_cap_ns - t0_cap
        if due > end_ns:
            break
        now = time.monotonic_ns() - loop_t0
        if now - rss_samples[-1][0] * 1e9 >= 10e9:
            rss_samples.append((now / 1e9, rss_mib()))
        if due > now + 500_000:
            await asyncio.sleep((due - now) / 1e9)
        else:
            max_late_ns = max(max_late_ns, now - due)
            if now - due > 2e9:  # cannot keep up: stop rather than measure a backlog
                saturated = True
                break
            await asyncio.sleep(0)  # the publisher runs between chunks, as between callbacks
        dec = decoders[port_id]
        dec.receive_data(data, t_cap_ns)
        for rec in dec.drain():
            if isinstance(rec, LaserCycle | MagneticRecord):
                pipeline.on_record(port_id, rec, dec.counters.discarded_bytes)
                fed += 1
    await asyncio.sleep(1.0)  # the last poses leave and arrive
    wall = time.monotonic() - wall0 - 1.0
    cpu = time.process_time() - cpu0
    loop_cpu = time.thread_time() - loop_cpu0
    rss1 = rss_mib()
    pub_task.cancel()
    sub.stdin.write("\n")
    sub.stdin.flush()
    received = int(sub.stdout.readline())
    sub.wait(10)
    await output.close(2.0)
    return {
        "objects": args.objects,
        "receivers": args.receivers,
        "seconds": wall,
        "records_s": fed / wall,
        "poses_s": output.stats.published / wall,
        "published": output.stats.published,
        "received": received,
        "dropped": pipeline.stats.dropped,
        "put_errors": output.stats.put_errors,
        "tracker_errors": pipeline.tracker_errors,
        "cpu_pct": 100 * cpu / wall,
        # the event loop's thread; the rest of cpu_pct is Zenoh's threads
        "loop_thread_pct": 100 * loop_cpu / wall,
        "tracker_pct": 100 * tracker_ns[0] / 1e9 / wall,
        "saturated": saturated,
        "max_late_ms": max_late_ns / 1e6,
        "rss_start_mib": rss0,
        "rss_end_mib": rss1,
        # growth over the second half of the run, after the start-up allocations
        "rss_growth_mib_per_min": rss_slope(rss_samples),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", type=int, default=50)
    ap.add_argument("--receivers", type=int, default=6, help="per object, reference included")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--encoding", choices=["json", "binary"], default="json")
    ap.add_argument(
        "--express",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="[output] express: each put sent at once (default), or batched by Zenoh",
    )
    ap.add_argument(
        "--tx-queue-size",
        type=int,
        default=None,
        help="[zenoh] tx_queue_size: batches in Zenoh's transmission queue (unset: Zenoh's, 2)",
    )
    args = ap.parse_args()
    r = uvloop.run(run(args))
    for k, v in r.items():
        print(f"{k:>16}: {v:.3f}" if isinstance(v, float) else f"{k:>16}: {v}")
    lost = r["published"] - r["received"]
    ok = r["cpu_pct"] <= 70 and r["dropped"] == 0 and lost == 0 and not r["saturated"]
    full = r["objects"] >= 50 and r["receivers"] >= 6  # the goal's load, or more
    if full:
        verdict = "met" if ok else "NOT met"
    else:
        verdict = "this load within it" if ok else "this load NOT within it"
    g = r["rss_growth_mib_per_min"]
    growth = (
        f"{g:+.2f} MiB/min in the second half"
        if np.isfinite(g)
        else "growth: run 40 s or more to measure it"
    )
    print(
        f"summary: {r['objects']} objects x {r['receivers']} receivers: "
        f"{r['records_s']:.0f} records/s -> {r['poses_s']:.0f} poses/s at {r['cpu_pct']:.0f} % "
        f"of one core ({r['loop_thread_pct']:.0f} % on the loop thread, {r['tracker_pct']:.0f} % "
        f"in the estimator), {r['dropped']} dropped in "
        f"the queue, {lost} not received, "
        + ("could NOT keep up (stopped 2 s behind), " if r["saturated"] else "")
        + f"replay late by up to {r['max_late_ms']:.1f} ms, RSS {r['rss_start_mib']:.0f} -> "
        f"{r['rss_end_mib']:.0f} MiB ({growth}) (goal 50 x 6 at <= 70 %, no loss: {verdict})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
