"""Latency: the last byte of a magnetic record on the pty -> its pose at a subscriber.

Three processes, all real: this one runs the emulated devices on
pseudo-terminals (`ShopFloor`, as `hybridd simulate` does); `hybridd run`
(the daemon, a Zenoh peer on tcp/127.0.0.1) reads the ptys; a child process
subscribes to the hand poses and stamps their arrival. The subscriber has a
process (and an interpreter lock) of its own: sharing this one's, its
callbacks waited for the emulator's Python, which put milliseconds into the
p99 of "Zenoh" that were the benchmark's own (measured side by side: p99
3.0-3.4 ms in the emulator's process). The magnetic link's writes are timed here as
they happen (the emulator schedules a record for when its last byte leaves
the line; its event loop writes it up to a timer tick later, which is not
the daemon's latency). Each hand pose comes from exactly one hand record: it
is matched to the record of its receiver measured nearest its `t_mono_ns`,
and that record to the first write at or after its scheduled time.

    end to end  = arrival at the subscriber (monotonic) - the record's write (monotonic)
    Zenoh       = arrival (realtime) - the sample's Zenoh timestamp (realtime, taken
                  by the daemon's put): a plain put -> receive between the same two
                  processes, for the same samples, in the same run
    hybridd     = end to end - Zenoh: pty read, decode, clock mapping, estimator,
                  payload, the event loop

`--realtime daemon` runs the daemon with the round-robin real-time policy
(SCHED_RR, priority 10), as systemd/hybridd.service.d/realtime.conf has
systemd run it; `--realtime both` (or plain `--realtime`) the subscriber
too, as a real-time consumer (a robot's controller) would run: on this
shared 2-core machine most of the p99 is otherwise a woken thread waiting
for a time slice behind the emulator and each other.

Goals (issue 5): hybridd's added latency <= 0.2 ms p50 and 0.5 ms p99; end to end
<= 1 ms p99. The last line is a one-line summary.

    .venv/bin/python bench/latency.py [--seconds 10] [--encoding json|binary]
                                      [--realtime [daemon|both]]
"""

from __future__ import annotations

import argparse
import asyncio
import bisect
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import uvloop

from hybridd.config.emulated import emulated_config
from hybridd.config.toml_out import dumps
from hybridd.emulator.shopfloor import ShopFloor, ShopFloorOptions
from hybridd.emulator.truth import read_truth
from hybridd.output.keys import split_pose_key
from hybridd.output.payload import decode

HANDS = {"left_hand": 2, "right_hand": 3}

