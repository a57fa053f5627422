"""The Zenoh session configuration from the [zenoh] table.

Only the settings a site usually needs are keys of hybridd's file; anything
else goes in a Zenoh JSON5 file named by `zenoh.config_file`, applied
first. Timestamping is always on: the advanced publishers (the late-joiner
cache) need it, and every sample then carries a Zenoh (HLC) timestamp of
its publication.

`tx_queue_size`, if set, sizes the transmission queue of the data priority,
the poses' and the status's. An express put is sent in a batch of its own,
so at thousands of poses a second Zenoh's default of 2 batches is full
whenever its transmission thread is a little late; a put then waits (up to
`wait_before_drop`, 1 ms) and may be dropped. 16 (Zenoh's maximum; batches
are allocated when first needed, 64 KiB each) keeps express puts from
waiting, but non-express puts then meet less back-pressure, which is what
makes Zenoh batch them: at 30 objects in bench/load.py `--no-express` it
fell behind the replay where 2 kept up. So it is left to the site.

Zenoh's low-latency transport (`transport/unicast/lowlatency`, with QoS
off) is deliberately not offered, though it halves a put's CPU (measured
side by side at 1000-12000 puts/s: 0.41-0.73 of the default, no wake-up of
Zenoh's transmission thread): a put then writes the socket in the caller's
thread, so a consumer that stalls blocks it, for seconds (a 3 s pause of the
subscriber blocked one put 0.87 s; a 6 s pause, 3.8 s), and congestion
control DROP does not help. Here the caller is the event loop: one hung
avatar would stop every port's reading. And every peer must set it too, or
the link falls back to the queued transport with QoS negotiated off, where
express puts were lost by half or more. A site that controls every peer can
still set it through `config_file`.
"""

from __future__ import annotations

import json
from pathlib import Path

import zenoh

from hybridd.config.checks import resolve
from hybridd.config.model import Zenoh


def zenoh_config(z: Zenoh, base_dir: Path) -> zenoh.Config:
    conf = (
        zenoh.Config.from_file(str(resolve(base_dir, z.config_file)))
        if z.config_file
        else (zenoh.Config())
    )
    conf.insert_json5("mode", json.dumps(z.mode))
    if z.listen:
        conf.insert_json5("listen/endpoints", json.dumps(z.listen))
    if z.connect:
        conf.insert_json5("connect/endpoints", json.dumps(z.connect))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(z.scouting))
    conf.insert_json5("scouting/gossip/enabled", json.dumps(z.scouting))
    conf.insert_json5("timestamping/enabled", "true")
    if z.tx_queue_size is not None:
        conf.insert_json5("transport/link/tx/queue/size/data", json.dumps(z.tx_queue_size))
    tls = z.tls.model_dump()
    for key, value in tls.items():
        if isinstance(value, str):
            conf.insert_json5(
                f"transport/link/tls/{key}", json.dumps(str(resolve(base_dir, value)))
            )
    if z.tls.enable_mtls:
        conf.insert_json5("transport/link/tls/enable_mtls", "true")
    return conf


def loopback_peer(endpoint: str) -> zenoh.Config:
    """A peer that connects to `endpoint` only (scouting off): how the end-to-end tests and
    the benchmarks meet a daemon on tcp/127.0.0.1 without finding anything else."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return conf
