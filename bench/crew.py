"""A crew, live: many sensors at once, on pseudo-terminals, all real.

The ideal tracker (the second seed paper) tracks 30 sensors at once. This
runs `hybridd simulate --workers W --receivers R` (a laser controller
reporting 3 W PTs, W magnetic trackers of R receivers each) and `hybridd run
--record` on its ports, each in its own process, and a Zenoh subscriber
here; once every component's poses arrive, it measures for `--seconds`:

- per component, the rate of poses at the subscriber (Hz);
- records lost: what each emulated device sent in the window (its truth)
  against what the daemon decoded (its capture);
- the daemon's CPU (user + system, /proc) as a share of one core;
- the accuracy (`hybridd evaluate` on the capture, against each worker's
  truth): head and hands, RMS and median, with the laser (partial
  occlusions included) and over everything;
- records the estimator had to drop as too late (older than its 250 ms
  history when they arrived: a stalled writer; from a replay of the capture,
  which gives the live poses bit for bit).

The figures are what a site with W workers gets from one PC; the daemon
shares the 2-core machine with the emulator, whose Python is the heavier:
its stalls (a port's writes held up behind the sampling of 24 receivers'
readings) show as late records and as bursts in the RMS, which the medians
do not follow.

    .venv/bin/python bench/crew.py [--workers 4] [--receivers 6] [--seconds 30]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import zenoh

from hybridd.config.emulated import emulated_config
from hybridd.config.toml_out import dumps
from hybridd.fusion.tracker import Tracker
from hybridd.output.keys import split_pose_key
from hybridd.output.zenoh_config import loopback_peer
from hybridd.recording.capture import plan_of, read_capture, record_from_json


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cpu_s(pid: int) -> float:
    """A process's user + system CPU time so far, s."""
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Counts:
    """Poses per (object, component) at the subscriber, from the callbacks' thread."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.n: Counter[tuple[str, str]] = Counter()

    def on(self, sample: zenoh.Sample) -> None:
        parts = split_pose_key(str(sample.key_expr))
        if parts is not None:
            with self.lock:
                self.n[(parts[1], parts[2])] += 1

    def snapshot(self) -> Counter[tuple[str, str]]:
        with self.lock:
            return Counter(self.n)


def wait_for(what: str, predicate, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise SystemExit(f"timed out waiting for {what}")
        time.sleep(0.1)


def records_in(capture: Path, t0_ns: int, t1_ns: int) -> Counter[str]:
    """Records the daemon decoded per port, received in [t0_ns, t1_ns)."""
    n: Counter[str] = Counter()
    with open(capture) as fh:
        for line in fh:
            d = json.loads(line)
            if d["type"] in ("laser", "magnetic") and t0_ns <= d["t_rx_ns"] < t1_ns:
                n[d["port"]] += 1
    return n


def sent_in(truth: Path, t0_ns: int, t1_ns: int) -> Counter[str]:
    """Records each emulated device sent whole (not corrupted), last byte in [t0_ns, t1_ns)."""
    n: Counter[str] = Counter()
    with open(truth) as fh:
        for line in fh:
            d = json.loads(line)
            whole = d["type"] in ("laser", "magnetic") and not d.get("corrupted")
            if whole and t0_ns <= d["t_write_ns"] < t1_ns:
                n[d["device"]] += 1
    return n


def laser_medians(capture: Path, truth: Path) -> dict[tuple[str, str], float]:
    """Each component's median position error (mm) over its poses with the laser."""
    with tempfile.NamedTemporaryFile(suffix=".jsonl") as errors:
        subprocess.run(
            [sys.executable, "-m", "hybridd", "evaluate", str(capture), "--truth", str(truth),
             "--errors", errors.name], capture_output=True, check=True, timeout=600,
        )  # fmt: skip
        err: dict[tuple[str, str], list[float]] = {}
        with open(errors.name) as fh:
            for line in fh:
                d = json.loads(line)
                if d["group"] == "laser":
                    err.setdefault((d["object"], d["component"]), []).append(d["pos_err_mm"])
    return {k: float(np.median(v)) for k, v in err.items()}


