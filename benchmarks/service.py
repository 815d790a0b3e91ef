"""The service benchmarks, one per ``--mode`` (each prints its figures; none is a test):

    python benchmarks/service.py --mode load [--models DIR] [--requests 3000] [--concurrency 8] [--rounds 3]
                                 [--renders 3] [--no-pin] [--workers 1]
    python benchmarks/service.py --mode ab TREE [TREE ...] [--requests 2000] [--rounds 6]
    python benchmarks/service.py --mode floor [--models DIR] [--requests 2000] [--rounds 5]
    python benchmarks/service.py --mode inprocess [--models DIR] [--speaker jd3] [--requests 500]
                                 [--repeats 3] [--steps]

``load`` -- throughput and latency of the REST service, loading 127.0.0.1 only, with bounded loops.
Starts ``lipsync serve`` in a subprocess (default clone models/jd3 when present, else a tiny clone
trained on a synthetic corpus), then measures with a minimal keep-alive HTTP/1.1 client (asyncio
streams, so the load generator costs little of the shared CPUs):

1. ``GET /healthz`` and ``GET /v1/noop`` closed loop (the stack's ceiling: same app and middleware;
   the no-op also checks auth);
2. ``POST /v1/trajectories`` of a 5-second utterance, same closed loop; the ratio to each of 1.
   (issue 18's target: >= 45 % of /healthz);
3. the trajectories open loop at half the /healthz and the no-op throughput: p50 / p99 (target p99 <
   20 ms), latency measured from each request's scheduled send time (no coordinated omission),
   each after the yardstick itself at that rate (the host's and the load generator's share);
4. ``POST /v1/render`` of the same utterance at 512 px, 25 fps, one at a time.

``ab`` -- server CPU per request of two (or more) versions of the service, loaded in alternation
(``git worktree add /tmp/base main``, then ``--mode ab /tmp/base/service service``). On a shared
machine the host's load moves a benchmark by ±30 % from one minute to the next, more than most changes
are worth. This starts one ``lipsync serve`` per source tree given (``PYTHONPATH`` set to it; every
server on the first CPU, the load generator on the second), then runs rounds in which every server in
turn gets the no-op and distinct 5-s trajectory requests, reversing the order each round, so drift
hits all versions alike. Prints, per version, the median server CPU time per request of each phase and
the median of the per-round throughput ratio trajectories / no-op.

``floor`` -- what the shape of a trajectory request costs the stack, beside the no-op and the real
route. Serves the REST app of ``lipsync serve`` with one extra route, ``POST /bench/echo``, added by
this script only: it reads the body (the service's own reader and size limit) and answers a
trajectory response made once at start-up (the same 5-s utterance's JSON, the same bytes every time).
Then loads, in interleaved closed-loop rounds (medians): ``GET /v1/noop``; ``POST /bench/echo`` with
distinct 5-s utterance bodies (3.7 kB in, 13 kB out, no work: the floor of a trajectory request on
this stack); ``POST /v1/trajectories`` with distinct 5-s utterances. Prints req/s and the server's
CPU time per request of each, and each one's throughput relative to the no-op.

``inprocess`` -- per-request cost of the REST app in process (no sockets) and of the control model's
synthesis. Calls the ASGI app of ``lipsync.api.http.create_app`` directly (synthesis cache off,
rendering off) with distinct 5-second utterances, then ``ControlModel.synthesize`` on the same
utterances; prints the best of ``--repeats`` rounds in ms per request. ``--steps`` also times each
step of a trajectory request on its own (µs, best of 7 rounds over the same utterances): body ->
domain request, checks, synthesis and its compiled call, frames JSON.

One file over 500 lines: the four modes share the load generator, the utterances and the server
start-up, and read best side by side.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from fastapi import Request  # module level: FastAPI resolves the floor handler's annotations here
from fastapi.responses import Response

MODELS = Path(__file__).resolve().parents[1] / "models"

# the test-only stand-ins (tests/standins.py: face, clone, trajectories)
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def utterance(seconds: float = 5.0, seed: int | None = None) -> list[dict[str, float | str]]:
    """About ``seconds`` of phones (80 ms each); with ``seed``, durations jittered by up to 20 ms so
    that every seed is a different utterance (no synthesis-cache hits)."""
    cycle = ["dh", "ah", "k", "ae", "t", "s", "ae", "t", "aa", "n", "dh", "ah", "m", "ae", "t", "pau"]
    rng = np.random.default_rng(seed) if seed is not None else None
    out: list[dict[str, float | str]] = []
    t, i = 0.0, 0
    while t < seconds - 1e-9:
        d = 0.08 if rng is None else 0.08 + float(rng.uniform(-0.02, 0.02))
        d = min(d, seconds - t)
        out.append({"phone": cycle[i % len(cycle)], "start": round(t, 4), "end": round(t + d, 4)})
        t = round(t + d, 4)
        i += 1
    return out


def tiny_models(root: Path) -> Path:
    """A clone trained on lipsync.control.synthetic, with the renderer's stand-in face."""
    from lipsync.appearance import build_default_appearance
    from lipsync.clone import Clone, save_clone
    from lipsync.control import train
    from lipsync.control.synthetic import make_corpus
    from lipsync.shape import ShapeModel
    from standins import sample_params, standin_shape_model

    corpus = make_corpus(40, seed=1)
    control = train(corpus, progress=False)
    st = standin_shape_model()
    shape = ShapeModel(
        parameters=list(control.parameters),
        mean=st.mean,
        basis=st.basis,
        triangles=st.triangles,
        uv=st.uv,
        regions={k: np.asarray(v) for k, v in st.mesh.regions.items()},
    )
    appearance = build_default_appearance(
        shape, sample_params(24, len(control.parameters)), texture_size=256, image_size=256
    )
    meta = {
        "name": "synthetic",
        "frame_rate": corpus.frame_rate,
        "parameters": list(control.parameters),
        "phone_set": "arpabet",
    }
    save_clone(root / "synthetic", Clone(meta=meta, control=control, shape=shape, appearance=appearance))
    return root


