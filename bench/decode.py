"""Benchmark: decoder throughput of both protocols on one core, side by side.

Runs the two per-protocol benchmarks' measurements in one process (see
`decode_ascension.py` and `decode_lbt1.py` for the details of each) and
prints the figures the foundation issue sets goals for: Ascension
POSITION/QUATERNION group-mode records/s (goal 200k) and LBT-1 three-PT
sentences/s (goal 50k), each the median of several runs, for large chunks
(captures, backlogs) and for live-sized chunks (one record per read).

    .venv/bin/python bench/decode.py [--runs 5]

The last line is a one-line summary.
"""

from __future__ import annotations

import argparse

import decode_ascension as asc
import decode_lbt1 as lbt

ASC_GOAL = 200_000
LBT_GOAL = 50_000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    args = parser.parse_args()

    stream = asc.make_stream(200_000)
    asc_large, _ = asc.measure(stream, 65536, args.runs)
    asc_live, _ = asc.measure(stream, 15, args.runs)
    print(f"ascension  64 KiB chunks   {asc_large:12,.0f} records/s")
    print(f"ascension  15-byte chunks  {asc_live:12,.0f} records/s")

    sentences = lbt.make_sentences(50_000)
    blob = b"".join(sentences)
    lbt_large = lbt.median_rate(lbt.run_large_chunks, blob, len(sentences), args.runs)
    lbt_live = lbt.median_rate(lbt.run_per_sentence, sentences, len(sentences), args.runs)
    print(f"lbt1       64 KiB chunks   {lbt_large:12,.0f} sentences/s")
    print(f"lbt1       one per chunk   {lbt_live:12,.0f} sentences/s")

    asc_min, lbt_min = min(asc_large, asc_live), min(lbt_large, lbt_live)
    ok = asc_min >= ASC_GOAL and lbt_min >= LBT_GOAL
    print(
        f"decode: ascension {asc_min / 1e3:.0f}k rec/s (goal {ASC_GOAL // 1000}k), "
        f"lbt1 {lbt_min / 1e3:.0f}k sentences/s (goal {LBT_GOAL // 1000}k), "
        f"median of {args.runs}, worst chunking: {'goals met' if ok else 'GOALS NOT MET'}"
    )


if __name__ == "__main__":
    main()
