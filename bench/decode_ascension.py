"""Throughput of the Ascension decoder: POSITION/QUATERNION records, group mode.

Feeds a clean stream of 3-receiver group-mode records to `AscensionDecoder`
in 64 KiB chunks (a capture replay, a burst after a USB latency stall), in
1 KiB chunks (pyserial-asyncio's reads), in 15-byte chunks (one record per
read), and 64 KiB chunks of a stream with 0.1 % of its bytes corrupted (the
resynchronisation path), and prints records per second, the median of
several runs. The last line sums it up.

    .venv/bin/python bench/decode_ascension.py [--records N] [--runs R]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from hybridd.protocols.ascension import AscensionDecoder, DataFormat, encode_record


def make_stream(n_records: int, seed: int = 0) -> bytes:
    rng = np.random.default_rng(seed)
    distinct = []
    for k in range(512):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        pos = rng.uniform(-0.9, 0.9, 3)
        distinct.append(encode_record(DataFormat.POSITION_QUATERNION, pos, q, address=1 + k % 3))
    block = b"".join(distinct)
    reps = -(-n_records // len(distinct))
    return (block * reps)[: n_records * 15]


def corrupt(data: bytes, p: float, seed: int = 1) -> bytes:
    rng = np.random.default_rng(seed)
    arr = np.frombuffer(data, np.uint8).copy()
    idx = np.flatnonzero(rng.random(arr.size) < p)
    arr[idx] ^= (1 << rng.integers(0, 8, idx.size)).astype(np.uint8)
    return arr.tobytes()


def run_once(data: bytes, chunk: int) -> tuple[float, int]:
    dec = AscensionDecoder(group_mode=True, addresses=[1, 2, 3])
    chunks = [data[i : i + chunk] for i in range(0, len(data), chunk)]
    n = 0
    t0 = time.perf_counter()
    for k, c in enumerate(chunks):
        dec.receive_data(c, k)
        n += len(dec.drain())
    return time.perf_counter() - t0, n


def measure(data: bytes, chunk: int, runs: int) -> tuple[float, int]:
    results = [run_once(data, chunk) for _ in range(runs)]
    n = results[0][1]
    return n / statistics.median(t for t, _ in results), n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--records", type=int, default=200_000)
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    clean = make_stream(args.records)
    noisy = corrupt(clean, 0.001)
    rates = {}
    for label, data, chunk in (
        ("64 KiB chunks", clean, 65536),
        ("1 KiB chunks", clean, 1024),
        ("15-byte chunks", clean, 15),
        ("64 KiB chunks, 0.1% bytes corrupted", noisy, 65536),
    ):
        rate, n = measure(data, chunk, args.runs)
        rates[label] = rate
        print(f"{label:40s} {rate / 1e3:8.0f} k records/s  ({n} records, median of {args.runs})")
    print(
        "decode_ascension: POSITION/QUATERNION group mode, "
        f"{rates['64 KiB chunks'] / 1e3:.0f} k rec/s in 64 KiB chunks, "
        f"{rates['15-byte chunks'] / 1e3:.0f} k rec/s in 15-byte chunks"
    )


if __name__ == "__main__":
    main()