class Conn:
    """One keep-alive HTTP/1.1 connection; ``request`` returns (status, body)."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.reader, self.writer = reader, writer

    @classmethod
    async def open(cls, port: int) -> Conn:
        r, w = await asyncio.open_connection("127.0.0.1", port)
        return cls(r, w)

    async def request(self, raw: bytes) -> tuple[int, bytes]:
        self.writer.write(raw)
        head = await self.reader.readuntil(b"\r\n\r\n")
        status = int(head.split(b" ", 2)[1])
        length = 0
        for line in head.split(b"\r\n")[1:]:
            if line[:15].lower() == b"content-length:":
                length = int(line[15:])
        body = await self.reader.readexactly(length)
        return status, body

    def close(self) -> None:
        self.writer.close()


def raw_request(method: str, path: str, body: bytes = b"", ctype: str = "application/json") -> bytes:
    head = (
        f"{method} {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: {ctype}\r\n"
        f"Content-Length: {len(body)}\r\n\r\n"
    )
    return head.encode() + body


async def closed_loop(
    port: int, raws: bytes | list[bytes], n: int, concurrency: int
) -> tuple[float, np.ndarray]:
    """``n`` requests (cycling through ``raws``) over ``concurrency`` connections, each sending its
    next request on the last reply."""
    pool = [raws] if isinstance(raws, bytes) else raws
    conns = [await Conn.open(port) for _ in range(concurrency)]
    lat: list[float] = []
    remaining = n

    async def worker(c: Conn) -> None:
        nonlocal remaining
        while remaining > 0:
            remaining -= 1
            raw = pool[remaining % len(pool)]
            t = time.perf_counter()
            status, _ = await c.request(raw)
            lat.append(time.perf_counter() - t)
            assert status == 200, status

    t0 = time.perf_counter()
    await asyncio.gather(*(worker(c) for c in conns))
    wall = time.perf_counter() - t0
    for c in conns:
        c.close()
    return n / wall, np.array(lat)


async def open_loop(port: int, raws: list[bytes], rate: float, n: int, pool: int = 32) -> np.ndarray:
    """``n`` requests sent at ``rate`` per second on schedule; latency from the scheduled time.

    One dispatcher starts each request's task at its time, rather than all ``n`` tasks at once each
    sleeping until its time: starting thousands of tasks takes the load generator ~0.5 s of CPU on
    a slow host, during which the first requests would leave late and their lateness would count
    as the server's latency (/healthz at half its own rate: p99 312 ms that way, 4.1 ms this way)."""
    free: asyncio.Queue[Conn] = asyncio.Queue()
    for _ in range(pool):
        free.put_nowait(await Conn.open(port))
    lat: list[float] = []

    async def one(i: int, scheduled: float) -> None:
        c = await free.get()
        status, _ = await c.request(raws[i % len(raws)])
        lat.append(time.perf_counter() - scheduled)
        free.put_nowait(c)
        assert status == 200, status

    tasks = []
    t0 = time.perf_counter()
    for i in range(n):
        scheduled = t0 + i / rate
        delay = scheduled - time.perf_counter()
        if delay > 0:
            await asyncio.sleep(delay)
        tasks.append(asyncio.ensure_future(one(i, scheduled)))
    await asyncio.gather(*tasks)
    while not free.empty():
        free.get_nowait().close()
    return np.array(lat)


