"""Throughput and latency of the REST service, loading 127.0.0.1 only, with bounded loops.

    python benchmarks/service.py [--models DIR] [--requests 3000] [--concurrency 8] [--rounds 3] [--renders 3]
                                 [--no-pin] [--workers 1]

Starts ``lipsync serve`` in a subprocess (default clone models/jd3 when present, else a tiny clone
trained on a synthetic corpus), then measures with a minimal keep-alive HTTP/1.1 client (asyncio
streams, so the load generator costs little of the shared CPUs):

1. ``GET /v1/noop`` closed loop (the stack's ceiling: same app, middleware and auth check);
2. ``POST /v1/trajectories`` of a 5-second utterance, same closed loop; the ratio to 1. (target >= 50 %);
3. the trajectories open loop at half the no-op throughput: p50 / p99 (target p99 < 20 ms), latency
   measured from each request's scheduled send time (no coordinated omission);
4. ``POST /v1/render`` of the same utterance at 512 px, 25 fps, one at a time.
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
from pathlib import Path

import numpy as np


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
    from lipsync.render.demo import sample_params, standin_shape_model
    from lipsync.shape import ShapeModel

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
    """``n`` requests sent at ``rate`` per second on schedule; latency from the scheduled time."""
    free: asyncio.Queue[Conn] = asyncio.Queue()
    for _ in range(pool):
        free.put_nowait(await Conn.open(port))
    lat: list[float] = []
    t0 = time.perf_counter()

    async def one(i: int) -> None:
        scheduled = t0 + i / rate
        delay = scheduled - time.perf_counter()
        if delay > 0:
            await asyncio.sleep(delay)
        c = await free.get()
        status, _ = await c.request(raws[i % len(raws)])
        lat.append(time.perf_counter() - scheduled)
        free.put_nowait(c)
        assert status == 200, status

    await asyncio.gather(*(one(i) for i in range(n)))
    while not free.empty():
        free.get_nowait().close()
    return np.array(lat)


def wait_ready(port: int, timeout: float = 120.0) -> str:
    """Wait until the server on ``port`` answers ``/readyz`` with 200; its default speaker."""
    import httpx

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/readyz", timeout=2).status_code == 200:
                return str(httpx.get(f"http://127.0.0.1:{port}/v1/speakers").json()["default"])
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise SystemExit(f"the server on port {port} did not become ready")


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of process ``pid`` and its threads (Linux ``/proc``), in seconds."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def ms(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q) * 1000)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", type=Path, default=None)
    ap.add_argument("--requests", type=int, default=3000)
    ap.add_argument("--concurrency", type=int, default=8)
    ap.add_argument("--renders", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=3, help="interleaved no-op / trajectories rounds")
    ap.add_argument("--no-pin", action="store_true",
                    help="leave the server and this load generator free to share every core (default: "
                    "server on the first CPU, load generator on the second, when there are two)")
    ap.add_argument("--workers", type=int, default=1,
                    help="uvicorn worker processes of the server (lipsync serve --workers)")
    args = ap.parse_args()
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
        runs: dict[str, list[tuple[float, np.ndarray]]] = {"noop": [], "distinct": [], "repeated": []}
        # CPU time per request of the server process and of this load generator: what each request
        # costs whatever else shares the cores (the throughput ratio also pays for the client)
        cpu: dict[str, list[tuple[float, float]]] = {k: [] for k in runs}

        def measured(key: str, raws: bytes | list[bytes]) -> None:
            s0, c0 = cpu_seconds(server.pid), time.process_time()
            runs[key].append(asyncio.run(closed_loop(port, raws, n, c)))
            cpu[key].append(((cpu_seconds(server.pid) - s0) / n, (time.process_time() - c0) / n))

        for _ in range(args.rounds):
            measured("noop", noop)
            measured("distinct", distinct(n))
            measured("repeated", repeated)
        rps = {k: float(np.median([r for r, _ in v])) for k, v in runs.items()}
        lat = {k: np.concatenate([x for _, x in v]) for k, v in runs.items()}
        labels = {
            "noop": "GET /v1/noop",
            "distinct": "POST /v1/trajectories, distinct 5-s utterances",
            "repeated": "POST /v1/trajectories, one 5-s utterance repeated (synthesis cache)",
        }
        for k, label in labels.items():
            # each round's ratio pairs phases run back to back, which cancels most of the drift
            paired = [t / n0 for (t, _), (n0, _) in zip(runs[k], runs["noop"], strict=True)]
            ratio = (
                "" if k == "noop" else f"  = {100 * float(np.median(paired)):.0f} % of no-op (target >= 50 %)"
            )
            rounds = ", ".join(f"{r:.0f}" for r, _ in runs[k])
            print(
                f"{label:70s} {rps[k]:7.0f} req/s  p50 {ms(lat[k], 50):6.2f} ms  p99 {ms(lat[k], 99):6.2f} ms"
                f"{ratio}  [rounds {rounds}]"
            )
        for k, label in labels.items():
            srv = 1e3 * float(np.median([a for a, _ in cpu[k]]))
            cli = 1e3 * float(np.median([b for _, b in cpu[k]]))
            print(f"CPU per request, {label:55s} server {srv:6.3f} ms  load generator {cli:6.3f} ms")
        rate = rps["noop"] / 2
        count = min(n, int(rate * 5))
        for k, raws in (("distinct", distinct(count)), ("repeated", repeated)):
            lo = asyncio.run(open_loop(port, raws, rate, count))
            print(
                f"open loop at {rate:.0f} req/s (half the no-op), {k}: p50 {ms(lo, 50):7.2f} ms  "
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


if __name__ == "__main__":
    main()
