"""Streaming latency: first-frame latency and per-chunk latency of lipsync.streaming, from the
first phone received, plus the deviation of streamed frames from the offline trajectories.

Phones are fed one at a time, back to back (a TTS front end hands them over much faster than real
time), to a :class:`lipsync.streaming.StreamingSynthesizer` over the control model's PHMM
statistics. Reported (milliseconds of wall clock, this machine):

* first frame: from the first ``feed`` call to the return of the call that yields the first frame;
* per chunk: the duration of each ``feed``/``finish`` call (p50 / p95 / max);
* audio look-ahead: how far (audio seconds) the input had advanced past the last frame emitted;
* max |streamed - offline| over every frame and parameter.

Usage: ``nice -n 10 python3 benchmarks/streaming.py [--clone DIR] [--utterances 20]
[--lookahead-phones 1] [--lookahead-s 0.2]`` (without ``--clone``: a control model trained on the
synthetic corpus, ``lipsync.control.synthetic``, about a second).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--clone", help="clone directory (default: train a synthetic control model)")
    ap.add_argument("--utterances", type=int, default=20)
    ap.add_argument("--lookahead-phones", type=int, default=1)
    ap.add_argument("--lookahead-s", type=float, default=0.2)
    ap.add_argument("--system", default="phmm")
    args = ap.parse_args()

    from lipsync.control.synthetic import make_corpus
    from lipsync.streaming import StreamingSynthesizer, control_statistics

    if args.clone:
        from lipsync.clone import load_clone

        model = load_clone(args.clone).control
    else:
        from lipsync.control import train

        model = train(make_corpus(30, seed=1), progress=False)
    utts = make_corpus(args.utterances, seed=1234).utterances
    stats_fn = control_statistics(model, args.system)

    first_ms: list[float] = []
    chunk_ms: list[float] = []
    ahead_s: list[float] = []
    dev = 0.0
    for utt in utts:
        segs = utt.segments
        offline = model.synthesize(segs, args.system).frames
        eng = StreamingSynthesizer(stats_fn, model.frame_rate, lookahead_phones=args.lookahead_phones,
                                   lookahead_s=args.lookahead_s)
        t0 = time.perf_counter()
        got_first = False
        parts = []
        for k, seg in enumerate(segs):
            a = time.perf_counter()
            ch = eng.feed([seg])
            b = time.perf_counter()
            chunk_ms.append(1e3 * (b - a))
            parts.append(ch.frames)
            if len(ch):
                ahead_s.append(segs[k].end - ch.times[-1])
                if not got_first:
                    first_ms.append(1e3 * (b - t0))
                    got_first = True
        a = time.perf_counter()
        ch = eng.finish()
        chunk_ms.append(1e3 * (time.perf_counter() - a))
        parts.append(ch.frames)
        if not got_first:
            first_ms.append(1e3 * (time.perf_counter() - t0))
        dev = max(dev, float(np.abs(np.concatenate(parts) - offline).max()))

    def q(xs: list[float], p: float) -> float:
        return float(np.percentile(xs, p))

    print(f"cpus={os.cpu_count()} utterances={len(utts)} frame_rate={model.frame_rate:g} "
          f"system={args.system} lookahead_phones={args.lookahead_phones} lookahead_s={args.lookahead_s}")
    print(f"first frame after first phone: p50 {q(first_ms, 50):.2f} ms  p95 {q(first_ms, 95):.2f} ms  "
          f"max {max(first_ms):.2f} ms")
    print(f"per chunk (feed/finish call):  p50 {q(chunk_ms, 50):.2f} ms  p95 {q(chunk_ms, 95):.2f} ms  "
          f"max {max(chunk_ms):.2f} ms  (n={len(chunk_ms)})")
    print(f"audio look-ahead past last emitted frame: mean {statistics.mean(ahead_s):.3f} s  "
          f"max {max(ahead_s):.3f} s")
    print(f"max |streamed - offline|: {dev:.2e}")


if __name__ == "__main__":
    main()