def wait_ready(port: int, timeout: float = 120.0) -> str:
    """Wait until the server on ``port`` serves its clones and its renderer has settled (ready,
    failed or disabled); its default speaker.

    Plain ``/readyz`` is ready while the render workers still start: they share the server's CPU
    (its affinity is theirs) and took ~0.9 s of it during the first 2,000 /healthz requests, which
    then ran at half the rate of the next rounds."""
    import httpx

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            r = httpx.get(f"http://127.0.0.1:{port}/readyz", timeout=2)
            renderer = r.json().get("capabilities", {}).get("renderer", {}).get("state")
            if r.status_code == 200 and renderer != "starting":
                return str(httpx.get(f"http://127.0.0.1:{port}/v1/speakers").json()["default"])
        except (httpx.HTTPError, ValueError):
            pass
        time.sleep(0.2)
    raise SystemExit(f"the server on port {port} did not become ready")


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of process ``pid`` and its threads (Linux ``/proc``), in seconds."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def ms(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q) * 1000)


def load(args: argparse.Namespace) -> None:
    """``--mode load``."""
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    pin = not args.no_pin and len(cpus) >= 2

    tmp = Path(tempfile.mkdtemp(prefix="lipsync-bench-"))
    models = args.models
    if models is None:
        default = Path(__file__).resolve().parents[1] / "models"
        models = default if (default / "jd3" / "manifest.json").is_file() else tiny_models(tmp)
    port = free_port()
    env = {**os.environ, "PYOPENGL_PLATFORM": os.environ.get("PYOPENGL_PLATFORM", "osmesa")}
    server = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "lipsync.cli",
            "serve",
            "--models",
            str(models),
            "--port",
            str(port),
            "--grpc-port",
            "-1",
            "--workers",
            str(args.workers),
            "--log-level",
            "warning",
        ],
        env=env,
        # the server process (its threads and render workers inherit it) on one core, the load
        # generator on another, so the two do not migrate across each other's caches; every phase
        # has the same two cores
        preexec_fn=(lambda: os.sched_setaffinity(0, {cpus[0]})) if pin else None,
    )
    if pin:
        os.sched_setaffinity(0, {cpus[1]})
    try:
        import httpx

        speaker = wait_ready(port)
        phones = utterance(5.0)

        def traj_request(ph: list[dict[str, float | str]]) -> bytes:
            return raw_request(
                "POST", "/v1/trajectories", json.dumps({"speaker": speaker, "phones": ph}).encode()
            )

        n, c = args.requests, args.concurrency
        repeated = [traj_request(phones)]
        seeds = iter(range(10**9))  # every distinct request is used once: no cache hits
        noop = raw_request("GET", "/v1/noop")
        healthz = raw_request("GET", "/healthz")  # issue 18's yardstick (no auth check, no body)
        print(
            f"server: lipsync serve --models {models} --workers {args.workers} (speaker {speaker}), "
            f"cpus {os.cpu_count()}; "
            f"{n} requests x {args.rounds} rounds, {c} connections; 5-s utterance = {len(phones)} phones; "
            + (f"server on CPU {cpus[0]}, load generator on CPU {cpus[1]}" if pin else "unpinned")
        )

        def distinct(k: int) -> list[bytes]:
            return [traj_request(utterance(5.0, next(seeds))) for _ in range(k)]

        asyncio.run(closed_loop(port, noop, min(500, n), c))  # warm-up
        asyncio.run(closed_loop(port, distinct(100), 100, c))
        # Interleaved rounds, medians reported: the CPUs are shared, so load from elsewhere hits every
        # endpoint alike instead of whichever phase it happens to coincide with.
        runs: dict[str, list[tuple[float, np.ndarray]]] = {
            "healthz": [], "noop": [], "distinct": [], "repeated": []}
        # CPU time per request of the server process and of this load generator: what each request
        # costs whatever else shares the cores (the throughput ratio also pays for the client)
        cpu: dict[str, list[tuple[float, float]]] = {k: [] for k in runs}

        def measured(key: str, raws: bytes | list[bytes]) -> None:
            s0, c0 = cpu_seconds(server.pid), time.process_time()
            runs[key].append(asyncio.run(closed_loop(port, raws, n, c)))
            cpu[key].append(((cpu_seconds(server.pid) - s0) / n, (time.process_time() - c0) / n))

        for _ in range(args.rounds):
            measured("healthz", healthz)
            measured("noop", noop)
            measured("distinct", distinct(n))
            measured("repeated", repeated)
        rps = {k: float(np.median([r for r, _ in v])) for k, v in runs.items()}
        lat = {k: np.concatenate([x for _, x in v]) for k, v in runs.items()}
        labels = {
            "healthz": "GET /healthz",
            "noop": "GET /v1/noop",
            "distinct": "POST /v1/trajectories, distinct 5-s utterances",
            "repeated": "POST /v1/trajectories, one 5-s utterance repeated (synthesis cache)",
        }
        for k, label in labels.items():
            # each round's ratio pairs phases run back to back, which cancels most of the drift
            paired = [t / n0 for (t, _), (n0, _) in zip(runs[k], runs["noop"], strict=True)]
            paired_h = [t / n0 for (t, _), (n0, _) in zip(runs[k], runs["healthz"], strict=True)]
            ratio = "" if k in ("noop", "healthz") else (
                f"  = {100 * float(np.median(paired)):.0f} % of no-op, "
                f"{100 * float(np.median(paired_h)):.0f} % of /healthz (target >= 45 %)")
            rounds = ", ".join(f"{r:.0f}" for r, _ in runs[k])
            print(
                f"{label:70s} {rps[k]:7.0f} req/s  p50 {ms(lat[k], 50):6.2f} ms  p99 {ms(lat[k], 99):6.2f} ms"
                f"{ratio}  [rounds {rounds}]"
            )
        for k, label in labels.items():
            srv = 1e3 * float(np.median([a for a, _ in cpu[k]]))
            cli = 1e3 * float(np.median([b for _, b in cpu[k]]))
            print(f"CPU per request, {label:55s} server {srv:6.3f} ms  load generator {cli:6.3f} ms")
        for base in ("healthz", "noop"):
            rate = rps[base] / 2
            count = min(n, int(rate * 5))
            # the yardstick itself at half its own rate first: what the host and this load
            # generator add to any route's tail at that utilisation
            control = {"healthz": [healthz], "noop": [noop]}[base]
            for k, raws in ((base, control), ("distinct", distinct(count)), ("repeated", repeated)):
                lo = asyncio.run(open_loop(port, raws, rate, count))
                print(
                    f"open loop at {rate:.0f} req/s (half {labels[base]}), {k}: p50 {ms(lo, 50):7.2f} ms  "
                    f"p99 {ms(lo, 99):7.2f} ms (target p99 < 20 ms)"
                )
        # below saturation: where a distinct-utterance load still gets sentence-scale latencies
        rate = 0.8 * rps["distinct"]
        count = min(n, int(rate * 5))
        lo = asyncio.run(open_loop(port, distinct(count), rate, count))
        print(
            f"open loop at {rate:.0f} req/s (80 % of the distinct closed loop), distinct: "
            f"p50 {ms(lo, 50):7.2f} ms  p99 {ms(lo, 99):7.2f} ms"
        )

        render_body = {"speaker": speaker, "phones": phones, "size": 512, "fps": 25}
        times = []
        r = None
        with httpx.Client(timeout=300) as client:
            for _ in range(args.renders):
                t = time.perf_counter()
                r = client.post(f"http://127.0.0.1:{port}/v1/render", json=render_body)
                times.append(time.perf_counter() - t)
                if r.status_code != 200:
                    raise SystemExit(f"render failed: {r.status_code} {r.text[:300]}")
        arr = np.array(times)
        if r is not None:
            print(
                f"POST /v1/render 5s 512px 25fps: {args.renders} renders, p50 {np.median(arr):.2f} s, "
                f"max {arr.max():.2f} s ({5.0 / np.median(arr):.2f}x real time), "
                f"{len(r.content) / 1e3:.0f} kB"
            )
    finally:
        server.terminate()
        server.wait(60)


