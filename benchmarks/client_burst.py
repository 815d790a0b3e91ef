"""A burst of concurrent renders through the Python client, which retries the 503s / RESOURCE_EXHAUSTED
that a full render queue answers, waiting ``Retry-After``: do they all complete, after how many
refusals, and how long does the burst take?

    python benchmarks/client_burst.py --url http://127.0.0.1:8000 -n 16
    python benchmarks/client_burst.py --grpc 127.0.0.1:50051 -n 16

Prints one JSON line: renders asked / completed / failed, refusals retried, waits (s), wall time and
per-render latency percentiles. Every request goes to the server named (run it on loopback).
"""

from __future__ import annotations

import argparse
import asyncio
import io
import json
import statistics
import sys
import time
import wave
from typing import Any

from lipsync_client import AsyncGrpcClient, AsyncLipsyncClient, LipsyncClientError, RetryPolicy

PHONES = [("pau", 0.2), ("hh", 0.06), ("ah", 0.05), ("l", 0.07), ("ow", 0.2), ("pau", 0.2)]


def silent_wav(seconds: float, rate: int = 16000) -> bytes:
    buf = io.BytesIO()
    with wave.open(buf, "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes(b"\x00\x00" * int(seconds * rate))
    return buf.getvalue()


async def burst(args: argparse.Namespace) -> dict[str, Any]:
    waits: list[float] = []

    async def sleep(seconds: float) -> None:
        waits.append(seconds)
        await asyncio.sleep(seconds)

    retry = RetryPolicy(attempts=args.attempts, max_delay=60.0)
    client: Any = (AsyncGrpcClient(args.grpc, retry=retry, sleep=sleep) if args.grpc
                   else AsyncLipsyncClient(args.url, retry=retry, sleep=sleep))
    audio = silent_wav(sum(d for _, d in PHONES))
    latencies: list[float] = []
    failures: list[str] = []

    async def one() -> None:
        t0 = time.perf_counter()
        try:
            await client.render(PHONES, audio=audio, size=args.size, fps=25)
            latencies.append(time.perf_counter() - t0)
        except LipsyncClientError as exc:
            failures.append(str(exc).splitlines()[0])

    t0 = time.perf_counter()
    try:
        await asyncio.gather(*(one() for _ in range(args.n)))
    finally:
        await client.close()
    wall = time.perf_counter() - t0
    q = statistics.quantiles(latencies, n=20) if len(latencies) >= 2 else [float("nan")] * 19
    return {"protocol": "grpc" if args.grpc else "rest", "renders": args.n, "completed": len(latencies),
            "failed": len(failures), "refusals_retried": len(waits), "waited_s": round(sum(waits), 2),
            "wall_s": round(wall, 2), "latency_p50_s": round(q[9], 2), "latency_p95_s": round(q[18], 2),
            "first_failure": failures[0] if failures else None}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    where = p.add_mutually_exclusive_group()
    where.add_argument("--url", default="http://127.0.0.1:8000")
    where.add_argument("--grpc", metavar="HOST:PORT")
    p.add_argument("-n", type=int, default=16, help="concurrent renders")
    p.add_argument("--attempts", type=int, default=20, help="tries per render")
    p.add_argument("--size", type=int, default=256)
    args = p.parse_args()
    print(json.dumps(asyncio.run(burst(args))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
