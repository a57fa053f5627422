"""Benchmark: LBT-1 decoding throughput, three-PT `$LBPOS` sentences per second.

Two ways of feeding the decoder, each the median of several runs on one core:

- large chunks (64 KiB), as from a capture file or a backlog;
- one sentence per chunk, as a live port at 115200 baud delivers them.

The live need is 45 sentences/s per controller; the target is 50 000/s, so
that replaying an hour-long capture takes seconds. Run:

    .venv/bin/python bench/decode_lbt1.py [--sentences N] [--runs R]

The last line is a one-line summary.
"""

from __future__ import annotations

import argparse
import random
import statistics
import time

from hybridd.protocols.lbt1 import LaserDecoder, encode_pos

CHUNK_BYTES = 65536


def make_sentences(n: int, seed: int = 1) -> list[bytes]:
    """`n` consecutive three-PT cycles at plausible shop-floor positions."""
    rng = random.Random(seed)
    out = []
    for seq in range(n):
        fixes = [
            (pt_id, "V", (rng.uniform(-60, 60), rng.uniform(-60, 60), rng.uniform(0, 5)))
            for pt_id in (1, 2, 3)
        ]
        if seq % 10 == 0:
            fixes[2] = (3, "A", None)  # now and then one PT is occluded
        out.append(encode_pos(seq, (seq * 22000) % 2**32, fixes))
    return out


def run_large_chunks(blob: bytes) -> tuple[float, int]:
    decoder = LaserDecoder()
    t0 = time.perf_counter()
    for i in range(0, len(blob), CHUNK_BYTES):
        decoder.receive_data(blob[i : i + CHUNK_BYTES], i)
        decoder.drain()
    return time.perf_counter() - t0, decoder.counters.records


def run_per_sentence(sentences: list[bytes]) -> tuple[float, int]:
    decoder = LaserDecoder()
    receive, drain = decoder.receive_data, decoder.drain
    t0 = time.perf_counter()
    for i, sentence in enumerate(sentences):
        receive(sentence, i)
        drain()
    return time.perf_counter() - t0, decoder.counters.records


def median_rate(run, arg, n: int, runs: int) -> float:
    rates = []
    for _ in range(runs):
        seconds, records = run(arg)
        if records != n:
            raise SystemExit(f"decoded {records} of {n} sentences: the benchmark input is wrong")
        rates.append(n / seconds)
    return statistics.median(rates)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sentences", type=int, default=50_000)
    parser.add_argument("--runs", type=int, default=5)
    args = parser.parse_args()

    sentences = make_sentences(args.sentences)
    blob = b"".join(sentences)
    mean_bytes = len(blob) / len(sentences)
    print(f"{len(sentences)} three-PT LBPOS sentences, {mean_bytes:.0f} bytes each on average")

    large = median_rate(run_large_chunks, blob, len(sentences), args.runs)
    print(f"large chunks ({CHUNK_BYTES} B):  {large:10,.0f} sentences/s  (median of {args.runs})")
    per = median_rate(run_per_sentence, sentences, len(sentences), args.runs)
    print(f"one sentence per chunk:   {per:10,.0f} sentences/s  (median of {args.runs})")
    print(
        f"lbt1 decode: {large:,.0f}/s large chunks, {per:,.0f}/s per sentence "
        f"(target 50,000/s: {'met' if min(large, per) >= 50_000 else 'NOT met'})"
    )


if __name__ == "__main__":
    main()
