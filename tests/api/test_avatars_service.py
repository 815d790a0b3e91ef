"""Avatar outputs through the service: the `target` field (REST and gRPC), the live trajectory
stream (REST JSON lines / SSE, full duplex over a real uvicorn; gRPC bidirectional) and the glTF
export, over a clone with control + shape + rigs."""

from __future__ import annotations

import io
import json
import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from lipsync.core import LipsyncService
from lipsync.settings import Settings
from service_support import PHONES, running_uvicorn

PHONES2 = [
    {"phone": "pau", "start": 0.0, "end": 0.25},
    {"phone": "m", "start": 0.25, "end": 0.33},
    {"phone": "aa", "start": 0.33, "end": 0.5},
    {"phone": "p", "start": 0.5, "end": 0.58},
    {"phone": "iy", "start": 0.58, "end": 0.72},
    {"phone": "b", "start": 0.72, "end": 0.8},
    {"phone": "uw", "start": 0.8, "end": 0.95},
    {"phone": "pau", "start": 0.95, "end": 1.25},
]


@pytest.fixture
def client(face_client: Any) -> Any:
    """The TestClient on ``face_service`` (tests/conftest.py)."""
    return face_client


def _lines(text: str) -> list[dict[str, Any]]:
    return [json.loads(x) for x in text.splitlines() if x.strip()]


def _offline(client: Any, **kw: Any) -> dict[str, Any]:
    r = client.post("/v1/trajectories", json={"phones": PHONES2, **kw})
    assert r.status_code == 200, r.text
    return r.json()


# --- target ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("fps", [None, 24.0, 60.0, 120.0])
def test_targets_shapes_and_ranges(client: Any, fps: float | None) -> None:
    kw = {} if fps is None else {"frame_rate": fps}
    base = _offline(client, **kw)
    T = len(base["frames"])
    assert T == int(1.25 * (fps or 50.0) + 0.5) and base["parameters"][0] == "jaw1"
    ark = _offline(client, target="arkit", **kw)
    a = np.array(ark["frames"])
    assert a.shape == (T, 52) and a.min() >= 0 and a.max() <= 1 and ark["parameters"][17] == "jawOpen"
    assert ark["target"] == "arkit" and np.all(a[:, ark["parameters"].index("tongueOut")] == 0)
    ocu = _offline(client, target="oculus", **kw)
    o = np.array(ocu["frames"])
    assert o.shape == (T, 15) and o.min() >= 0 and o.max() <= 1
    np.testing.assert_allclose(o.sum(axis=1), 1.0, atol=1e-4)
    az = _offline(client, target="azure", **kw)
    assert az["frames"] == [] or np.array(az["frames"]).shape[1] == 0
    ids = [e["viseme_id"] for e in az["events"]]
    assert ids[0] == 0 and 21 in ids and all(0 <= i <= 21 for i in ids)
    offs = [e["offset"] for e in az["events"]]
    assert offs == sorted(offs)


def test_unknown_target_is_422(client: Any) -> None:
    r = client.post("/v1/trajectories", json={"phones": PHONES, "target": "fbx"})
    assert r.status_code == 422
    assert any("target" in e["field"] for e in r.json()["errors"])