# the subscriber, a process of its own: "clear" empties what it holds, "count" says how
# many it holds, "dump" prints them (one JSON line each: arrival monotonic and realtime ns,
# the sample's Zenoh timestamp ns, key, payload hex) then "end"
SUBSCRIBER = r"""
import json, sys, threading, time, zenoh
from hybridd.output.zenoh_config import loopback_peer
s = zenoh.open(loopback_peer(sys.argv[1]))
got = []
lock = threading.Lock()
def on(sample):
    t_mono, t_real = time.monotonic_ns(), time.time_ns()
    ts = sample.timestamp.get_time_as_ntp64().as_nanos() if sample.timestamp is not None else 0
    with lock:
        got.append((t_mono, t_real, ts, str(sample.key_expr), sample.payload.to_bytes()))
subs = [s.declare_subscriber(k, on) for k in sys.argv[2:]]
print("ready", flush=True)
for line in sys.stdin:
    cmd = line.strip()
    if cmd == "clear":
        with lock:
            got.clear()
        print("ok", flush=True)
    elif cmd == "count":
        with lock:
            print(len(got), flush=True)
    elif cmd == "dump":
        for sub in subs:
            sub.undeclare()
        with lock:
            rows = list(got)
        for m, r, ts, k, p in rows:
            print(json.dumps([m, r, ts, k, p.hex()]))
        print("end", flush=True)
        break
s.close()
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


REALTIME_PRIORITY = 10  # the systemd drop-in's CPUSchedulingPriority
# sets the policy, then becomes the command it was given (no preexec_fn in a threaded parent)
_REALTIME_EXEC = (
    "import os, sys; "
    f"os.sched_setscheduler(0, os.SCHED_RR, os.sched_param({REALTIME_PRIORITY})); "
    "os.execv(sys.executable, [sys.executable, *sys.argv[1:]])"
)


def realtime(argv: list[str], on: bool) -> list[str]:
    """A Python command line (argv[0] the interpreter) run at SCHED_RR if `on`."""
    return [argv[0], "-c", _REALTIME_EXEC, *argv[1:]] if on else argv


def pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if len(a) else float("nan")


async def measure(args: argparse.Namespace, tmp: Path) -> tuple[list, list[int], dict]:
    """Run devices + daemon + subscriber; the samples, the magnetic write times, the truth."""
    opts = ShopFloorOptions(seconds=args.seconds + 30, seed=11, directory=tmp / "sim")
    samples: list[tuple[int, int, int, bytes, str]] = []  # mono, real, Zenoh ts ns, payload, key
    writes: list[int] = []
    async with ShopFloor(opts) as floor:
        link = floor.links["magnetic"]
        plain_write = link.write

        def timed_write(data: bytes) -> int:
            n = plain_write(data)
            writes.append(time.monotonic_ns())
            return n

        link.write = timed_write  # type: ignore[method-assign]
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        cfg = tmp / "hybridd.toml"
        doc = emulated_config(floor.ports, listen=[endpoint], encoding=args.encoding)
        doc["output"]["express"] = args.express
        cfg.write_text(dumps(doc))
        daemon = await asyncio.create_subprocess_exec(
            *realtime([sys.executable, "-m", "hybridd", "run", "--config", str(cfg)],
                      args.realtime in ("daemon", "both")),
            stderr=open(tmp / "daemon.log", "wb"),  # noqa: SIM115
        )  # fmt: skip

        keys = [f"hybridd/shopfloor/worker1/{h}/pose" for h in HANDS]
        sub = subprocess.Popen(
            realtime([sys.executable, "-c", SUBSCRIBER, endpoint, *keys], args.realtime == "both"),
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert sub.stdin is not None and sub.stdout is not None

        def ask(cmd: str) -> str:
            assert sub.stdin is not None and sub.stdout is not None
            sub.stdin.write(cmd + "\n")
            sub.stdin.flush()
            return sub.stdout.readline().strip()

        try:
            if sub.stdout.readline().strip() != "ready":
                raise SystemExit("the subscriber did not start")
            t_wait = time.monotonic() + 60
            while int(ask("count")) == 0 and time.monotonic() < t_wait:  # devices, daemon start
                await asyncio.sleep(0.05)
            if int(ask("count")) == 0:
                raise SystemExit("no poses arrived within 60 s")
            await asyncio.sleep(1.0)  # the clock mappings settle before measuring
            ask("clear")
            await asyncio.sleep(args.seconds)  # the measurement window
            sub.stdin.write("dump\n")
            sub.stdin.flush()
            for line in sub.stdout:
                if line.strip() == "end":
                    break
                m, r, ts, k, hexed = json.loads(line)
                samples.append((m, r, ts, bytes.fromhex(hexed), k))
        finally:
            if sub.poll() is None:
                sub.kill()
            sub.wait(10)
            daemon.send_signal(signal.SIGTERM)
            await daemon.wait()
    return samples, writes, read_truth(floor.truth_path)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="measurement window")
    ap.add_argument("--encoding", choices=["json", "binary"], default="json")
    ap.add_argument(
        "--express",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="[output] express: each put sent at once (default), or batched by Zenoh",
    )
    ap.add_argument(
        "--realtime",
        nargs="?",
        const="both",
        default="none",
        choices=["none", "daemon", "both"],
        help=f"SCHED_RR {REALTIME_PRIORITY} for the daemon (as the systemd drop-in runs it) or "
        "for the daemon and the subscriber (plain --realtime); needs root or CAP_SYS_NICE",
    )
    args = ap.parse_args()
    if args.realtime != "none":
        try:  # fail here, clearly, rather than in a child
            os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(REALTIME_PRIORITY))
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except PermissionError:
            raise SystemExit("--realtime needs root or CAP_SYS_NICE") from None
    tmp = Path(tempfile.mkdtemp(prefix="hybridd-latency-"))
    samples, writes, truth = uvloop.run(measure(args, tmp))

    records: dict[int, tuple[list[int], list[int]]] = {a: ([], []) for a in HANDS.values()}
    for e in truth:
        if e["type"] == "magnetic" and e["address"] in records:
            records[e["address"]][0].append(e["t_ns"])
            records[e["address"]][1].append(e["t_write_ns"])
    e2e, zen, late, unmatched = [], [], [], 0
    for t_mono, t_real, ts, payload, key in samples:
        parts = split_pose_key(key)
        assert parts is not None
        m = decode(payload, key)
        t_meas, t_sched = records[HANDS[parts[2]]]
        i = bisect.bisect_left(t_meas, m.t_mono_ns)
        cands = [j for j in (i - 1, i) if 0 <= j < len(t_meas)]
        j = min(cands, key=lambda k: abs(t_meas[k] - m.t_mono_ns)) if cands else None
        if j is None or abs(t_meas[j] - m.t_mono_ns) > 5_000_000:  # measured 5 ms away: not it
            unmatched += 1
            continue
        w = bisect.bisect_left(writes, t_sched[j])
        if w == len(writes) or writes[w] - t_sched[j] > 4_000_000:
            unmatched += 1
            continue
        e2e.append((t_mono - writes[w]) / 1e6)
        zen.append((t_real - ts) / 1e6 if ts else np.nan)
        late.append((writes[w] - t_sched[j]) / 1e6)
    e2e_a, zen_a = np.array(e2e), np.array(zen)
    added = e2e_a - zen_a
    print(f"samples: {len(samples)} hand poses in {args.seconds:g} s, matched {len(e2e)}, "
          f"unmatched {unmatched}, encoding {args.encoding}, Python {sys.version.split()[0]}, "
          f"cores {os.cpu_count()}, "
          f"SCHED_RR for: {args.realtime}")  # fmt: skip
    print(f"{'ms':>30} {'p50':>8} {'p90':>8} {'p99':>8} {'max':>8}")
    for name, a in (("end to end (pty write -> sub)", e2e_a), ("Zenoh put -> receive", zen_a),
                    ("hybridd added", added),
                    ("(emulator: write after sched.)", np.array(late))):  # fmt: skip
        print(f"{name:>30} {pct(a, 50):8.3f} {pct(a, 90):8.3f} {pct(a, 99):8.3f} "
              f"{np.nanmax(a) if len(a) else float('nan'):8.3f}")  # fmt: skip
    ok_added = pct(added, 50) <= 0.2 and pct(added, 99) <= 0.5
    ok_e2e = pct(e2e_a, 99) <= 1.0
    print(
        f"summary (real-time scheduling for: {args.realtime}): end-to-end p50 "
        f"{pct(e2e_a, 50):.3f} ms p99 {pct(e2e_a, 99):.3f} ms "
        f"(goal p99 <= 1 ms: {'met' if ok_e2e else 'NOT met'}); hybridd added p50 "
        f"{pct(added, 50):.3f} ms p99 {pct(added, 99):.3f} ms (goal 0.2/0.5 ms: "
        f"{'met' if ok_added else 'NOT met'}); Zenoh alone p50 {pct(zen_a, 50):.3f} ms "
        f"p99 {pct(zen_a, 99):.3f} ms"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
