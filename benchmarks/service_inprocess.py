"""Per-request cost of the REST app in process (no sockets) and of the control model's synthesis.

    python benchmarks/service_inprocess.py [--models DIR] [--speaker jd3] [--requests 500] [--repeats 3]
                                           [--steps]

Calls the ASGI app of ``lipsync.api.http.create_app`` directly (synthesis cache off, rendering off)
with distinct 5-second utterances (benchmarks/service.py's), then ``ControlModel.synthesize`` on the
same utterances; prints the best of ``--repeats`` rounds in ms per request. ``--steps`` also times
each step of a trajectory request on its own (µs, best of 7 rounds over the same utterances): body ->
domain request, checks, synthesis and its compiled call, frames JSON.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from service import utterance  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", type=Path, default=Path(__file__).resolve().parents[1] / "models")
    ap.add_argument("--speaker", default="jd3")
    ap.add_argument("--requests", type=int, default=500)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--steps", action="store_true", help="time each step of a request too")
    args = ap.parse_args()

    from lipsync import core
    from lipsync.api.http import create_app
    from lipsync.segments import Segment
    from lipsync.settings import Settings

    service = core.LipsyncService(Settings(models=args.models, workers=0, synthesis_cache=0))
    app = create_app(service)
    phones = [utterance(5.0, seed) for seed in range(args.requests)]
    bodies = [json.dumps({"speaker": args.speaker, "phones": p}).encode() for p in phones]

    async def call(body: bytes, path: str, method: str) -> int:
        messages = [{"type": "http.request", "body": body, "more_body": False}]
        status = 0

        async def receive() -> dict[str, Any]:
            return messages.pop(0) if messages else {"type": "http.disconnect"}

        async def send(message: dict[str, Any]) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]

        scope = {
            "type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": method,
            "scheme": "http", "path": path, "raw_path": path.encode(), "query_string": b"",
            "root_path": "", "headers": [(b"content-type", b"application/json"), (b"host", b"x")],
            "client": ("127.0.0.1", 1), "server": ("127.0.0.1", 80), "state": {},
        }
        await app(scope, receive, send)
        return status

    async def rounds() -> tuple[float, float]:
        assert await call(bodies[0], "/v1/trajectories", "POST") == 200
        best_t = best_n = float("inf")
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            for b in bodies:
                await call(b, "/v1/trajectories", "POST")
            t1 = time.perf_counter()
            for _ in bodies:
                await call(b"", "/v1/noop", "GET")
            t2 = time.perf_counter()
            best_t, best_n = min(best_t, t1 - t0), min(best_n, t2 - t1)
        return best_t / len(bodies), best_n / len(bodies)

    traj, noop = asyncio.run(rounds())
    control = service.clones[args.speaker].control
    segs = [[Segment(str(q["phone"]), float(q["start"]), float(q["end"])) for q in p] for p in phones]
    best = float("inf")
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        for s in segs:
            control.synthesize(s)
        best = min(best, time.perf_counter() - t0)
    print(f"in process, {args.requests} distinct 5-s utterances, best of {args.repeats}:")
    print(f"GET /v1/noop                {1e3 * noop:6.3f} ms/request")
    print(f"POST /v1/trajectories       {1e3 * traj:6.3f} ms/request")
    print(f"ControlModel.synthesize     {1e3 * best / len(segs):6.3f} ms/utterance")
    if args.steps:
        steps(service, bodies)


def steps(service: Any, bodies: list[bytes]) -> None:
    """Each step of a trajectory request alone, on the same bodies (µs per request, best of 7)."""
    import numpy as np
    from lipsync.api import schemas
    from lipsync.api.wire import frames_json
    from lipsync.control.model import load_kernels

    reqs = [schemas.fast_request(schemas.TrajectoryIn, b) for b in bodies]
    prepared = [service.prepare(r) for r in reqs]
    control = prepared[0].clone.control
    service.trajectories(prepared[0])  # fills the model's kernel arguments
    args = control._kernel_args[prepared[0].system]
    ids = control.phone_ids
    pids = [np.fromiter(map(ids.__getitem__, p.phones), np.int64, len(p.phones)) for p in prepared]
    frames = [service.trajectories(p).frames for p in prepared]
    kernels = load_kernels()
    decoder = schemas._DECODERS[schemas.TrajectoryIn]

    def best(fn: Any, items: list[Any]) -> float:
        out = float("inf")
        for _ in range(7):
            t0 = time.perf_counter()
            for x in items:
                fn(x)
            out = min(out, (time.perf_counter() - t0) / len(items))
        return 1e6 * out

    idx = list(range(len(bodies)))
    rows = [
        ("body -> domain request (schemas.fast_request)",
         best(lambda b: schemas.fast_request(schemas.TrajectoryIn, b), bodies)),
        ("  of which msgspec's decode", best(decoder.decode, bodies)),
        ("checks and normalisation (LipsyncService.prepare)", best(service.prepare, reqs)),
        ("synthesis and Trajectory (LipsyncService.trajectories)", best(service.trajectories, prepared)),
        ("  of which the compiled call (kernels.timed_trajectory)",
         best(lambda i: kernels.timed_trajectory(pids[i], prepared[i].starts, prepared[i].ends, *args), idx)),
        ("frames JSON (wire.frames_json)", best(frames_json, frames)),
    ]
    print(f"steps of a trajectory request, {len(bodies)} distinct 5-s utterances, best of 7:")
    for name, us in rows:
        print(f"  {name:58s} {us:6.1f} us")


if __name__ == "__main__":
    main()
