"""Hostile clients (issue 19), rerun small against a real ``lipsync serve`` on loopback: each attack
gets a 4xx/503 (or its answer) with a bounded body, never a 500 or a cut stream, while ``/healthz``
keeps answering. The scale of each is small but still shows the fault of the code before the fix
(noted per test; run against the split branch, every test but attack 7's and the docs' failed);
the full scale and the latencies are ``benchmarks/hostile.py``'s. Attack 10 runs in process with one
real render worker; attack 11 (the temp dir) is ``tests/core/test_limits.py``'s.

The server runs with short limits (1-3 s) so that the whole module takes well under a minute and a
half on the shared 2-core machine."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from hostile_support import (
    Probe,
    Server,
    a1_cost,
    a2_grpc_unread,
    a3_live_streams,
    a4_unread_answers,
    a5_slow_headers,
    a6_error_bodies,
    a7_large_body,
    a8_decode_faults,
    a9_wav,
    a12_sigterm,
)

LIMITS = {
    "LIPSYNC_SEND_TIMEOUT": "1",
    "LIPSYNC_HEADER_TIMEOUT": "1",
    "LIPSYNC_BODY_TIMEOUT": "1",
    "LIPSYNC_STREAM_IDLE_TIMEOUT": "1",
    "LIPSYNC_STREAM_TIMEOUT": "3",
    "LIPSYNC_MAX_LIVE_STREAMS": "3",
    "LIPSYNC_GRPC_THREADS": "6",  # 2 streaming slots, 4 threads kept for unary calls and health
    "LIPSYNC_MAX_REQUEST_COST": "1000000",
    "LIPSYNC_HEAVY_THREADS": "1",
    "LIPSYNC_HEAVY_QUEUE": "2",
    "LIPSYNC_DRAIN_TIMEOUT": "5",
}
#: a probe's answer on this loaded machine: generous, the benchmark reports the real latencies
SLOW_MS = 2000


@pytest.fixture(scope="module")
def srv(service_models: Path) -> Iterator[Server]:
    s = Server(service_models, LIMITS)
    yield s
    s.stop()


def healthy(p: Probe) -> None:
    """The probes were answered throughout: no failure, no 5xx, none slower than ``SLOW_MS``."""
    assert p.health_ms and p.small_ms, p.summary()
    assert set(p.statuses) == {200}, p.summary()
    assert max(p.health_ms) < SLOW_MS and max(p.small_ms) < SLOW_MS, p.summary()


def no_500(statuses: object) -> None:
    assert not any(str(k).startswith("5") and str(k) != "503" or " 500" in str(k) for k in statuses), statuses


def test_1_cost_is_linear_and_budgeted(srv: Server) -> None:
    # before (split branch): O(frames x phones); a /healthz probe waited 2.6 s meanwhile
    with Probe(srv.url) as p:
        out = a1_cost(srv, 1000, 3, over_target="oculus")
    healthy(p)
    assert out.statuses[200] + out.statuses[503] == 3 and out.statuses[200] >= 1, out.line()
    assert out.statuses["over-budget 422"] == 1 and "LIPSYNC_MAX_REQUEST_COST" in out.line(), out.line()
    assert out.largest_body < 4096


def test_2_grpc_clients_that_do_not_read(srv: Server) -> None:
    # before (split branch): all 4 admitted, none ever ended by the server
    with Probe(srv.url) as p:
        out = a2_grpc_unread(srv, 4, wait=2.5)
    healthy(p)
    assert out.statuses["health SERVING"] == 1 and out.statuses["ListSpeakers OK"] == 1, out.line()
    assert out.statuses["RESOURCE_EXHAUSTED"] == 2, out.line()  # beyond the 2 streaming slots
    assert out.statuses["CANCELLED"] == 2, out.line()  # the unread calls, ended at the send timeout


def test_3_idle_live_streams_are_bounded_and_ended(srv: Server) -> None:
    # before (split branch): no HTTP bound (4 of 3 admitted), the gRPC idle stream lasted 60 s
    with Probe(srv.url) as p:
        out = a3_live_streams(srv, 4)
    healthy(p)
    assert out.statuses["http 503"] == 1 and out.statuses["http 200"] == 3, out.line()
    assert out.statuses["http last line error 504"] == 3 and out.cut_streams == 0, out.line()
    assert out.statuses["grpc DEADLINE_EXCEEDED"] == 1, out.line()


def test_4_answers_nobody_reads_are_dropped(srv: Server) -> None:
    # before: held for good (40 x 50 MB = 2.1 GB); here 3 x 60 s at 1,000 Hz as Oculus visemes
    # (10 MB each, more than the loopback buffers hold)
    with Probe(srv.url) as p:
        # 3 answers computed one after another, each dropped 1 s after it stalls: read once the
        # server has logged the 3 drops (a slow machine took over 8 s), at most 30 s
        out = a4_unread_answers(srv, 3, 60.0, wait=30.0, drops=3)
    healthy(p)
    assert out.statuses["dropped"] == 3, out.line()


def test_5_unfinished_headers_are_closed(srv: Server) -> None:
    # before: never closed (1,100 locked every client out under nofile 1,024)
    with Probe(srv.url) as p:
        t0 = time.monotonic()
        out = a5_slow_headers(srv, 50)
        took = time.monotonic() - t0
    healthy(p)
    assert out.statuses["HTTP/1.1 408 Request Timeout"] == 50 and took < 10, out.line()


def test_5b_a_slow_body_is_a_408(srv: Server) -> None:
    with socket.create_connection(("127.0.0.1", srv.port), timeout=10) as s:
        s.sendall(
            b"POST /v1/trajectories HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            b'Content-Length: 100\r\n\r\n{"ph'
        )
        from hostile_support import read_http

        status, body, complete = read_http(s, 10)
    assert status == 408 and complete and b"LIPSYNC_BODY_TIMEOUT" in body


def test_6_error_bodies_are_capped_alike(srv: Server) -> None:
    # before: 10^5 bad lines were all parsed and gave an 8-MB answer on REST (gRPC was capped)
    with Probe(srv.url) as p:
        out = a6_error_bodies(srv, 100_000, 2)
    healthy(p)
    assert out.statuses["100000 bad lines 422"] == 1, out.line()  # more lines than max_phones need
    assert out.statuses["20000 bad lines 400"] == 1 and out.statuses["grpc INVALID_ARGUMENT"] == 1, out.line()
    assert out.statuses["same problem on both"] == 1, out.line()
    assert "more fault(s) left out" in out.line() and out.largest_body <= 4096, out.line()
    no_500(out.statuses)


def test_7_a_large_body_is_refused_unread_or_parsed_off_the_loop(srv: Server) -> None:
    # before: parsed on the event loop (10^6 phones stalled every request for 4.4 s); now a body over
    # the text limit (derived from LIPSYNC_MAX_PHONES) is a 413 before it is decoded, and one under
    # it with too many phones a 422 decoded in the lane of large requests
    with Probe(srv.url) as p:
        over = a7_large_body(srv, 100_000)  # ~5 MB
        under = a7_large_body(srv, 20_000)  # ~1 MB, over the 5,000 phones
    healthy(p)
    assert over.statuses[413] == 1 and over.largest_body <= 4096, over.line()
    assert under.statuses[422] == 1 and under.largest_body <= 4096, under.line()


def test_8_decode_faults_are_4xx_and_streams_end_with_their_error_line(srv: Server) -> None:
    # before: RecursionError / int-conversion ValueError: 500, and a cut chunked body mid-stream
    out = a8_decode_faults(srv, 5000)
    assert out.statuses["espeak deep 400"] == 1 and out.statuses["espeak int 400"] == 1, out.line()
    assert out.statuses["stream first deep 422 last=422"] == 1, out.line()
    assert out.statuses["stream later deep 200 last=error"] == 1, out.line()
    assert out.statuses["stream later int 200 last=error"] == 1, out.line()
    assert out.cut_streams == 0 and out.largest_body <= 4096, out.line()


def test_9_wav_headers_are_checked_against_their_bytes(srv: Server) -> None:
    # before: the lying header was a 200 with a silent track
    out = a9_wav(srv)
    assert out.statuses["lying length 422"] == 1 and out.statuses["unknown length 422"] == 1, out.line()
    assert out.statuses["extensible A-law 422"] == 1 and "A-law" in out.line(), out.line()
    assert not out.statuses["float ok 422"] and not out.statuses["float ok 500"], (
        out.line()
    )  # 501: no workers


def test_12_sigterm_ends_live_streams_with_their_error(service_models: Path) -> None:
    # before: the HTTP stream was cut without an error line
    srv = Server(
        service_models, {**LIMITS, "LIPSYNC_STREAM_IDLE_TIMEOUT": "30", "LIPSYNC_STREAM_TIMEOUT": "60"}
    )
    try:
        out = a12_sigterm(srv)
    finally:
        srv.stop(wait=30)
    assert out.statuses["http 200 last=error 503"] == 1 and out.cut_streams == 0, out.line()
    assert out.statuses["grpc UNAVAILABLE retry-after=1"] == 1, out.line()
    assert srv.proc.returncode == 0 and "s after SIGTERM" in out.line(), out.line()


def test_every_setting_is_documented() -> None:
    """Every limit and timeout of :class:`lipsync.settings.Settings` has its row in docs/service.md."""
    from lipsync.settings import Settings

    text = (Path(__file__).resolve().parents[2] / "docs" / "service.md").read_text()
    missing = [
        f"LIPSYNC_{name.upper()}" for name in Settings.model_fields if f"LIPSYNC_{name.upper()}`" not in text
    ]
    assert not missing, f"not in docs/service.md: {missing}"


def test_10_an_idle_worker_killed_is_noticed_and_replaced_once(service_models: Path) -> None:
    # before (split branch): readiness stayed true 5 s after an idle worker was killed;
    # a busy worker's death restarted the pool once per failed caller
    from lipsync.core import LipsyncService, PhoneSpec, RenderRequest
    from lipsync.settings import Settings
    from service_support import PHONES

    svc = LipsyncService(Settings(models=service_models, workers=1))
    try:
        deadline = time.monotonic() + 120
        while svc.pool.state != "ready" and time.monotonic() < deadline:
            time.sleep(0.1)
        assert svc.pool.state == "ready", svc.pool.error
        executor = svc.pool._executor
        assert executor is not None
        for proc in list(executor._processes.values()):  # type: ignore[attr-defined]
            proc.kill()
        both = ("clones", "renderer")  # readiness of a render pool (/readyz?require=clones,renderer)
        t0 = time.monotonic()
        while svc.readiness(both)["ready"] and time.monotonic() - t0 < 5:
            time.sleep(0.02)
        noticed = time.monotonic() - t0
        assert noticed < 2.0 and not svc.readiness(both)["ready"], svc.readiness(both)
        for _ in range(3):  # callers that fail with the same dead worker do not restart it again
            svc.pool.replace_broken()
        while svc.pool.state != "ready" and time.monotonic() < deadline:
            time.sleep(0.1)
        assert svc.readiness(both)["ready"], svc.readiness(both)
        restarts = svc.metrics.registry.get_sample_value("lipsync_render_pool_restarts_total",
                                                         {"reason": "worker died"})
        assert restarts == 1 and svc.metrics.registry.get_sample_value("lipsync_render_workers_alive") == 1
        specs = [PhoneSpec(p["phone"], start=p["start"], end=p["end"]) for p in PHONES]
        assert svc.render(RenderRequest(phones=specs, size=256)).mp4[4:8] == b"ftyp"
    finally:
        svc.close()