def late_records(capture: Path) -> int:
    """Observations the estimators dropped as older than their history, replaying `capture`
    (its poses are the live ones, bit for bit)."""
    header, events = read_capture(capture)
    _, site = plan_of(header, str(capture))
    tracker = Tracker(site.lasers, site.objects)
    for d in events:
        if d["type"] in ("laser", "magnetic"):
            tracker.on_record(d["port"], record_from_json(d), maybe_lost=d.get("lost", False))
    return sum(est.stats.too_late for est in tracker.estimators.values())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=4, help="1-4 (default 4)")
    ap.add_argument("--receivers", type=int, default=6, help="per worker (default 6)")
    ap.add_argument("--seconds", type=float, default=30.0, help="measurement window")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="hybridd-crew-"))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    hy = [sys.executable, "-m", "hybridd"]
    sim = subprocess.Popen(
        [*hy, "simulate", "--dir", str(tmp / "sim"), "--seconds", str(args.seconds + 120),
         "--workers", str(args.workers), "--receivers", str(args.receivers)],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    info = json.loads(sim.stdout.readline())
    cfg = tmp / "hybridd.toml"
    doc = emulated_config(info["ports"], receivers=args.receivers, listen=[endpoint], site="crew")
    cfg.write_text(dumps(doc))
    capture = tmp / "capture.jsonl"
    log = open(tmp / "daemon.log", "w")  # noqa: SIM115 (open for the daemon's lifetime)
    daemon = subprocess.Popen(
        [*hy, "run", "--config", str(cfg), "--record", str(capture)], stdout=log, stderr=log
    )
    counts = Counts()
    session = zenoh.open(loopback_peer(endpoint))
    sub = session.declare_subscriber("hybridd/crew/*/*/pose", counts.on)
    components = {(o["name"], "head") for o in doc["object"]}
    components |= {(o["name"], c["name"]) for o in doc["object"] for c in o["component"]}
    try:
        wait_for("every component's poses", lambda: set(counts.snapshot()) >= components, 90.0)
        time.sleep(1.0)  # the start-up's first second: the filters settle
        n0, c0, t0_ns = counts.snapshot(), cpu_s(daemon.pid), time.monotonic_ns()
        time.sleep(args.seconds)
        n1, c1, t1_ns = counts.snapshot(), cpu_s(daemon.pid), time.monotonic_ns()
        time.sleep(0.5)  # the window's last records reach the capture
    finally:
        daemon.send_signal(signal.SIGTERM)
        rc = daemon.wait(10)
        sub.undeclare()
        session.close()
        sim.send_signal(signal.SIGTERM)
        sim.wait(10)
        log.close()
    if rc != 0:
        raise SystemExit(f"the daemon exited {rc}: see {tmp / 'daemon.log'}")
    window_s = (t1_ns - t0_ns) / 1e9
    rates = {k: (n1[k] - n0[k]) / window_s for k in components}
    truth = Path(info["truth"])
    sent, got = sent_in(truth, t0_ns, t1_ns), records_in(capture, t0_ns, t1_ns)
    ports = {p["name"]: p["name"] for p in doc["laser"]}
    ports |= {d: f"{o['name']}/magnetic" for d, o in zip(
        ["magnetic", *(f"magnetic{k}" for k in range(2, args.workers + 1))], doc["object"],
        strict=True)}  # fmt: skip
    # a record straddling the window's edges is counted on one side only: +-1 per port
    lost = {dev: sent[dev] - got[port] for dev, port in ports.items()}
    ev = subprocess.run(
        [*hy, "evaluate", str(capture), "--truth", str(truth), "--json", "-"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    if ev.returncode != 0:
        raise SystemExit(f"evaluate failed: {ev.stderr}")
    groups = json.loads(ev.stdout)["groups"]
    stats = {(g["object"], g["component"], g["group"]): g for g in groups}
    medians = laser_medians(capture, truth)
    too_late = late_records(capture)

    sensors = 3 * args.workers + args.workers * args.receivers
    print(f"crew: {args.workers} workers x ({args.receivers} receivers + 3 PTs) = {sensors} "
          f"sensors; {len(components)} components published; {window_s:.1f} s window; "
          f"Python {sys.version.split()[0]}, cores {os.cpu_count()}")  # fmt: skip
    print(f"{'component':<22} {'Hz':>6} {'laser: RMS mm':>14} {'median mm':>10} "
          f"{'RMS deg':>8} {'all: RMS mm':>12}")  # fmt: skip
    nan = float("nan")
    for obj, comp in sorted(components):
        laser, every = stats.get((obj, comp, "laser")), stats.get((obj, comp, "all"))
        print(f"{obj + '/' + comp:<22} {rates[(obj, comp)]:6.1f} "
              f"{laser['pos_rms_mm'] if laser else nan:14.2f} "
              f"{medians.get((obj, comp), nan):10.2f} "
              f"{laser['rot_rms_deg'] if laser else nan:8.3f} "
              f"{every['pos_rms_mm'] if every else nan:12.2f}")  # fmt: skip
    print("records sent / decoded per device: "
          + ", ".join(f"{d} {sent[d]}/{got[p]}" for d, p in ports.items()))  # fmt: skip
    cpu = (c1 - c0) / window_s * 100
    print(f"daemon CPU {cpu:.1f} % of one core over the window; records too late for the "
          f"estimator's history: {too_late}")  # fmt: skip
    heads = [m for (o, c), m in medians.items() if c == "head"]
    hands = [m for (o, c), m in medians.items() if c != "head"]
    rate = np.array(list(rates.values()))
    worst_lost = max(lost.values())
    print(
        f"summary: {sensors} sensors ({args.workers} workers) live on ptys: pose rates "
        f"{rate.min():.0f}-{rate.max():.0f} Hz per component (median {np.median(rate):.0f}), "
        f"median error with the laser: heads {np.median(heads):.2f} mm, the other components "
        f"{np.median(hands):.1f} mm; records lost {max(worst_lost, 0)} "
        f"(+-1 at the window's edges), too late {too_late}; daemon CPU {cpu:.0f} % of a core"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