def test_target_over_grpc(face_service: LipsyncService) -> None:
    import grpc
    from lipsync.api.grpc import GrpcServer
    from lipsync.api.proto.lipsync.v1 import lipsync_pb2 as pb
    from lipsync.api.proto.lipsync.v1 import lipsync_pb2_grpc as pb_grpc

    server = GrpcServer(face_service, "127.0.0.1", 0).start()
    try:
        with grpc.insecure_channel(f"127.0.0.1:{server.port}") as ch:
            stub = pb_grpc.LipsyncStub(ch)
            u = pb.Utterance(phones=pb.PhoneList(phones=[pb.Phone(**p) for p in PHONES2]), frame_rate=60.0)
            t = stub.Trajectories(pb.TrajectoryRequest(utterance=u, target="arkit"))
            assert len(t.parameters) == 52 and t.num_frames == 75 and t.target == "arkit"
            v = np.array(t.values).reshape(t.num_frames, 52)
            assert v.min() >= 0 and v.max() <= 1
            chunks = list(stub.StreamTrajectories(pb.TrajectoryRequest(utterance=u, target="arkit")))
            assert chunks[0].target == "arkit" and len(chunks[0].parameters) == 52
            az = stub.Trajectories(pb.TrajectoryRequest(utterance=u, target="azure"))
            assert [e.viseme_id for e in az.visemes][:2] == [0, 21]
            # the bidirectional stream: phones in, frames out, equal to the offline trajectories
            off = stub.Trajectories(pb.TrajectoryRequest(utterance=u))

            def requests() -> Iterator[Any]:
                yield pb.StreamUtteranceRequest(options=pb.StreamOptions(frame_rate=60.0, lookahead_s=0.3))
                for p in PHONES2:
                    yield pb.StreamUtteranceRequest(phones=[pb.Phone(**p)])
                yield pb.StreamUtteranceRequest(end=True)

            chunks = list(stub.StreamUtterance(requests()))
            assert chunks[0].parameters[0] == "jaw1" and chunks[0].frame_rate == 60.0 and chunks[-1].last
            vals = np.concatenate(
                [np.array(c.values).reshape(c.num_frames, 6) for c in chunks if c.num_frames]
            )
            times = np.concatenate([np.array(c.times) for c in chunks])
            np.testing.assert_allclose(times, np.arange(off.num_frames) / 60.0, atol=1e-9)
            assert np.abs(vals - np.array(off.values).reshape(off.num_frames, 6)).max() < 5e-3
            assert sum(c.num_frames for c in chunks[:-1]) > 0

            # a fault in the stream is the usual status + problem
            def bad() -> Iterator[Any]:
                yield pb.StreamUtteranceRequest(options=pb.StreamOptions(target="nope"))

            with pytest.raises(grpc.RpcError) as info:
                list(stub.StreamUtterance(bad()))
            assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    finally:
        server.stop(1)


# --- REST stream ----------------------------------------------------------------------------------


def test_stream_ndjson_equals_offline(client: Any) -> None:
    off = np.array(_offline(client, frame_rate=60.0)["frames"])
    body = json.dumps({"frame_rate": 60.0, "lookahead_s": 0.3}) + "\n"
    body += "".join(json.dumps(p) + "\n" for p in PHONES2) + '{"end": true}\n'
    r = client.post("/v1/trajectories/stream", content=body, headers={"content-type": "application/x-ndjson"})
    assert r.status_code == 200 and r.headers["content-type"].startswith("application/x-ndjson")
    msgs = _lines(r.text)
    assert msgs[0]["type"] == "header" and msgs[0]["names"][0] == "jaw1" and msgs[0]["frame_rate"] == 60.0
    frames = [m for m in msgs if m["type"] == "frames"]
    assert frames[-1]["final"] and len(frames) > 2
    got = np.concatenate([np.array(m["frames"]).reshape(-1, 6) for m in frames])
    times = np.concatenate([m["times"] for m in frames])
    np.testing.assert_allclose(times, np.arange(len(off)) / 60.0, atol=1e-6)
    assert np.abs(got - off).max() < 5e-3


