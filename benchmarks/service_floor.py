"""What the shape of a trajectory request costs the stack, beside the no-op and the real route.

    python benchmarks/service_floor.py [--models DIR] [--requests 2000] [--rounds 5] [--concurrency 8]

Serves the REST app of ``lipsync serve`` (same service, same uvicorn defaults) with one extra route,
``POST /bench/echo``, added by this script only: it reads the body (the service's own reader and size
limit) and answers a trajectory response made once at start-up (the same 5-s utterance's JSON, the
same bytes every time). Then loads, in interleaved closed-loop rounds (medians), with the client of
``benchmarks/service.py`` (server on the first CPU, load generator on the second):

1. ``GET /v1/noop`` (the ceiling the target of docs/service.md is measured against);
2. ``POST /bench/echo`` with distinct 5-s utterance bodies: a request of the trajectory's shape (3.7 kB
   in, 13 kB out) that does no work, i.e. the floor of a trajectory request on this stack;
3. ``POST /v1/trajectories`` with distinct 5-s utterances.

Prints req/s and the server's CPU time per request of each, and each one's throughput relative to 1.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
from fastapi import Request  # module level: FastAPI resolves the handler's annotations here
from fastapi.responses import Response

sys.path.insert(0, str(Path(__file__).resolve().parent))

from service import closed_loop, cpu_seconds, free_port, raw_request, utterance, wait_ready  # noqa: E402


def serve(models: Path, port: int) -> None:
    """The ``lipsync serve`` app plus ``POST /bench/echo``, on uvicorn until SIGTERM."""
    import uvicorn
    from lipsync.api.http import create_app
    from lipsync.api.http.requests import read_body
    from lipsync.api.wire import trajectory_json
    from lipsync.core import LipsyncService, PhoneSpec, TrajectoryRequest
    from lipsync.settings import Settings
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")  # as lipsync serve
    settings = Settings(models=models, port=port, grpc_port=-1, workers=1)
    service = LipsyncService(settings)
    app = create_app(service)
    phones = [PhoneSpec(str(p["phone"]), float(p["start"]), float(p["end"])) for p in utterance(5.0, 0)]
    answer = trajectory_json(service.trajectories(TrajectoryRequest(phones=phones)))

    @app.post("/bench/echo")
    async def echo(request: Request) -> Response:
        await read_body(request, settings.max_body_bytes)
        return Response(answer, media_type="application/json")

    uvicorn.run(app, host="127.0.0.1", port=port, log_level="warning", access_log=False)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", type=Path, default=Path(__file__).resolve().parents[1] / "models")
    ap.add_argument("--requests", type=int, default=2000)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--concurrency", type=int, default=8)
    ap.add_argument("--serve", type=int, default=None, help=argparse.SUPPRESS)  # the server process
    args = ap.parse_args()
    if args.serve is not None:
        serve(args.models, args.serve)
        return

    cpus = sorted(os.sched_getaffinity(0))
    pin = len(cpus) >= 2
    port = free_port()
    server = subprocess.Popen(
        [sys.executable, __file__, "--models", str(args.models), "--serve", str(port)],
        env={**os.environ, "PYOPENGL_PLATFORM": os.environ.get("PYOPENGL_PLATFORM", "osmesa")},
        preexec_fn=(lambda: os.sched_setaffinity(0, {cpus[0]})) if pin else None,
    )
    if pin:
        os.sched_setaffinity(0, {cpus[1]})
    try:
        speaker = wait_ready(port)
        seeds = iter(range(1, 10**9))
        n, c = args.requests, args.concurrency

        def bodies(path: str, k: int) -> list[bytes]:
            out = []
            for _ in range(k):
                body = {"speaker": speaker, "phones": utterance(5.0, next(seeds))}
                out.append(raw_request("POST", path, json.dumps(body).encode()))
            return out

        noop = raw_request("GET", "/v1/noop")
        phases: dict[str, Callable[[], bytes | list[bytes]]] = {
            "GET /v1/noop": lambda: noop,
            "POST /bench/echo, distinct 5-s bodies, fixed 13-kB answer": lambda: bodies("/bench/echo", n),
            "POST /v1/trajectories, distinct 5-s utterances": lambda: bodies("/v1/trajectories", n),
        }
        for make in phases.values():  # warm-up
            asyncio.run(closed_loop(port, make(), min(300, n), c))
        rps: dict[str, list[float]] = {k: [] for k in phases}
        cpu: dict[str, list[float]] = {k: [] for k in phases}
        for _ in range(args.rounds):
            for k, make in phases.items():
                raws = make()
                s0 = cpu_seconds(server.pid)
                rps[k].append(asyncio.run(closed_loop(port, raws, n, c))[0])
                cpu[k].append((cpu_seconds(server.pid) - s0) / n)
        first = next(iter(phases))
        print(f"{n} requests x {args.rounds} rounds, {c} connections, "
              + (f"server on CPU {cpus[0]}, load generator on CPU {cpus[1]}" if pin else "unpinned"))
        for k in phases:
            ratio = float(np.median([a / b for a, b in zip(rps[k], rps[first], strict=True)]))
            print(f"{k:58s} {np.median(rps[k]):7.0f} req/s  server CPU {1e3 * np.median(cpu[k]):.3f} "
                  f"ms/request  = {100 * ratio:3.0f} % of the no-op")
    finally:
        server.terminate()
        server.wait(60)


if __name__ == "__main__":
    main()
