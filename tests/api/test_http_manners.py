"""Production manners of the HTTP and gRPC servers (issue 18): HEAD wherever GET is, 415 for an
encoded request body, gzip above a size threshold (never for live streams or video), Accept
honoured (406) and ``Vary: Accept`` on every route, process metrics and every endpoint counted
(gRPC health and reflection included), readiness by capability, health Watch on change only and
ended on shutdown, reflection v1 and v1alpha, the espeak body's schema."""

from __future__ import annotations

import gzip
import json
import threading
import time
from pathlib import Path
from typing import Any

import grpc
import pytest
from fastapi.routing import APIRoute
from fastapi.testclient import TestClient
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection_pb2
from lipsync.api.grpc import GrpcServer
from lipsync.api.grpc.server import REFLECTION_V1
from lipsync.api.http import create_app
from lipsync.api.http.app import PRODUCES, openapi_document
from lipsync.api.http.manners import acceptable
from lipsync.core import LipsyncService
from lipsync.settings import Settings
from service_support import PHONES

#: (method, path) of every API route, read from the app itself
ROUTES = [(m, r.path) for r in create_app(None).routes if isinstance(r, APIRoute) for m in r.methods]
GETS = [p.replace("{speaker_id}", "tiny") for m, p in ROUTES if m == "GET"] + ["/openapi.json", "/docs"]


@pytest.fixture(scope="module")
def client(service: LipsyncService) -> TestClient:
    return TestClient(create_app(service))


def _long_phones(seconds: float) -> list[dict[str, Any]]:
    cycle = ["pau", "m", "aa", "s", "iy", "t"]
    return [{"phone": cycle[i % len(cycle)], "start": round(i * 0.1, 6), "end": round(i * 0.1 + 0.1, 6)}
            for i in range(int(seconds * 10))]


def test_every_route_declares_what_it_produces() -> None:
    doc = openapi_document()
    assert len(ROUTES) >= 11
    for method, path in ROUTES:
        assert path in PRODUCES, f"{path}: add it to PRODUCES"
        content = doc["paths"][path][method.lower()]["responses"]["200"].get("content", {})
        documented = set(content) - {"application/problem+json"}
        assert documented <= set(PRODUCES[path]), (path, documented, PRODUCES[path])


@pytest.mark.parametrize("path", GETS)
def test_head_wherever_get(client: TestClient, path: str) -> None:
    get, head = client.get(path), client.head(path)
    assert get.status_code == 200, (path, get.text[:200])
    assert head.status_code == 200 and head.content == b""
    assert head.headers["content-type"] == get.headers["content-type"]
    if "content-length" in get.headers and path != "/metrics":  # metrics move between the two calls
        assert head.headers["content-length"] == get.headers["content-length"]


def test_head_on_a_post_only_route_is_405(client: TestClient) -> None:
    r = client.head("/v1/trajectories")
    assert r.status_code == 405 and r.content == b""


def test_an_encoded_request_body_is_415(client: TestClient) -> None:
    body = gzip.compress(json.dumps({"phones": PHONES}).encode())
    r = client.post("/v1/trajectories", content=body,
                    headers={"content-type": "application/json", "content-encoding": "gzip"})
    assert r.status_code == 415 and r.headers["content-type"] == "application/problem+json"
    assert r.json()["errors"][0]["field"] == "content-encoding"
    ok = client.post("/v1/trajectories", json={"phones": PHONES}, headers={"content-encoding": "identity"})
    assert ok.status_code == 200


def test_large_answers_are_gzipped_small_ones_not(client: TestClient, service: LipsyncService) -> None:
    big = {"phones": _long_phones(30.0)}
    r = client.post("/v1/trajectories", json=big, headers={"accept-encoding": "gzip"})
    assert r.status_code == 200 and r.headers.get("content-encoding") == "gzip"
    assert "accept-encoding" in r.headers["vary"].lower() and "accept" in r.headers["vary"].lower()
    assert int(r.headers["content-length"]) < len(r.content) / 2  # httpx decoded it
    small = client.post("/v1/trajectories", json={"phones": PHONES}, headers={"accept-encoding": "gzip"})
    assert len(small.content) < service.settings.gzip_min_bytes
    assert "content-encoding" not in small.headers
    plain = client.post("/v1/trajectories", json=big, headers={"accept-encoding": "identity"})
    assert "content-encoding" not in plain.headers and plain.content == r.content