def test_stream_sse_with_target_and_errors(client: Any) -> None:
    body = (
        json.dumps({"target": "oculus", "phones": PHONES2[:3]})
        + "\n"
        + json.dumps({"phones": [{"phone": "qq", "start": 0.5, "end": 0.6}]})
        + "\n"
    )
    r = client.post(
        "/v1/trajectories/stream",
        content=body,
        headers={"content-type": "application/x-ndjson", "accept": "text/event-stream"},
    )
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/event-stream")
    events = [blk for blk in r.text.split("\n\n") if blk.strip()]
    kinds = [blk.split("\n")[0] for blk in events]
    assert kinds[0] == "event: header" and kinds[-1] == "event: error"
    err = json.loads(events[-1].split("data: ", 1)[1])["problem"]
    assert err["status"] == 422 and err["errors"][0]["field"] == "phones/3"
    # options faults are plain problem responses before the stream starts
    r = client.post(
        "/v1/trajectories/stream",
        content='{"speaker": "nobody"}\n',
        headers={"content-type": "application/x-ndjson"},
    )
    assert r.status_code == 404
    r = client.post(
        "/v1/trajectories/stream",
        content='{"target": "x"}\n',
        headers={"content-type": "application/x-ndjson"},
    )
    assert r.status_code == 422


def test_stream_takes_a_pretty_printed_json_object(client: Any) -> None:
    body = json.dumps({"frame_rate": 60.0, "phones": PHONES2}, indent=2)  # several lines: one object
    r = client.post("/v1/trajectories/stream", content=body, headers={"content-type": "application/json"})
    msgs = _lines(r.text)
    assert r.status_code == 200 and msgs[0]["type"] == "header" and msgs[-1]["final"], r.text


@pytest.mark.parametrize(
    ("first", "later", "field"),
    [
        ({"frame_rate": True}, None, "frame_rate"),  # was a 1-Hz stream
        ({"lookahead_s": True}, None, "lookahead_s"),
        ({}, {"phone": "ah", "start": 0.0, "end": True}, "phones/0/end"),  # was an end at 1.0 s
        ({}, {"target": "arkit"}, "target"),  # options after the first line were ignored
        ({}, {"foo": 1}, "foo"),
        ({}, {"start": 0.1, "end": 0.2}, "phone"),  # a phone's times without the phone were ignored
        ({"speaker": ""}, None, "speaker"),  # "" meant the default speaker, unlike offline requests
    ],
)
def test_stream_faults_are_not_ignored(client: Any, first: dict, later: dict | None, field: str) -> None:
    body = json.dumps(first) + "\n" + (json.dumps(later) + "\n" if later is not None else "")
    r = client.post("/v1/trajectories/stream", content=body, headers={"content-type": "application/x-ndjson"})
    if later is None:  # an options fault: a problem response before the stream starts
        assert r.status_code == 422 and r.json()["errors"][0]["field"] == field
        return
    last = _lines(r.text)[-1]
    assert last["type"] == "error" and last["problem"]["errors"][0]["field"] == field, r.text


def test_export_refuses_targets_and_other_media_types(client: Any) -> None:
    body = {"phones": PHONES2, "target": "arkit"}
    r = client.post("/v1/export", json=body)
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "target"
    r = client.post("/v1/export", json={"phones": PHONES2}, headers={"accept": "text/csv"})
    assert r.status_code == 406


def _open_stream(url: str) -> tuple[socket.socket, Any]:
    """A raw connection to ``url`` with a chunked ``POST /v1/trajectories/stream`` started: the
    socket and its reading file (close both: the socket stays open while its file object is)."""
    host, port = url.split("//")[1].split(":")
    s = socket.create_connection((host, int(port)), timeout=10)
    s.sendall(b"POST /v1/trajectories/stream HTTP/1.1\r\nHost: x\r\n"
              b"Content-Type: application/x-ndjson\r\nTransfer-Encoding: chunked\r\n\r\n")
    return s, s.makefile("rb")


def _send_line(s: socket.socket, obj: dict[str, Any]) -> None:
    """One JSON line of the request body, as one HTTP chunk."""
    data = json.dumps(obj).encode() + b"\n"
    s.sendall(b"%x\r\n%s\r\n" % (len(data), data))


def _read_to_end(f: Any) -> list[dict[str, Any]]:
    """The messages of the chunks left in a chunked response, up to its terminating chunk."""
    rest = b""
    while True:
        size = int(f.readline().strip() or b"0", 16)
        if size == 0:
            return _lines(rest.decode())
        rest += f.read(size)
        f.readline()


