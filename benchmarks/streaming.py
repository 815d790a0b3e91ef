"""Streaming latency: first-frame latency and per-chunk latency of lipsync.streaming, from the
first phone received, plus the deviation of streamed frames from the offline trajectories.

Phones are fed one at a time, back to back (a TTS front end hands them over much faster than real
time), to a :class:`lipsync.streaming.StreamingSynthesizer` over the control model's PHMM
statistics. Reported (milliseconds of wall clock, this machine):

* first frame: from the first ``feed`` call to the return of the call that yields the first frame;
* per chunk: the duration of each ``feed``/``finish`` call (p50 / p95 / max);
* audio look-ahead: how far (audio seconds) the input had advanced past the last frame emitted;
* max |streamed - offline| over every frame and parameter.

With ``--http``, the same over the service: a uvicorn in this process serving a clone, one raw
HTTP/1.1 connection per utterance sending JSON lines chunked to ``POST /v1/trajectories/stream``;
"first frame" is then from sending the first phone line to receiving the first ``frames`` message.

* frames fixed before the end: the share of each utterance's frames emitted before ``finish``
  (the rest wait for the end of the input), and the phone whose ``feed`` gave the first frame.

With ``--corpus DIR`` the utterances are a corpus's (all of them, e.g. ``corpora/jd3-test``, the
clone's held-out sentences) instead of synthetic ones, and the per-utterance max deviations are
summarised too (median, count over 1e-2, worst utterance).

Usage: ``nice -n 10 python3 benchmarks/streaming.py [--clone DIR] [--corpus DIR] [--utterances 20]
[--lookahead-phones 1] [--lookahead-s 0.2] [--tolerance 1e-3] [--http]`` (without ``--clone``: a
control model trained on the synthetic corpus, ``lipsync.control.synthetic``, about a second).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from typing import Any

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--clone", help="clone directory (default: train a synthetic control model)")
    ap.add_argument("--corpus", help="stream this corpus's utterances (default: synthetic ones)")
    ap.add_argument("--utterances", type=int, default=20)
    ap.add_argument("--lookahead-phones", type=int, default=1)
    ap.add_argument("--lookahead-s", type=float, default=0.2)
    ap.add_argument("--system", default="phmm")
    ap.add_argument("--tolerance", type=float, default=1e-3, help="adaptive look-ahead (<= 0: off)")
    ap.add_argument("--http", action="store_true", help="measure through the REST stream endpoint")
    args = ap.parse_args()
    if args.http:
        http_benchmark(args)
        return

    from lipsync.control.synthetic import make_corpus
    from lipsync.streaming import StreamingSynthesizer, control_statistics

    if args.clone:
        from lipsync.clone import load_clone

        model = load_clone(args.clone).control
    else:
        from lipsync.control import train

        model = train(make_corpus(30, seed=1), progress=False)
    if args.corpus:
        from lipsync.corpus import load_corpus

        utts = load_corpus(args.corpus).utterances
    else:
        utts = make_corpus(args.utterances, seed=1234).utterances
    stats_fn = control_statistics(model, args.system)

    first_ms: list[float] = []
    chunk_ms: list[float] = []
    ahead_s: list[float] = []
    devs: list[tuple[float, str]] = []
    early: list[float] = []
    n_early = n_total = 0
    first_phone: list[int] = []
    first_input_s: list[float] = []
    for utt in utts:
        segs = utt.segments
        offline = model.synthesize(segs, args.system).frames
        eng = StreamingSynthesizer(stats_fn, model.frame_rate, lookahead_phones=args.lookahead_phones,
                                   lookahead_s=args.lookahead_s,
                                   tolerance=args.tolerance if args.tolerance > 0 else None)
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
                    first_phone.append(k)
                    first_input_s.append(seg.end)
                    got_first = True
        a = time.perf_counter()
        ch = eng.finish()
        chunk_ms.append(1e3 * (time.perf_counter() - a))
        early.append(1.0 - len(ch) / max(1, len(offline)))
        n_early += len(offline) - len(ch)
        n_total += len(offline)
        parts.append(ch.frames)
        if not got_first:
            first_ms.append(1e3 * (time.perf_counter() - t0))
            first_phone.append(len(segs))
            first_input_s.append(segs[-1].end)
        devs.append((float(np.abs(np.concatenate(parts) - offline).max()), utt.id))
    dev = max(d for d, _ in devs)

    def q(xs: list[float], p: float) -> float:
        return float(np.percentile(xs, p))

    print(f"cpus={os.cpu_count()} utterances={len(utts)} frame_rate={model.frame_rate:g} "
          f"system={args.system} lookahead_phones={args.lookahead_phones} lookahead_s={args.lookahead_s} "
          f"tolerance={args.tolerance}")
    print(f"first frame after first phone: p50 {q(first_ms, 50):.2f} ms  p95 {q(first_ms, 95):.2f} ms  "
          f"max {max(first_ms):.2f} ms")
    print(f"per chunk (feed/finish call):  p50 {q(chunk_ms, 50):.2f} ms  p95 {q(chunk_ms, 95):.2f} ms  "
          f"max {max(chunk_ms):.2f} ms  (n={len(chunk_ms)})")
    print(f"audio look-ahead past last emitted frame: mean {statistics.mean(ahead_s):.3f} s  "
          f"max {max(ahead_s):.3f} s")
    print(f"frames fixed before the end of the input: {n_early} of {n_total}, per utterance mean "
          f"{100 * statistics.mean(early):.1f} %  min {100 * min(early):.1f} %")
    print(f"first frame: at phone (0-based) median {statistics.median(first_phone):g}, max "
          f"{max(first_phone)}; input received by then: mean {statistics.mean(first_input_s):.3f} s  "
          f"max {max(first_input_s):.3f} s")
    print(f"max |streamed - offline|: {dev:.2e}")
    if args.corpus:
        worst = max(devs)
        print(f"per utterance: median {statistics.median(d for d, _ in devs):.2e}, "
              f"over 1e-2: {sum(d > 1e-2 for d, _ in devs)} of {len(devs)}, worst {worst[1]} {worst[0]:.2e}")


def _read_first_frames(f: Any, t0: float, box: list[float]) -> None:
    """Read a chunked JSON-lines response; note (in ``box``) the ms from ``t0`` to the first
    ``frames`` message."""
    f.readline()
    while f.readline() not in (b"\r\n", b""):
        pass
    while True:
        size = int(f.readline().strip() or b"0", 16)
        if size == 0:
            return
        data = f.read(size)
        f.readline()
        if not box and b'"type":"frames"' in data:
            box.append(1e3 * (time.perf_counter() - t0))


def http_benchmark(args: argparse.Namespace) -> None:
    import json
    import socket
    import tempfile
    import threading
    from pathlib import Path

    import uvicorn
    from lipsync.api.http import create_app
    from lipsync.control.synthetic import make_corpus
    from lipsync.core import LipsyncService
    from lipsync.settings import Settings

    tmp = Path(tempfile.mkdtemp(prefix="lipsync-bench-"))
    if args.clone:
        models = Path(args.clone).resolve().parent
        speaker = Path(args.clone).name
    else:
        from lipsync.clone import Clone, save_clone
        from lipsync.control import train

        corpus = make_corpus(30, seed=1)
        control = train(corpus, progress=False)
        meta = {"name": "bench", "frame_rate": corpus.frame_rate, "parameters": list(corpus.parameters),
                "units": list(corpus.units), "phone_set": "arpabet", "report": {}}
        save_clone(tmp / "bench", Clone(meta=meta, control=control))
        models, speaker = tmp, "bench"
    svc = LipsyncService(Settings(models=models, workers=0), start_renderer=False)
    with socket.socket() as s0:
        s0.bind(("127.0.0.1", 0))
        port = s0.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(create_app(svc), host="127.0.0.1", port=port, log_level="warning"))
    threading.Thread(target=server.run, daemon=True).start()
    while not server.started:
        time.sleep(0.05)
    first_ms: list[float] = []
    utts = make_corpus(args.utterances + 1, seed=1234).utterances
    for k, utt in enumerate(utts):
        if k == 1:
            first_ms.clear()  # the first utterance warms the server up
        sock = socket.create_connection(("127.0.0.1", port))
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        f = sock.makefile("rb")
        sock.sendall(b"POST /v1/trajectories/stream HTTP/1.1\r\nHost: x\r\n"
                     b"Content-Type: application/x-ndjson\r\nTransfer-Encoding: chunked\r\n\r\n")

        def line(obj: dict[str, object], sock: socket.socket = sock) -> None:
            data = json.dumps(obj).encode() + b"\n"
            sock.sendall(b"%x\r\n%s\r\n" % (len(data), data))

        line({"speaker": speaker, "system": args.system, "phone_set": "internal",
              "lookahead_s": args.lookahead_s})
        t0 = time.perf_counter()
        box: list[float] = []
        th = threading.Thread(target=_read_first_frames, args=(f, t0, box))
        th.start()
        for seg in utt.segments:
            line({"phone": seg.phone, "start": seg.start, "end": seg.end})
        line({"end": True})
        sock.sendall(b"0\r\n\r\n")
        th.join(30)
        sock.close()
        first_ms.extend(box)
    server.should_exit = True
    svc.close()
    print(f"cpus={os.cpu_count()} utterances={args.utterances} HTTP stream (uvicorn, in-process), "
          f"phones sent back to back, lookahead_s={args.lookahead_s}")
    print(f"first frame after first phone sent: p50 {float(np.percentile(first_ms, 50)):.2f} ms  "
          f"p95 {float(np.percentile(first_ms, 95)):.2f} ms  max {max(first_ms):.2f} ms")


if __name__ == "__main__":
    main()