def test_live_streams_are_never_gzipped(client: TestClient) -> None:
    body = {"phones": _long_phones(30.0)}
    r = client.post("/v1/trajectories/stream", json=body, headers={"accept-encoding": "gzip"})
    assert r.status_code == 200 and "content-encoding" not in r.headers
    assert r.headers["content-type"].startswith("application/x-ndjson")


@pytest.mark.parametrize("path", GETS)
def test_accept_is_honoured_on_every_get_route(client: TestClient, path: str) -> None:
    r = client.get(path, headers={"accept": "image/png"})
    assert r.status_code == 406 and r.headers["content-type"] == "application/problem+json"
    assert r.json()["errors"][0]["field"] == "accept" and r.headers["vary"] == "Accept"
    ok = client.get(path, headers={"accept": "image/png, */*;q=0.1"})
    assert ok.status_code == 200 and "accept" in ok.headers["vary"].lower()


@pytest.mark.parametrize("path", ["/v1/trajectories", "/v1/boundaries", "/v1/export",
                                  "/v1/trajectories/stream"])
def test_accept_is_honoured_on_post_routes(client: TestClient, path: str) -> None:
    r = client.post(path, json={"phones": PHONES}, headers={"accept": "image/png"})
    assert r.status_code == 406 and r.headers["vary"] == "Accept"
    ok = client.post(path, json={"phones": PHONES})
    assert ok.status_code == 200 and "accept" in ok.headers["vary"].lower()


def test_csv_or_json_by_accept(client: TestClient) -> None:
    csv = client.post("/v1/trajectories", json={"phones": PHONES}, headers={"accept": "text/csv"})
    assert csv.headers["content-type"].startswith("text/csv")
    assert csv.headers["vary"] == "Accept, Accept-Encoding"
    js = client.post("/v1/trajectories", json={"phones": PHONES}, headers={"accept": "application/json"})
    assert js.headers["content-type"] == "application/json"


def test_acceptable() -> None:
    assert acceptable(None, ["application/json"]) == "application/json"
    assert acceptable("text/*", ["application/json", "text/csv"]) == "text/csv"
    assert acceptable("application/json;q=0, */*", ["application/json"]) is None
    both = ["application/json", "text/csv"]
    assert acceptable("text/csv;q=0.5, application/json", both) == "application/json"
    assert acceptable("image/png", ["application/json"]) is None


def test_metrics_have_the_process_and_count_every_endpoint(client: TestClient) -> None:
    client.get("/healthz")
    client.get("/readyz")
    text = client.get("/metrics").text
    for name in ("process_cpu_seconds_total", "process_resident_memory_bytes", "python_info"):
        assert name in text, name
    for ep in ("/healthz", "/readyz"):
        assert f'lipsync_requests_total{{endpoint="{ep}",protocol="http",status="200"}}' in text
    om = client.get("/metrics", headers={"accept": "application/openmetrics-text"})
    assert om.headers["content-type"].startswith("application/openmetrics-text")
    assert om.text.rstrip().endswith("# EOF")


def test_the_espeak_body_is_documented_as_an_array_of_events() -> None:
    body = openapi_document()["paths"]["/v1/trajectories"]["post"]["requestBody"]["content"]
    espeak = body["application/x-espeak-events+json"]
    assert espeak["schema"]["type"] == "array"
    assert set(espeak["schema"]["items"]["required"]) == {"phone", "start", "end"}
    assert isinstance(espeak["example"], list)


def test_an_espeak_body_as_a_generated_client_sends_it(client: TestClient) -> None:
    events = [{"phone": "m", "start": 0.0, "end": 0.1}, {"phone": "D", "start": 0.1, "end": 0.3}]
    r = client.post("/v1/trajectories", content=json.dumps(events),
                    headers={"content-type": "application/x-espeak-events+json"})
    assert r.status_code == 200, r.text