def test_stream_is_full_duplex_over_uvicorn(face_service: LipsyncService) -> None:
    """Frames come back while the request body is still open (chunked upload on a raw socket)."""
    with running_uvicorn(face_service) as url:
        s, f = _open_stream(url)
        _send_line(s, {"lookahead_s": 0.1})
        for p in PHONES2[:5]:
            _send_line(s, p)
        status = f.readline()
        assert b"200" in status
        while f.readline() not in (b"\r\n", b""):
            pass
        got: list[dict[str, Any]] = []
        while not any(m.get("type") == "frames" for m in got):
            size = int(f.readline().strip(), 16)
            got += _lines(f.read(size).decode())
            f.readline()
        assert got[0]["type"] == "header"
        first = next(m for m in got if m["type"] == "frames")
        assert not first["final"] and first["times"][0] == 0.0  # before the body ended
        for p in PHONES2[5:]:
            _send_line(s, p)
        s.sendall(b"0\r\n\r\n")
        msgs = got + _read_to_end(f)
        assert msgs[-1]["type"] == "frames" and msgs[-1]["final"]
        s.close()


def test_a_client_leaving_mid_stream_is_no_server_fault(face_service: LipsyncService,
                                                        caplog: pytest.LogCaptureFixture) -> None:
    """A client that disconnects while still sending phones: no "Exception in ASGI application"
    traceback (it was logged at ERROR for every such client), and the server keeps serving."""
    import logging
    import time

    caplog.set_level(logging.INFO)
    seen: list[logging.LogRecord] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            seen.append(record)

    keep = Keep(logging.INFO)
    uvicorn_error = logging.getLogger("uvicorn.error")  # uvicorn's loggers do not propagate to caplog
    uvicorn_error.addHandler(keep)
    with running_uvicorn(face_service) as url:
        s, f = _open_stream(url)
        for obj in [{"lookahead_s": 0.1}, *PHONES2[:5]]:
            _send_line(s, obj)
        assert b"200" in f.readline()
        f.close()  # the socket stays open while its file object is
        s.close()
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and not any("disconnected" in r.getMessage()
                                                      for r in caplog.records):
            time.sleep(0.05)
        import httpx

        assert httpx.get(url + "/healthz").status_code == 200
    uvicorn_error.removeHandler(keep)
    loud = [r for r in [*caplog.records, *seen] if r.levelno >= logging.ERROR]
    assert not loud, [r.getMessage() for r in loud]
    assert any("disconnected" in r.getMessage() for r in caplog.records)


def test_an_idle_stream_is_ended(face_service: LipsyncService) -> None:
    """A client that opens a stream and then sends nothing gets an error message after
    ``stream_idle_timeout`` and the stream ends (it stayed open for good)."""
    import time

    svc = LipsyncService(Settings(models=face_service.settings.models, workers=0, stream_idle_timeout=0.5),
                         start_renderer=False)
    try:
        with running_uvicorn(svc) as url:
            s, f = _open_stream(url)
            _send_line(s, {"lookahead_s": 0.1})
            t0 = time.monotonic()
            assert b"200" in f.readline()
            while f.readline() not in (b"\r\n", b""):
                pass
            msgs = _read_to_end(f)
            f.close()
            s.close()
        assert msgs[0]["type"] == "header" and msgs[-1]["type"] == "error"
        assert msgs[-1]["problem"]["status"] == 504 and time.monotonic() - t0 < 5
    finally:
        svc.close()


# --- glTF export ----------------------------------------------------------------------------------


