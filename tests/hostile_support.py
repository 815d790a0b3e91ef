"""The twelve hostile-client attacks of issue 19, against a real ``lipsync serve`` on loopback, at a
scale the caller picks: ``tests/api/test_hostile.py`` runs them small (each but attack 7 still fails on
the code before issue 19's work), ``benchmarks/hostile.py`` at the issue's full scale. Each attack returns an
:class:`Outcome` (what the service did) while a :class:`Probe` measures ``/healthz`` and a small
trajectory request meanwhile. Loopback only; every wait is bounded.

Attacks 10 and 11 (render-pool health, temp dir) are in-process tests:
``tests/api/test_hostile.py::test_10_...`` (a real render worker) and ``tests/core/test_limits.py`` (the
temp dir; root ignores permissions, so it is simulated by a missing directory).

One file over 500 lines: the attacks share the server, the probe process and the raw HTTP/1.1
reader, and read best side by side (as ``benchmarks/service.py``'s modes do).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import resource
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
from lipsync.api.http.edge import DROPPED
from service_support import PHONES, free_port

ROOT = Path(__file__).resolve().parents[1]
SMALL_BODY = {"phones": PHONES}


def phones(n: int, step: float = 0.024) -> list[dict[str, Any]]:
    """``n`` timed phones of ``step`` seconds (a pause at both ends)."""
    names = ["pau"] + [("p", "aa", "m", "iy", "s")[i % 5] for i in range(n - 2)] + ["pau"]
    return [
        {"phone": p, "start": round(i * step, 6), "end": round((i + 1) * step, 6)}
        for i, p in enumerate(names)
    ]


# ---------------------------------------------------------------------------------------------------
# the server


class Server:
    """``lipsync serve`` in a subprocess (REST on a free port, gRPC on port 0), ``env`` its limits."""

    def __init__(self, models: Path, env: dict[str, str] | None = None, workers: int = 0) -> None:
        self.port = free_port()
        full = {**os.environ, "PYTHONPATH": f"{ROOT / 'service'}:{ROOT / 'clients'}", **(env or {})}
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "lipsync.cli",
                "serve",
                "--models",
                str(models),
                "--port",
                str(self.port),
                "--grpc-port",
                "0",
                "--workers",
                str(workers),
                "--log-level",
                "warning",
            ],
            env=full,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.url = f"http://127.0.0.1:{self.port}"
        self.log: list[str] = []
        self.grpc_port = 0
        found = threading.Event()

        def read() -> None:
            assert self.proc.stdout is not None
            for line in self.proc.stdout:
                self.log.append(line)
                m = re.search(r"gRPC on [\d.]+:(\d+)", line)
                if m:
                    self.grpc_port = int(m.group(1))
                    found.set()

        threading.Thread(target=read, daemon=True).start()
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and self.proc.poll() is None:
            with contextlib.suppress(httpx.HTTPError):
                if found.is_set() and httpx.get(self.url + "/healthz", timeout=1).status_code == 200:
                    break
            time.sleep(0.1)
        else:
            self.stop()
            raise RuntimeError("lipsync serve did not start:\n" + "".join(self.log[-30:]))
        self.client = httpx.Client(base_url=self.url, timeout=30)

    def rss_mb(self) -> float:
        with open(f"/proc/{self.proc.pid}/status") as f:
            kb = next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))
        return kb / 1024

    def channel(self, small_window: bool = False) -> Any:
        """A channel to the gRPC port; ``small_window``: HTTP/2's initial 64-KiB window, without the
        growth of BDP probing (a client that does not read then stops the sender sooner)."""
        import grpc

        options = [("grpc.http2.bdp_probe", 0)] if small_window else []
        return grpc.insecure_channel(f"127.0.0.1:{self.grpc_port}", options=options)

    def stop(self, sig: int = signal.SIGTERM, wait: float = 60.0) -> float:
        """Send ``sig``; seconds until the process exited (killed after ``wait``)."""
        t0 = time.monotonic()
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(wait)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        return time.monotonic() - t0


# ---------------------------------------------------------------------------------------------------
# what happens meanwhile


@dataclass
class Probe:
    """``/healthz`` and a small trajectory request, each every ``every`` s, on their own
    connections, while an attack runs; latencies in ms, statuses counted (0: no answer). The probes
    run in a process of their own, so that the attacker's work (building and reading megabytes of
    JSON in this process) does not hold them back behind its GIL."""

    url: str
    every: float = 0.05
    health_ms: list[float] = field(default_factory=list)
    small_ms: list[float] = field(default_factory=list)
    statuses: Counter[int] = field(default_factory=Counter)

    def __post_init__(self) -> None:
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")
        self._stop = ctx.Event()
        self._results: Any = ctx.Queue()
        self._proc = ctx.Process(
            target=_probe_loop, args=(self.url, self.every, self._stop, self._results), daemon=True
        )

    def __enter__(self) -> Probe:
        self._proc.start()
        kind, _, _ = self._results.get(timeout=120)  # the probe process is up and has answered once
        assert kind == "ready"
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        _, health, small = self._results.get(timeout=120)
        self._proc.join(15)
        for ms, code in health:
            self.health_ms.append(ms)
            self.statuses[code] += 1
        for ms, code in small:
            self.small_ms.append(ms)
            self.statuses[code] += 1

    @staticmethod
    def _pct(xs: list[float], q: float) -> float:
        if not xs:
            return float("nan")
        s = sorted(xs)
        return s[min(len(s) - 1, int(q * len(s)))]

    def summary(self) -> str:
        return (
            f"healthz p50 {self._pct(self.health_ms, 0.5):.1f} p99 {self._pct(self.health_ms, 0.99):.1f} "
            f"max {max(self.health_ms, default=float('nan')):.0f} ms (n={len(self.health_ms)}); small "
            f"trajectory p50 {self._pct(self.small_ms, 0.5):.1f} p99 {self._pct(self.small_ms, 0.99):.1f} ms"
            f" (n={len(self.small_ms)}); statuses {dict(self.statuses)}"
        )


def _probe_loop(url: str, every: float, stop: Any, results: Any) -> None:
    """The probe process: two threads (``/healthz``, a small trajectory) until ``stop``."""
    got: dict[str, list[tuple[float, int]]] = {"health": [], "small": []}

    def loop(kind: str) -> None:
        with httpx.Client(base_url=url, timeout=10) as c:
            while not stop.is_set():
                t0 = time.perf_counter()
                try:
                    r = c.get("/healthz") if kind == "health" else c.post("/v1/trajectories", json=SMALL_BODY)
                    code = r.status_code
                except httpx.HTTPError:
                    code = 0
                got[kind].append(((time.perf_counter() - t0) * 1000, code))
                stop.wait(every)

    with httpx.Client(base_url=url, timeout=10) as c:  # warm: connections and the first answer
        c.get("/healthz")
    results.put(("ready", [], []))
    threads = [threading.Thread(target=loop, args=(k,)) for k in got]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    results.put(("done", got["health"], got["small"]))


@dataclass
class Outcome:
    """What the service did with one attack."""

    name: str
    statuses: Counter[Any] = field(default_factory=Counter)
    largest_body: int = 0
    cut_streams: int = 0
    notes: list[str] = field(default_factory=list)

    def line(self) -> str:
        return (
            f"{self.name}: statuses {dict(self.statuses)}, largest answer {self.largest_body} B, "
            f"cut streams {self.cut_streams}; " + "; ".join(self.notes)
        )


# ---------------------------------------------------------------------------------------------------
# the attacks (issue 19's numbering)


def a1_cost(
    srv: Server, n_phones: int, concurrent: int, rate: float = 1000.0, over_target: str = "oculus"
) -> Outcome:
    """1. Oculus visemes of ``n_phones`` at ``rate`` Hz (O(frames x phones) before), ``concurrent``
    at once, and the issue's request over the cost budget: 5,000 phones (120 s) at 1,000 Hz as
    ``over_target``."""
    out = Outcome("1 cost")
    body = {"phones": phones(n_phones), "frame_rate": rate, "target": "oculus"}

    def one() -> None:
        t0 = time.perf_counter()
        r = httpx.post(srv.url + "/v1/trajectories", json=body, timeout=120)
        out.statuses[r.status_code] += 1
        out.notes.append(f"{r.status_code} in {time.perf_counter() - t0:.2f} s")
        if r.status_code != 200:
            out.largest_body = max(out.largest_body, len(r.content))

    threads = [threading.Thread(target=one) for _ in range(concurrent)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(180)
    r = srv.client.post(
        "/v1/trajectories", json={"phones": phones(5000), "frame_rate": 1000.0, "target": over_target}
    )
    out.statuses[f"over-budget {r.status_code}"] += 1
    out.largest_body = max(out.largest_body, len(r.content))
    out.notes.append("over-budget: " + (r.json().get("errors") or [{}])[0].get("reason", "")[:120])
    return out


def a2_grpc_unread(srv: Server, calls: int, wait: float) -> Outcome:
    """2. ``calls`` StreamTrajectories that never read (a 60-s utterance at 1,000 Hz each), then a
    health check and ListSpeakers; then whether the unread calls were ended."""
    import grpc
    from grpc_health.v1 import health_pb2, health_pb2_grpc
    from lipsync.api.proto.lipsync.v1 import lipsync_pb2 as pb
    from lipsync.api.proto.lipsync.v1 import lipsync_pb2_grpc as pb_grpc

    out = Outcome("2 grpc unread streams")
    ch = srv.channel(small_window=True)
    stub = pb_grpc.LipsyncStub(ch)
    req = pb.TrajectoryRequest(
        utterance=pb.Utterance(
            frame_rate=1000.0, phones=pb.PhoneList(phones=[pb.Phone(**p) for p in phones(2500)])
        ),
        chunk_frames=50,
    )
    opened = [stub.StreamTrajectories(req, timeout=120) for _ in range(calls)]
    time.sleep(1.0)
    t0 = time.perf_counter()
    try:
        h = health_pb2_grpc.HealthStub(ch).Check(health_pb2.HealthCheckRequest(service=""), timeout=5)
        out.statuses[f"health {health_pb2.HealthCheckResponse.ServingStatus.Name(h.status)}"] += 1
        stub.ListSpeakers(pb.ListSpeakersRequest(), timeout=5)
        out.statuses["ListSpeakers OK"] += 1
    except grpc.RpcError as exc:
        out.statuses[f"probe {exc.code().name}"] += 1
    out.notes.append(f"health + ListSpeakers in {(time.perf_counter() - t0) * 1000:.0f} ms")
    time.sleep(wait)  # the server's send timeout and a margin
    for call in opened:
        try:
            n = sum(1 for _ in call)
            out.statuses[f"read all ({n} messages)"] += 1
        except grpc.RpcError as exc:
            out.statuses[exc.code().name] += 1
            md = dict(exc.trailing_metadata() or ())
            out.largest_body = max(out.largest_body, len(md.get("lipsync-problem-bin", b"")))
    ch.close()
    return out


def a3_live_streams(srv: Server, http_streams: int) -> Outcome:
    """3. ``http_streams`` idle HTTP live streams (the server's limit is below), and one idle gRPC
    StreamUtterance: what each got and when."""
    import grpc
    from lipsync.api.proto.lipsync.v1 import lipsync_pb2 as pb
    from lipsync.api.proto.lipsync.v1 import lipsync_pb2_grpc as pb_grpc

    out = Outcome("3 idle live streams")
    socks = []
    for _ in range(http_streams):
        s = socket.create_connection(("127.0.0.1", srv.port), timeout=60)
        s.sendall(
            b"POST /v1/trajectories/stream HTTP/1.1\r\nHost: x\r\nContent-Type: application/x-ndjson\r\n"
            b"Transfer-Encoding: chunked\r\n\r\n" + _chunk(b'{"phones": []}\n')
        )
        socks.append(s)
    t0 = time.monotonic()
    for s in socks:
        status, body, complete = read_http(s)
        out.statuses[f"http {status}"] += 1
        out.largest_body = max(out.largest_body, len(body))
        out.cut_streams += not complete
        if status == 200:
            last = json.loads(body.strip().splitlines()[-1])
            out.statuses[f"http last line {last['type']} {last.get('problem', {}).get('status')}"] += 1
    out.notes.append(f"HTTP streams answered within {time.monotonic() - t0:.1f} s")

    def idle() -> Iterator[Any]:
        yield pb.StreamUtteranceRequest(options=pb.StreamOptions())
        time.sleep(60)

    ch = srv.channel()
    t0 = time.monotonic()
    try:
        list(pb_grpc.LipsyncStub(ch).StreamUtterance(idle(), timeout=60))
        out.statuses["grpc OK"] += 1
    except grpc.RpcError as exc:
        out.statuses[f"grpc {exc.code().name}"] += 1
    out.notes.append(f"gRPC idle stream ended after {time.monotonic() - t0:.1f} s")
    ch.close()
    return out


def a4_unread_answers(
    srv: Server, clients: int, seconds: float, wait: float, target: str = "oculus",
    drops: int | None = None,
) -> Outcome:
    """4. ``clients`` that ask for a large answer (``seconds`` at 1,000 Hz as ``target``) and never
    read it; after the send timeout, whether each connection was dropped, and the server's RSS.
    They read after ``wait`` seconds, or as soon as the server has logged ``drops`` dropped answers
    (the answers are computed one after another, so how long that takes depends on the machine)."""
    out = Outcome("4 unread answers")
    body = json.dumps(
        {"phones": phones(int(seconds / 0.024)), "frame_rate": 1000.0, "target": target}
    ).encode()
    rss0 = srv.rss_mb()
    logged = len(srv.log)
    socks = []
    for _ in range(clients):
        s = socket.socket()
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # the kernel must not absorb the answer
        s.connect(("127.0.0.1", srv.port))
        s.sendall(
            b"POST /v1/trajectories HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            b"Content-Length: %d\r\n\r\n" % len(body) + body
        )
        socks.append(s)
    deadline = time.monotonic() + wait  # the server's send timeout and a margin
    while time.monotonic() < deadline and (
        drops is None or sum(DROPPED in line for line in srv.log[logged:]) < drops
    ):
        time.sleep(0.1)
    out.notes.append(f"server RSS {rss0:.0f} -> {srv.rss_mb():.0f} MB while held")
    for s in socks:
        status, data, complete = read_http(s)
        out.statuses["dropped" if not complete else f"complete {status}"] += 1
        out.notes.append(f"{len(data)} B read")
        s.close()
    time.sleep(0.5)
    out.notes.append(f"RSS after {srv.rss_mb():.0f} MB")
    return out


def a5_slow_headers(srv: Server, sockets: int) -> Outcome:
    """5. ``sockets`` connections that never finish their headers; how (and when) they ended."""
    out = Outcome("5 unfinished headers")
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft < sockets + 256 and (hard == resource.RLIM_INFINITY or hard >= sockets + 256):
        resource.setrlimit(resource.RLIMIT_NOFILE, (sockets + 256, hard))
    socks = []
    for _ in range(sockets):
        try:
            s = socket.create_connection(("127.0.0.1", srv.port), timeout=30)
        except OSError as exc:
            out.statuses[f"connect {type(exc).__name__}"] += 1
            continue
        s.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Slow: ")
        socks.append(s)
    t0 = time.monotonic()
    for s in socks:
        try:
            first = s.recv(64)
            out.statuses[first.split(b"\r\n")[0].decode() or "closed"] += 1
        except OSError as exc:
            out.statuses[type(exc).__name__] += 1
        s.close()
    out.notes.append(f"all ended within {time.monotonic() - t0:.1f} s")
    return out


def a6_error_bodies(srv: Server, bad_lines: int, string_mb: int) -> Outcome:
    """6. A label of ``bad_lines`` bad lines; one of 20,000 (within the line limit: every line
    parsed, REST and gRPC answers compared); a ``string_mb``-MB string field."""
    import grpc
    from lipsync.api.proto.lipsync.v1 import lipsync_pb2 as pb
    from lipsync.api.proto.lipsync.v1 import lipsync_pb2_grpc as pb_grpc

    out = Outcome("6 error bodies")
    rest: dict[str, Any] = {}
    for n in (bad_lines, 20_000):
        text = "".join(f"x y z{i}\n" for i in range(n))
        t0 = time.perf_counter()
        r = srv.client.post(
            "/v1/trajectories", content=text.encode(), headers={"Content-Type": "text/x-htk-label"}
        )
        out.statuses[f"{n} bad lines {r.status_code}"] += 1
        out.largest_body = max(out.largest_body, len(r.content))
        rest = r.json()
        last = (rest.get("errors") or [{}])[-1].get("reason", "")
        out.notes.append(
            f"{n} bad lines: {len(r.content)} B in {time.perf_counter() - t0:.1f} s, last entry {last[:90]!r}"
        )
    ch = srv.channel()
    try:
        pb_grpc.LipsyncStub(ch).Trajectories(
            pb.TrajectoryRequest(utterance=pb.Utterance(labels=pb.Labels(format="htk", text=text))),
            timeout=60,
        )
    except grpc.RpcError as exc:
        got = json.loads(dict(exc.trailing_metadata() or ())["lipsync-problem-bin"])
        out.statuses[f"grpc {exc.code().name}"] += 1
        out.statuses["same problem on both" if got == rest else "problems differ"] += 1
    ch.close()
    r = srv.client.post("/v1/trajectories", json={"speaker": "x" * (string_mb << 20), "phones": PHONES})
    out.statuses[f"long string {r.status_code}"] += 1
    out.largest_body = max(out.largest_body, len(r.content))
    return out


def a7_large_body(srv: Server, n_phones: int) -> Outcome:
    """7. One body of ``n_phones`` phones (over ``max_phones``); the RSS after its 422."""
    out = Outcome("7 large body")
    rss0 = srv.rss_mb()
    body = json.dumps({"phones": phones(n_phones, 0.0001)}).encode()
    t0 = time.perf_counter()
    r = srv.client.post("/v1/trajectories", content=body, headers={"Content-Type": "application/json"})
    out.statuses[r.status_code] += 1
    out.largest_body = len(r.content)
    out.notes.append(
        f"{len(body) / 1e6:.1f} MB body: {r.status_code} in {time.perf_counter() - t0:.1f} s; "
        f"RSS {rss0:.0f} -> {srv.rss_mb():.0f} MB"
    )
    return out


def a8_decode_faults(srv: Server, depth: int) -> Outcome:
    """8. JSON nested ``depth`` deep and a 5,000-digit integer: on the espeak labels, as a stream's
    first line, and as a later line of a stream already answering."""
    out = Outcome("8 decode faults")
    deep = b"[" * depth + b"]" * depth
    big = b'{"phones": [{"phone": "aa", "start": 0, "end": ' + b"1" * 5000 + b"}]}"
    for name, body in (
        ("espeak deep", deep),
        ("espeak int", b'[{"phone": "a", "start": 0, "end": 1' + b"1" * 5000 + b"}]"),
    ):
        r = srv.client.post(
            "/v1/trajectories", content=body, headers={"Content-Type": "application/x-espeak-events+json"}
        )
        out.statuses[f"{name} {r.status_code}"] += 1
        out.largest_body = max(out.largest_body, len(r.content))
    for name, lines in (
        ("stream first deep", [deep]),
        ("stream later deep", [b'{"phones": []}', deep]),
        ("stream later int", [b'{"phones": []}', big]),
    ):
        s = socket.create_connection(("127.0.0.1", srv.port), timeout=30)
        payload = b"".join(_chunk(line + b"\n") for line in lines) + b"0\r\n\r\n"
        s.sendall(
            b"POST /v1/trajectories/stream HTTP/1.1\r\nHost: x\r\nContent-Type: application/x-ndjson\r\n"
            b"Transfer-Encoding: chunked\r\n\r\n" + payload
        )
        status, body, complete = read_http(s)
        s.close()
        out.cut_streams += not complete
        last = body.strip().splitlines()[-1] if body.strip() else b"{}"
        doc = json.loads(last)
        kind = doc.get("status", doc.get("type"))  # a problem's status, else a stream message's type
        out.statuses[f"{name} {status} last={kind}"] += 1
        out.largest_body = max(out.largest_body, len(body))
    return out


def a9_wav(srv: Server) -> Outcome:
    """9. Render audio: a header declaring 1 s over 10 ms of samples; EXTENSIBLE A-law; streamed."""
    import base64

    out = Outcome("9 wav")
    cases = {
        "lying length": wav_bytes(1, 16, 160, declared=32000),
        "extensible A-law": wav_bytes(6, 8, 8000, ext=True),
        "float ok": wav_bytes(3, 32, 16000 * 4 // 2),
        "unknown length": wav_bytes(3, 32, 64, declared=0xFFFFFFFF),
    }
    for name, data in cases.items():
        r = srv.client.post("/v1/render", json={"phones": PHONES, "audio": base64.b64encode(data).decode()})
        reason = (r.json().get("errors") or [{}])[0].get("reason", "")[:70] if r.status_code != 200 else ""
        out.statuses[f"{name} {r.status_code}"] += 1
        out.notes.append(f"{name}: {reason}")
    return out


def a12_sigterm(srv: Server) -> Outcome:
    """12. SIGTERM with an HTTP live stream and a gRPC StreamUtterance open: how each ended, and
    how long the process took to exit."""
    import grpc
    from lipsync.api.proto.lipsync.v1 import lipsync_pb2 as pb
    from lipsync.api.proto.lipsync.v1 import lipsync_pb2_grpc as pb_grpc

    out = Outcome("12 SIGTERM")
    s = socket.create_connection(("127.0.0.1", srv.port), timeout=60)
    s.sendall(
        b"POST /v1/trajectories/stream HTTP/1.1\r\nHost: x\r\nContent-Type: application/x-ndjson\r\n"
        b"Transfer-Encoding: chunked\r\n\r\n" + _chunk(b'{"phones": []}\n')
    )
    ch = srv.channel()
    gate = threading.Event()

    def slow() -> Iterator[Any]:  # phones in the first message: the header chunk comes back at once
        yield pb.StreamUtteranceRequest(
            options=pb.StreamOptions(), phones=[pb.Phone(**p) for p in PHONES[:2]]
        )
        gate.wait(60)

    call = pb_grpc.LipsyncStub(ch).StreamUtterance(slow(), timeout=60)
    first = next(call)  # the header chunk: the stream is open
    out.notes.append(f"gRPC stream open (header of {len(first.parameters)} parameters)")
    time.sleep(0.5)
    srv.proc.send_signal(signal.SIGTERM)
    t0 = time.monotonic()
    status, body, complete = read_http(s)
    last = json.loads(body.strip().splitlines()[-1])
    out.statuses[f"http {status} last={last['type']} {last.get('problem', {}).get('status')}"] += 1
    out.cut_streams += not complete
    try:
        list(call)
        out.statuses["grpc OK"] += 1
    except grpc.RpcError as exc:
        md = dict(exc.trailing_metadata() or ())
        out.statuses[f"grpc {exc.code().name} retry-after={md.get('retry-after')}"] += 1
    gate.set()
    ch.close()
    try:
        srv.proc.wait(60)
    except subprocess.TimeoutExpired:
        srv.proc.kill()
    out.notes.append(f"exit status {srv.proc.returncode} {time.monotonic() - t0:.1f} s after SIGTERM")
    return out


# ---------------------------------------------------------------------------------------------------
# raw HTTP and WAV helpers


def _chunk(data: bytes) -> bytes:
    return b"%x\r\n" % len(data) + data + b"\r\n"


def read_http(s: socket.socket, limit: float = 60.0) -> tuple[int, bytes, bool]:
    """(status, body, complete) of one HTTP/1.1 response read from ``s`` until it ends or the
    connection closes; ``complete`` is false for a body cut short (status 0: no response)."""
    s.settimeout(limit)
    buf = b""
    try:
        while b"\r\n\r\n" not in buf:
            got = s.recv(65536)
            if not got:
                return (0, b"", False)
            buf += got
        head, _, rest = buf.partition(b"\r\n\r\n")
        status = int(head.split(b" ", 2)[1])
        headers = {
            k.strip().lower(): v.strip() for k, _, v in (ln.partition(b":") for ln in head.split(b"\r\n")[1:])
        }
        if b"content-length" in headers:
            n = int(headers[b"content-length"])
            while len(rest) < n:
                got = s.recv(65536)
                if not got:
                    return status, rest, False
                rest += got
            return status, rest[:n], True
        body = b""
        while True:  # chunked
            while b"\r\n" not in rest:
                got = s.recv(65536)
                if not got:
                    return status, body, False
                rest += got
            size_line, _, rest = rest.partition(b"\r\n")
            size = int(size_line.split(b";")[0], 16)
            while len(rest) < size + 2:
                got = s.recv(65536)
                if not got:
                    return status, body + rest[:size], False
                rest += got
            if size == 0:
                return status, body, True
            body += rest[:size]
            rest = rest[size + 2 :]
    except (TimeoutError, OSError):
        return (0, buf, False)


def wav_bytes(
    tag: int, bits: int, nbytes: int, *, declared: int | None = None, ext: bool = False, rate: int = 16000
) -> bytes:
    """A mono RIFF/WAVE file of ``nbytes`` zero bytes of samples (``declared`` in its data chunk)."""
    import struct

    block = bits // 8
    if ext:
        fmt = (
            struct.pack("<HHIIHH", 0xFFFE, 1, rate, rate * block, block, bits)
            + struct.pack("<HHI", 22, bits, 0)
            + struct.pack("<H", tag)
            + bytes.fromhex("000000001000800000aa00389b71")
        )
    else:
        fmt = struct.pack("<HHIIHH", tag, 1, rate, rate * block, block, bits)
    size = nbytes if declared is None else declared
    body = (
        b"WAVE"
        + b"fmt "
        + struct.pack("<I", len(fmt))
        + fmt
        + b"data"
        + struct.pack("<I", size)
        + b"\0" * nbytes
    )
    return b"RIFF" + struct.pack("<I", len(body)) + body