# ---- readiness by capability --------------------------------------------------------------------


def test_readiness_reports_each_capability(client: TestClient) -> None:
    r = client.get("/readyz").json()
    assert r["ready"] is True and r["require"] == ["clones"]
    assert r["capabilities"]["clones"] == {"state": "ready", "speakers": ["tiny"]}
    assert r["capabilities"]["renderer"]["state"] == "disabled"
    # a render pool asks for the renderer: this server has none
    rr = client.get("/readyz?require=clones,renderer")
    assert rr.status_code == 503 and rr.json()["ready"] is False
    bad = client.get("/readyz?require=gpu")
    assert bad.status_code == 422 and bad.json()["errors"][0]["field"] == "require"


def test_a_broken_renderer_leaves_trajectories_ready_and_renders_a_named_503(
        service_models: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # the spawned render worker inherits a GL platform that does not exist: its start fails
    monkeypatch.setenv("PYOPENGL_PLATFORM", "no-such-platform")
    svc = LipsyncService(Settings(models=service_models, workers=1))
    try:
        deadline = time.monotonic() + 120
        while svc.pool.state == "starting" and time.monotonic() < deadline:
            time.sleep(0.2)
        assert svc.pool.state == "failed", svc.pool.state
        c = TestClient(create_app(svc))
        ready = c.get("/readyz")
        assert ready.status_code == 200 and ready.json()["capabilities"]["renderer"]["state"] == "failed"
        assert ready.json()["capabilities"]["renderer"]["error"]
        assert c.get("/readyz?require=renderer").status_code == 503
        assert c.post("/v1/trajectories", json={"phones": PHONES}).status_code == 200
        r = c.post("/v1/render", json={"phones": PHONES})
        assert r.status_code == 503 and r.headers["content-type"] == "application/problem+json"
        assert "renderer failed to start" in r.json()["detail"]
        assert svc.pool.error and svc.pool.error in r.json()["detail"]
    finally:
        svc.close(wait=False)


# ---- gRPC ---------------------------------------------------------------------------------------


def test_health_watch_sends_on_change_only_and_ends_on_shutdown(service: LipsyncService) -> None:
    server = GrpcServer(service, "127.0.0.1", 0).start()
    got: list[int] = []
    ended = threading.Event()
    with grpc.insecure_channel(f"127.0.0.1:{server.port}") as ch:
        stub = health_pb2_grpc.HealthStub(ch)
        call = stub.Watch(health_pb2.HealthCheckRequest(service="lipsync.v1.Lipsync"))

        def read() -> None:
            try:
                for msg in call:
                    got.append(msg.status)
            except grpc.RpcError:
                pass
            ended.set()

        threading.Thread(target=read, daemon=True).start()
        time.sleep(2.0)  # four of the readiness watcher's rounds
        serving = health_pb2.HealthCheckResponse.SERVING
        assert got.count(serving) == 1, got  # the first status, then nothing while it holds
        t0 = time.monotonic()
        server.stop(30)
        took = time.monotonic() - t0
        assert ended.wait(5), "the Watch stream stayed open after the server stopped"
    assert took < 5, f"stop waited {took:.1f} s for the open Watch"
    assert got[-1] == health_pb2.HealthCheckResponse.NOT_SERVING


def _list_services(channel: grpc.Channel, service_name: str) -> list[str]:
    call = channel.stream_stream(
        f"/{service_name}/ServerReflectionInfo",
        request_serializer=reflection_pb2.ServerReflectionRequest.SerializeToString,
        response_deserializer=reflection_pb2.ServerReflectionResponse.FromString,
    )
    responses = call(iter([reflection_pb2.ServerReflectionRequest(list_services="")]), timeout=10)
    return [s.name for r in responses for s in r.list_services_response.service]


def test_reflection_v1_and_v1alpha_and_their_calls_counted(service: LipsyncService) -> None:
    server = GrpcServer(service, "127.0.0.1", 0).start()
    try:
        with grpc.insecure_channel(f"127.0.0.1:{server.port}") as ch:
            for name in (REFLECTION_V1, "grpc.reflection.v1alpha.ServerReflection"):
                listed = _list_services(ch, name)
                assert "lipsync.v1.Lipsync" in listed and REFLECTION_V1 in listed, (name, listed)
            health_pb2_grpc.HealthStub(ch).Check(health_pb2.HealthCheckRequest(service=""), timeout=5)
            with pytest.raises(grpc.RpcError):
                health_pb2_grpc.HealthStub(ch).Check(health_pb2.HealthCheckRequest(service="nope"), timeout=5)
    finally:
        server.stop(1)
    from prometheus_client import generate_latest

    text = generate_latest(service.metrics.registry).decode()
    for ep, code in (("/grpc.health.v1.Health/Check", "OK"), ("/grpc.health.v1.Health/Check", "NOT_FOUND"),
                     (f"/{REFLECTION_V1}/ServerReflectionInfo", "OK"),
                     ("/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo", "OK")):
        line = f'lipsync_requests_total{{endpoint="{ep}",protocol="grpc",status="{code}"}}'
        assert line in text, (ep, code)


def test_answers_over_128_kib_are_gzipped_in_the_low_priority_threads(service: LipsyncService) -> None:
    app = create_app(service)
    with TestClient(app) as c:
        big = {"phones": _long_phones(60.0), "frame_rate": 400.0}
        r = c.post("/v1/trajectories", json=big, headers={"accept-encoding": "gzip"})
        plain = c.post("/v1/trajectories", json=big, headers={"accept-encoding": "identity"})
    assert r.status_code == 200 and r.headers.get("content-encoding") == "gzip"
    assert len(plain.content) > 128 * 1024 and r.content == plain.content
    gz = app.middleware_stack
    while gz is not None and type(gz).__name__ != "GZip":  # the GZip middleware, inside Manners
        gz = getattr(gz, "compressed", None) or getattr(gz, "app", None)
    assert gz is not None and gz.pool._threads, "the body was not compressed in the gzip pool"
    import os
    import sys

    if sys.platform.startswith("linux"):
        base = os.getpriority(os.PRIO_PROCESS, 0)
        tids = [t.native_id for t in gz.pool._threads]
        assert all(os.getpriority(os.PRIO_PROCESS, tid) == min(base + service.settings.heavy_nice, 19)
                   for tid in tids)


def test_trajectories_take_the_hot_path_and_keep_the_contract(service: LipsyncService) -> None:
    # lipsync.api.http.hot: POST /v1/trajectories goes to its endpoint without the router; the
    # metrics still count it under its path, faults are the same problems, gzip and Vary still apply
    app = create_app(service)
    route = next(r for r in app.routes if getattr(r, "path", "") == "/v1/trajectories")

    def routed(*args: Any) -> None:
        raise AssertionError("the router handled POST /v1/trajectories")

    route.handle = routed  # type: ignore[method-assign]
    with TestClient(app) as c:
        ok = c.post("/v1/trajectories", json={"phones": PHONES})
        bad = c.post("/v1/trajectories", json={"phones": [{"phone": "aa", "start": 1.0, "end": 0.5}]})
        big = c.post("/v1/trajectories", json={"phones": _long_phones(30.0)},
                     headers={"accept-encoding": "gzip"})
        csv = c.post("/v1/trajectories", json={"phones": PHONES}, headers={"accept": "text/csv"})
        metrics = c.get("/metrics").text
    assert ok.status_code == 200 and ok.json()["frames"]
    assert bad.status_code == 422 and bad.headers["content-type"] == "application/problem+json"
    assert big.headers.get("content-encoding") == "gzip" and "accept" in big.headers["vary"].lower()
    assert csv.status_code == 200 and csv.headers["content-type"].startswith("text/csv")
    for status in (200, 422):
        assert f'endpoint="/v1/trajectories",protocol="http",status="{status}"' in metrics