def ab(args: argparse.Namespace) -> None:
    """``--mode ab``."""
    cpus = sorted(os.sched_getaffinity(0))
    pin = len(cpus) >= 2
    servers: list[tuple[Path, subprocess.Popen[bytes], int]] = []
    try:
        for tree in args.trees:
            port = free_port()
            env = {**os.environ, "PYTHONPATH": str(tree.resolve()),
                   "PYOPENGL_PLATFORM": os.environ.get("PYOPENGL_PLATFORM", "osmesa")}
            proc = subprocess.Popen(
                [sys.executable, "-m", "lipsync.cli", "serve", "--models", str(args.models),
                 "--port", str(port), "--grpc-port", "-1", "--workers", "1", "--log-level", "warning"],
                env=env, preexec_fn=(lambda: os.sched_setaffinity(0, {cpus[0]})) if pin else None)
            servers.append((tree, proc, port))
        if pin:
            os.sched_setaffinity(0, {cpus[1]})
        speaker = [wait_ready(port) for _, _, port in servers][0]
        seeds = iter(range(10**9))
        n, c = args.requests, args.concurrency

        def distinct(k: int) -> list[bytes]:
            out = []
            for _ in range(k):
                body = {"speaker": speaker, "phones": utterance(5.0, next(seeds))}
                out.append(raw_request("POST", "/v1/trajectories", json.dumps(body).encode()))
            return out

        noop = raw_request("GET", "/v1/noop")
        for _, _, port in servers:  # warm-up
            asyncio.run(closed_loop(port, distinct(300), 300, c))
            asyncio.run(closed_loop(port, noop, 300, c))
        cpu: dict[tuple[int, str], list[float]] = {}
        rps: dict[tuple[int, str], list[float]] = {}
        for r in range(args.rounds):
            order = list(enumerate(servers))
            for i, (_, proc, port) in order if r % 2 == 0 else order[::-1]:
                for phase in ("noop", "distinct"):
                    raws = noop if phase == "noop" else distinct(n)
                    s0 = cpu_seconds(proc.pid)
                    rps.setdefault((i, phase), []).append(asyncio.run(closed_loop(port, raws, n, c))[0])
                    cpu.setdefault((i, phase), []).append((cpu_seconds(proc.pid) - s0) / n)
        print(f"{n} requests x {args.rounds} rounds per phase and version, {c} connections, "
              + (f"servers on CPU {cpus[0]}, load generator on CPU {cpus[1]}" if pin else "unpinned"))
        for i, (tree, _, _) in enumerate(servers):
            ratio = np.median([a / b for a, b in zip(rps[(i, "distinct")], rps[(i, "noop")], strict=True)])
            rounds = ", ".join(f"{1e3 * x:.3f}" for x in cpu[(i, "distinct")])
            noop_ms = 1e3 * np.median(cpu[(i, "noop")])
            print(f"{str(tree):40s} server CPU per request: no-op {noop_ms:.3f} ms, "
                  f"distinct 5-s utterance {1e3 * np.median(cpu[(i, 'distinct')]):.3f} ms [{rounds}]; "
                  f"throughput {100 * ratio:.0f} % of the no-op")
    finally:
        for _, proc, _ in servers:
            proc.terminate()
        for _, proc, _ in servers:
            proc.wait(60)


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


