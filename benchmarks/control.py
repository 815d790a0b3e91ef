"""Control-model speed: training on a 300-utterance corpus of about 3 s each, synthesis of a 5-second
utterance (per system), clone size and load time, peak memory.

    python3 benchmarks/control.py [--utterances 300] [--repeats 300]

Targets (2-core machine): training under 60 s; PHMM synthesis of 5 s under 2 ms (no process start-up).
The corpus is :func:`lipsync.control.synthetic.make_corpus` (6 parameters at 50 Hz, 60 ms lag).
"""

from __future__ import annotations

import argparse
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

from lipsync.clone import Clone, load_clone, save_clone
from lipsync.control import TrainConfig, train
from lipsync.control.synthetic import make_corpus


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--utterances", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=300)
    args = ap.parse_args()

    corpus = make_corpus(args.utterances, 0.06, seed=0, phones_per_utterance=(24, 34))
    dur = sum(u.segments[-1].end for u in corpus.utterances)
    print(f"corpus: {len(corpus.utterances)} utterances, {dur / len(corpus.utterances):.2f} s mean, "
          f"{sum(len(u.frames) for u in corpus.utterances)} frames of {len(corpus.parameters)} parameters")

    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t0 = time.perf_counter()
    model = train(corpus, TrainConfig(), progress=False)
    t_train = time.perf_counter() - t0
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"training (all systems, {model.n_phmm_iterations} PHMM iterations): {t_train:.2f} s "
          f"[target < 60 s]; peak resident memory {rss0:.0f} MiB before, {rss1:.0f} MiB after")

    with tempfile.TemporaryDirectory() as tmp:
        meta = {"name": "bench", "frame_rate": corpus.frame_rate, "parameters": corpus.parameters}
        path = save_clone(Path(tmp) / "clone", Clone(meta=meta, control=model))
        size = sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
        t0 = time.perf_counter()
        load_clone(path)
        t_load = time.perf_counter() - t0
    print(f"clone: {size / 1e6:.2f} MB on disk, loads in {1000 * t_load:.0f} ms [targets < 20 MB, < 1 s]")

    utt = make_corpus(1, 0.06, seed=99, phones_per_utterance=(52, 52)).utterances[0]
    segs = utt.segments
    print(f"synthesis of a {segs[-1].end:.2f} s utterance ({len(segs)} phones, {len(utt.frames)} frames), "
          f"median of {args.repeats} runs:")
    for system in model.systems:
        n = args.repeats if not system.startswith(("conc", "tda")) else max(args.repeats // 20, 5)
        model.synthesize(segs, system)
        times = []
        for _ in range(n):
            t0 = time.perf_counter()
            model.synthesize(segs, system)
            times.append(time.perf_counter() - t0)
        note = " [target < 2 ms]" if system == "phmm" else ""
        print(f"  {system:<12} {1000 * statistics.median(times):7.3f} ms{note}")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory of this process: {rss:.0f} MiB")


if __name__ == "__main__":
    sys.exit(main())