def test_export_gltf_round_trip(client: Any) -> None:
    import pygltflib

    r = client.post("/v1/export?format=gltf", json={"phones": PHONES2, "frame_rate": 30.0})
    assert r.status_code == 200 and r.headers["content-type"] == "model/gltf-binary"
    gltf = pygltflib.GLTF2.load_from_bytes(r.content)
    anim = gltf.animations[0]
    assert len(anim.channels) == 1 and anim.channels[0].target.path == "weights"
    acc = gltf.accessors[anim.samplers[0].input]
    assert acc.count == int(1.25 * 30 + 0.5) and acc.max[0] == pytest.approx((acc.count - 1) / 30.0, rel=1e-6)
    assert len(gltf.meshes[0].primitives[0].targets) == 12
    import trimesh

    scene = trimesh.load(io.BytesIO(r.content), file_type="glb")
    assert sum(len(g.vertices) for g in scene.geometry.values()) == 840
    assert client.post("/v1/export?format=obj", json={"phones": PHONES2}).status_code == 422


def test_export_needs_a_shape_model_and_embeds_the_texture(tmp_path: Path) -> None:
    import pygltflib
    from fastapi.testclient import TestClient
    from lipsync.api.http import create_app
    from service_support import build_tiny_clone

    build_tiny_clone(tmp_path / "bare", face=False)
    build_tiny_clone(tmp_path / "tiny")
    svc = LipsyncService(Settings(models=tmp_path, workers=0), start_renderer=False)
    try:
        with TestClient(create_app(svc)) as c:
            r = c.post("/v1/export", json={"phones": PHONES, "speaker": "bare"})
            assert r.status_code == 422 and r.json()["errors"][0]["field"] == "speaker"
            # ARKit needs a shape model (or stored rigs); Oculus and Azure work from the phones alone
            r = c.post("/v1/trajectories", json={"phones": PHONES, "speaker": "bare", "target": "arkit"})
            assert r.status_code == 422
            r = c.post("/v1/trajectories", json={"phones": PHONES, "speaker": "bare", "target": "oculus"})
            assert r.status_code == 200
            # a clone with an appearance model: its texture is in the file
            r = c.post("/v1/export?format=gltf", json={"phones": PHONES, "speaker": "tiny"})
            assert r.status_code == 200
            gltf = pygltflib.GLTF2.load_from_bytes(r.content)
            assert len(gltf.images) == 1 and gltf.images[0].mimeType == "image/png"
            assert gltf.materials[0].pbrMetallicRoughness.baseColorTexture.index == 0
    finally:
        svc.close()


def test_wire_targets_are_the_rigs_targets() -> None:
    from lipsync.api import schemas
    from lipsync.rigs import TARGETS

    enum = schemas.TrajectoryIn.model_json_schema()["properties"]["target"]["enum"]
    assert tuple(enum) == TARGETS


def test_a_stream_that_never_sends_its_options_is_a_504(face_service: LipsyncService) -> None:
    """The first line has the idle limit too (it waited for ever), answered as a plain problem."""
    import asyncio

    from lipsync.api.http import create_app

    svc = LipsyncService(Settings(models=face_service.settings.models, workers=0, stream_idle_timeout=0.3),
                         start_renderer=False)
    app = create_app(svc)
    sent: list[dict[str, Any]] = []

    async def call(ctype: bytes) -> None:
        async def receive() -> dict[str, Any]:
            await asyncio.sleep(3600)  # a client that sends nothing
            return {"type": "http.disconnect"}

        async def send(message: dict[str, Any]) -> None:
            sent.append(message)

        scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": "POST",
                 "scheme": "http", "path": "/v1/trajectories/stream", "raw_path": b"/v1/trajectories/stream",
                 "query_string": b"", "root_path": "", "headers": [(b"content-type", ctype)],
                 "client": ("127.0.0.1", 1), "server": ("127.0.0.1", 80), "state": {}}
        await asyncio.wait_for(app(scope, receive, send), 5)

    try:
        for ctype in (b"application/x-ndjson", b"application/json"):
            sent.clear()
            asyncio.run(call(ctype))
            assert sent[0]["type"] == "http.response.start" and sent[0]["status"] == 504, (ctype, sent)
    finally:
        svc.close()