def floor(args: argparse.Namespace) -> None:
    """``--mode floor``."""
    if args.serve is not None:
        serve(args.models, args.serve)
        return

    cpus = sorted(os.sched_getaffinity(0))
    pin = len(cpus) >= 2
    port = free_port()
    server = subprocess.Popen(
        [sys.executable, __file__, "--mode", "floor", "--models", str(args.models), "--serve", str(port)],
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


def inprocess(args: argparse.Namespace) -> None:
    """``--mode inprocess``."""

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


#: each mode's defaults where they differ (as the four scripts this one replaces had them)
DEFAULTS: dict[str, dict[str, Any]] = {
    "load": {"requests": 3000, "rounds": 3, "models": None},
    "ab": {"requests": 2000, "rounds": 6, "models": MODELS},
    "floor": {"requests": 2000, "rounds": 5, "models": MODELS},
    "inprocess": {"requests": 500, "models": MODELS},
}
MODES: dict[str, Callable[[argparse.Namespace], None]] = {"load": load, "ab": ab, "floor": floor,
                                                          "inprocess": inprocess}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mode", choices=list(MODES), default="load")
    ap.add_argument("trees", nargs="*", type=Path, help="ab: directories holding the lipsync package")
    ap.add_argument("--models", type=Path, default=None)
    ap.add_argument("--requests", type=int, default=None)
    ap.add_argument("--concurrency", type=int, default=8)
    ap.add_argument("--rounds", type=int, default=None, help="interleaved rounds of the phases")
    ap.add_argument("--renders", type=int, default=3, help="load: renders timed")
    ap.add_argument("--no-pin", action="store_true",
                    help="load: leave the server and this load generator free to share every core (default: "
                    "server on the first CPU, load generator on the second, when there are two)")
    ap.add_argument("--workers", type=int, default=1,
                    help="load: uvicorn worker processes of the server (lipsync serve --workers)")
    ap.add_argument("--speaker", default="jd3", help="inprocess: the speaker")
    ap.add_argument("--repeats", type=int, default=3, help="inprocess: rounds, the best reported")
    ap.add_argument("--steps", action="store_true", help="inprocess: time each step of a request too")
    ap.add_argument("--serve", type=int, default=None, help=argparse.SUPPRESS)  # floor's server process
    args = ap.parse_args()
    for k, v in DEFAULTS[args.mode].items():
        if getattr(args, k, None) is None:
            setattr(args, k, v)
    if args.mode == "ab" and not args.trees:
        ap.error("--mode ab needs one or more source trees")
    if args.mode == "floor" and args.serve is not None:
        serve(args.models, args.serve)
        return
    MODES[args.mode](args)


if __name__ == "__main__":
    main()
