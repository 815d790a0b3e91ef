"""The client against a real server: ``lipsync.api.http.create_app`` under uvicorn on a free port in a
thread, and ``lipsync.api.grpc.GrpcServer`` on port 0, both over one ``LipsyncService``.

The service serves a stub clone whose control model is a known function of the phones (frame t of
phone k is ``[t, 10 k]``; gestures lead the acoustics by 20 ms), so every value that crosses the wire
can be checked. Rendering is replaced at ``LipsyncService.submit_render`` (after the service's own
validation) by a fake that answers ``Overloaded`` a set number of times, then an "MP4" naming what it
got, so that the real 503 + Retry-After and RESOURCE_EXHAUSTED paths are exercised without a GL
context. The same tests run on the four clients: REST / gRPC, sync / async.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import json
import socket
import threading
import time
import wave
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pytest
from lipsync import core
from lipsync.clone import Clone
from lipsync.errors import Overloaded
from lipsync.segments import Segment
from lipsync.settings import Settings
from lipsync_client import (
    AsyncGrpcClient,
    AsyncLipsyncClient,
    GrpcClient,
    Labels,
    LipsyncClient,
    Phone,
    ProblemError,
    RetryPolicy,
    TransportError,
)
from standins import standin_shape_model

RATE = 100.0
PARAMS = ["jaw", "lips"]
LEAD = 0.02


@dataclass
class StubSynthesis:
    frames: np.ndarray
    frame_rate: float
    gestures: list[Segment]
    system: str = "phmm"


class StubControl:
    """frames (T, 2): row t = [t, 10 * index of the phone sounding at t / RATE]."""

    systems = ("phmm", "hmm")

    def synthesize(self, segments: list[Segment], system: str = "phmm") -> StubSynthesis:
        n = int(round(segments[-1].end * RATE))
        ends = np.array([s.end for s in segments])
        k = np.minimum(np.searchsorted(ends, np.arange(n) / RATE, side="right"), len(segments) - 1)
        frames = np.stack([np.arange(n, dtype=float), 10.0 * k], axis=1)
        gestures = [Segment(s.phone, max(0.0, s.start - LEAD), s.end - LEAD) for s in segments]
        return StubSynthesis(frames, RATE, gestures, system)


def expected_frames(phones: list[tuple[str, float, float]]) -> list[list[float]]:
    """What StubControl gives, computed independently, loop by loop."""
    out = []
    for t in range(int(round(phones[-1][2] * RATE))):
        k = next((i for i, p in enumerate(phones) if t / RATE < p[2]), len(phones) - 1)
        out.append([float(t), 10.0 * k])
    return out


@dataclass
class FakeRenderer:
    """Stands in for the render pool: ``busy`` Overloaded answers first, then an 'MP4'."""

    busy: int = 0
    calls: int = 0
    seen: list[dict[str, Any]] = field(default_factory=list)

    def __call__(self, service: core.LipsyncService, req: core.RenderRequest) -> Future[core.RenderResult]:
        self.calls += 1
        p, _, _ = service._render_args(req)  # the service's own validation, unchanged
        if self.calls <= self.busy:
            raise Overloaded("all render workers are busy", retry_after=service.settings.retry_after)
        info = {"phones": [s.phone for s in p.segments], "size": req.size, "fps": req.fps,
                "audio": len(req.audio or b"")}
        self.seen.append(info)
        fut: Future[core.RenderResult] = Future()
        mp4 = b"\x00\x00\x00\x18ftypisom" + json.dumps(info).encode()
        fut.set_result(core.RenderResult(mp4=mp4, frames=1))
        return fut


@dataclass
class Servers:
    service: core.LipsyncService
    url: str
    grpc_target: str
    renderer: FakeRenderer


def _stub_shape() -> Any:
    """A linear shape model of the stub's two parameters (the stand-in's first two directions, on
    the default face mesh): the service fits the clone's rig maps from it at start-up."""
    full = standin_shape_model()
    shape = replace(full, parameters=list(PARAMS), basis=full.basis[: len(PARAMS)])
    shape.regions = full.mesh.regions  # type: ignore[attr-defined]
    return shape


def _stub_clone() -> Clone:
    meta = {"name": "stub", "frame_rate": RATE, "parameters": PARAMS, "units": ["mm", "mm"],
            "phone_set": "arpabet", "report": {"rmse": 0.5}}
    # an appearance so that the service offers renders (the FakeRenderer below makes them)
    return Clone(meta=meta, control=StubControl(), shape=_stub_shape(), appearance=object())


@pytest.fixture(scope="module")
def servers() -> Iterator[Servers]:

    settings = Settings(workers=0, retry_after=3.0, grpc_port=0)
    service = core.LipsyncService(settings, clones={"stub": _stub_clone()}, start_renderer=False)
    service.pool.state = "ready"  # no process pool in these tests: the fake below renders
    renderer = FakeRenderer()
    service.submit_render = lambda req: renderer(service, req)  # type: ignore[method-assign]

    with running(service) as (url, grpc_target):
        yield Servers(service, url, grpc_target, renderer)


@contextlib.contextmanager
def running(service: core.LipsyncService) -> Iterator[tuple[str, str]]:
    """``service`` on uvicorn (a free port, in a thread) and on gRPC (port 0): its URL and gRPC
    target, until the block ends."""
    import uvicorn
    from lipsync.api.grpc import GrpcServer
    from lipsync.api.http import create_app

    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(create_app(service), log_level="warning", access_log=False))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    grpc_server = GrpcServer(service, "127.0.0.1", 0).start()
    deadline = time.monotonic() + 30
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError("uvicorn did not start")
        time.sleep(0.02)
    try:
        yield f"http://127.0.0.1:{port}", f"127.0.0.1:{grpc_server.port}"
    finally:
        server.should_exit = True
        thread.join(10)
        grpc_server.stop(0)
        sock.close()


def new_client(kind: str, url: str, grpc_target: str, **kw: Any) -> Any:
    """A client of ``kind`` (one of :data:`KINDS`; the async ones wrapped in :class:`Sync`), its
    sleeps recorded unless ``sleep`` is given."""
    kw.setdefault("sleep", AsyncRecorder() if kind.endswith("async") else Recorder())
    if kind == "rest":
        return LipsyncClient(url, **kw)
    if kind == "grpc":
        return GrpcClient(grpc_target, **kw)
    if kind == "rest-async":
        return Sync(lambda: AsyncLipsyncClient(url, **kw))
    return Sync(lambda: AsyncGrpcClient(grpc_target, **kw))


class Recorder:
    """Injected sleep: records the waits, returns at once."""

    def __init__(self) -> None:
        self.waits: list[float] = []

    def __call__(self, seconds: float) -> None:
        self.waits.append(seconds)


class AsyncRecorder(Recorder):
    async def __call__(self, seconds: float) -> None:  # type: ignore[override]
        self.waits.append(seconds)


class Sync:
    """Run an async client's methods synchronously, so that one test body covers all four clients."""

    def __init__(self, make: Callable[[], Any]) -> None:
        self.loop = asyncio.new_event_loop()
        self.client = self.loop.run_until_complete(self._make(make))

    @staticmethod
    async def _make(make: Callable[[], Any]) -> Any:
        return make()

    def __getattr__(self, name: str) -> Any:
        fn = getattr(self.client, name)
        return lambda *a, **k: self.loop.run_until_complete(fn(*a, **k))

    def close(self) -> None:
        self.loop.run_until_complete(self.client.close())
        self.loop.close()


KINDS = ["rest", "rest-async", "grpc", "grpc-async"]


@pytest.fixture(params=KINDS)
def make_client(request: pytest.FixtureRequest, servers: Servers) -> Iterator[Callable[..., Any]]:
    made: list[Any] = []

    def make(**kw: Any) -> Any:
        kind = request.param
        kw.setdefault("sleep", AsyncRecorder() if kind.endswith("async") else Recorder())
        c = new_client(kind, servers.url, servers.grpc_target, **kw)
        c.recorder = kw["sleep"]
        made.append(c)
        return c

    yield make
    for c in made:
        c.close()


PHONES = [("pau", 0.0, 0.12), ("m", 0.12, 0.2), ("aa", 0.2, 0.35), ("pau", 0.35, 0.5)]


def wav_bytes(seconds: float = 0.5, rate: int = 16000) -> bytes:
    buf = io.BytesIO()
    with wave.open(buf, "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes(b"\x00\x00" * int(seconds * rate))
    return buf.getvalue()


def test_speakers(make_client: Callable[..., Any]) -> None:
    c = make_client()
    speakers = c.speakers()
    assert speakers.default == "stub"
    (s,) = speakers.speakers
    assert (s.id, s.parameters, s.units, s.frame_rate) == ("stub", PARAMS, ["mm", "mm"], RATE)
    assert s.systems == ["phmm", "hmm"] and s.report == {"rmse": 0.5}
    assert c.speaker("stub") == s


def test_trajectories_carry_every_frame(make_client: Callable[..., Any]) -> None:
    traj = make_client().trajectories([Phone(*p) for p in PHONES], system="hmm")
    assert (traj.speaker, traj.system, traj.parameters, traj.frame_rate) == ("stub", "hmm", PARAMS, RATE)
    assert traj.frames == expected_frames(PHONES)
    assert traj.as_array().shape == (50, 2)


def test_trajectories_from_labels_and_durations(make_client: Callable[..., Any]) -> None:
    c = make_client()
    htk = "".join(f"{round(s * 1e7)} {round(e * 1e7)} {p}\n" for p, s, e in PHONES)
    by_labels = c.trajectories(labels=Labels("htk", htk))
    by_durations = c.trajectories([(p, e - s) for p, s, e in PHONES])
    assert by_labels.frames == by_durations.frames == expected_frames(PHONES)


def test_boundaries(make_client: Callable[..., Any]) -> None:
    b = make_client().boundaries(PHONES)
    assert [p.phone for p in b.phones] == [p for p, _, _ in PHONES]
    for got, (_, start, end) in zip(b.phones, PHONES, strict=True):
        assert (got.start, got.end) == pytest.approx((start, end))
        assert got.gesture_end == pytest.approx(end - LEAD)
    assert b.phones[2].lag == pytest.approx(-LEAD)


def test_render_sends_the_audio(make_client: Callable[..., Any], servers: Servers) -> None:
    audio = wav_bytes()
    video = make_client().render(PHONES, audio=audio, size=256, fps=30)
    info = json.loads(video.data[len(b"\x00\x00\x00\x18ftypisom"):])
    assert info == {"phones": ["pau", "m", "aa", "pau"], "size": 256, "fps": 30.0, "audio": len(audio)}


def test_render_retries_while_overloaded(make_client: Callable[..., Any], servers: Servers) -> None:
    c = make_client()
    servers.renderer.busy, servers.renderer.calls = 2, 0
    try:
        video = c.render(PHONES)
    finally:
        servers.renderer.busy = 0
    assert servers.renderer.calls == 3
    assert c.recorder.waits == [3.0, 3.0], "waits the Retry-After the server sent"
    assert video.data.startswith(b"\x00\x00\x00\x18ftyp")


def test_render_gives_up_with_the_servers_problem(make_client: Callable[..., Any], servers: Servers) -> None:
    c = make_client(retry=RetryPolicy(attempts=2))
    servers.renderer.busy, servers.renderer.calls = 10, 0
    try:
        with pytest.raises(ProblemError) as info:
            c.render(PHONES)
    finally:
        servers.renderer.busy = 0
    err = info.value
    assert servers.renderer.calls == 2 and c.recorder.waits == [3.0]
    assert (err.status, err.retry_after, err.attempts) == (503, 3.0, 2)
    assert "overloaded" in err.type and "busy" in err.detail


def test_faults_name_every_field(make_client: Callable[..., Any]) -> None:
    c = make_client()
    with pytest.raises(ProblemError) as info:
        c.trajectories([("pau", 0.0, 0.1), ("qq", 0.1, 0.2), ("zz", 0.2, 0.3)])
    err = info.value
    assert err.status == 422 and "unknown-phone" in err.type
    fields = " ".join(f"{e.field} {e.reason}" for e in err.errors)
    assert "qq" in fields and "zz" in fields
    assert c.recorder.waits == [], "a client fault is not retried"
    with pytest.raises(ProblemError) as info:
        c.speaker("nobody")
    assert info.value.status == 404
    with pytest.raises(ProblemError) as info:
        c.trajectories(labels=Labels("htk", "0 100 pau\nnot a label line at all\n"))
    assert info.value.status == 400 and any(e.line == 2 for e in info.value.errors)


def test_render_size_out_of_range(make_client: Callable[..., Any]) -> None:
    with pytest.raises(ProblemError) as info:
        make_client().render(PHONES, size=100)
    assert info.value.status == 422 and [e.field for e in info.value.errors] == ["size"]


@pytest.mark.parametrize("method", ["speakers", "health", "ready"])
@pytest.mark.parametrize("kind", KINDS)
def test_unreachable_server_is_a_transport_error(kind: str, method: str) -> None:
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sock.close()  # nothing listens here now
    recorder: Any = AsyncRecorder() if kind.endswith("async") else Recorder()
    policy = RetryPolicy(attempts=2, backoff=0.01, jitter=0.0)
    c: Any
    if kind == "rest":
        c = LipsyncClient(f"http://127.0.0.1:{port}", retry=policy, sleep=recorder, timeout=5)
    elif kind == "grpc":
        c = GrpcClient(f"127.0.0.1:{port}", retry=policy, sleep=recorder, timeout=5)
    elif kind == "rest-async":
        c = Sync(lambda: AsyncLipsyncClient(f"http://127.0.0.1:{port}", retry=policy, sleep=recorder,
                                            timeout=5))
    else:
        c = Sync(lambda: AsyncGrpcClient(f"127.0.0.1:{port}", retry=policy, sleep=recorder, timeout=5))
    try:
        with pytest.raises(TransportError):
            getattr(c, method)()
        assert recorder.waits == [0.01]
    finally:
        c.close()


def test_health_and_readiness(make_client: Callable[..., Any]) -> None:
    c = make_client()
    assert c.health()["status"] == "ok"
    assert c.ready()["ready"] is True


def test_a_speaker_id_is_one_path_segment(make_client: Callable[..., Any]) -> None:
    """Over REST the id is quoted as one segment: ``stub/../stub`` is no path to ``stub``, ``.`` and
    ``../speakers`` no path to the list; every protocol answers NOT_FOUND, and ``""`` is refused."""
    c = make_client()
    for sid in ["stub/../stub", "../speakers", ".", "..", "stub?x=1", "stub#x", "stub%2F"]:
        with pytest.raises(ProblemError) as info:
            c.speaker(sid)
        assert info.value.status == 404, sid
    with pytest.raises(ValueError, match="speaker id"):
        c.speaker("")
    assert c.speaker("stub").id == "stub"


@pytest.mark.parametrize("sid,path", [
    ("a b", "/v1/speakers/a%20b"),
    ("x/y", "/v1/speakers/x%2Fy"),
    ("..", "/v1/speakers/%2E%2E"),
    (".", "/v1/speakers/%2E"),
    ("é?#", "/v1/speakers/%C3%A9%3F%23"),
    ("%41", "/v1/speakers/%2541"),
])
def test_rest_quotes_the_speaker_id(sid: str, path: str) -> None:
    import httpx

    seen: list[bytes] = []

    def server(request: httpx.Request) -> httpx.Response:
        seen.append(request.url.raw_path)
        return httpx.Response(200, json={"id": sid, "frame_rate": RATE, "parameters": PARAMS})

    with LipsyncClient("http://lipsync.test", transport=httpx.MockTransport(server)) as c:
        assert c.speaker(sid).id == sid
    assert seen == [path.encode()]


@pytest.mark.parametrize("kind", KINDS)
def test_constructor_refuses_a_url_without_scheme_and_a_timeout_of_0(kind: str) -> None:
    url, target = "http://127.0.0.1:1", "127.0.0.1:1"
    cases: list[tuple[str, dict[str, Any]]] = [
        (url, {"timeout": 0}), (url, {"timeout": -1.0}), (url, {"timeout": float("nan")}),
        (url, {"render_timeout": 0})]
    if kind.startswith("rest"):
        cases += [(u, {}) for u in ("127.0.0.1:8000", "localhost:8000", "ftp://h:1", "http://")]
    for where, kw in cases:
        with pytest.raises(ValueError, match="timeout|http://"):
            new_client(kind, where, target, **kw).close()
    new_client(kind, url, target, timeout=0.5).close()


@pytest.mark.parametrize("kind", ["grpc", "grpc-async"])
def test_stream_utterance_timeout_must_be_above_0(kind: str) -> None:
    c = new_client(kind, "", "127.0.0.1:1")
    try:
        with pytest.raises(ValueError, match="timeout"):
            if kind == "grpc":
                next(iter(c.stream_utterance(PHONES, timeout=0)))
            else:
                async def first() -> Any:
                    async for ch in c.client.stream_utterance(PHONES, timeout=0):
                        return ch
                c.loop.run_until_complete(first())
    finally:
        c.close()


# --- 501 / UNIMPLEMENTED (rendering disabled on the server) are never retried ------------------------

DISABLED = {"type": "https://lipsync.dev/problems/not-implemented", "title": "Not implemented", "status": 501,
            "detail": "rendering is disabled on this server", "errors": []}


@contextlib.contextmanager
def grpc_stub_server(code: Any, problem: dict[str, Any] | None) -> Iterator[tuple[str, list[str]]]:
    """A gRPC server whose Render answers ``code`` (with ``problem`` in ``lipsync-problem-bin``) and
    which knows no other lipsync method (grpc answers those UNIMPLEMENTED itself); the calls seen."""
    from concurrent.futures import ThreadPoolExecutor

    import grpc

    calls: list[str] = []

    def render(request: bytes, context: Any) -> None:
        calls.append("Render")
        if problem is not None:
            context.set_trailing_metadata((("lipsync-problem-bin", json.dumps(problem).encode()),))
        context.abort(code, problem["detail"] if problem else "no")

    handler = grpc.method_handlers_generic_handler(
        "lipsync.v1.Lipsync", {"Render": grpc.unary_unary_rpc_method_handler(render)})
    server = grpc.server(ThreadPoolExecutor(2), handlers=(handler,))
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    try:
        yield f"127.0.0.1:{port}", calls
    finally:
        server.stop(0)


@pytest.mark.parametrize("status,tries", [(501, 1), (503, 4)])  # 503: the stub can tell a retry
@pytest.mark.parametrize("kind", KINDS)
def test_rendering_disabled_is_not_retried(kind: str, status: int, tries: int) -> None:
    import grpc
    import httpx

    problem = {**DISABLED, "status": status}
    calls: list[str] = []

    def rest(request: httpx.Request) -> httpx.Response:
        calls.append(request.url.path)
        return httpx.Response(status, headers={"content-type": "application/problem+json"}, json=problem)

    code = grpc.StatusCode.UNIMPLEMENTED if status == 501 else grpc.StatusCode.UNAVAILABLE
    with grpc_stub_server(code, problem) as (target, grpc_calls):
        kw: dict[str, Any] = {"retry": RetryPolicy(attempts=4, backoff=0.01)}
        if kind == "rest":
            kw["transport"] = httpx.MockTransport(rest)
        elif kind == "rest-async":
            async def arest(request: httpx.Request) -> httpx.Response:
                return rest(request)
            kw["transport"] = httpx.MockTransport(arest)
        c = new_client(kind, "http://lipsync.test", target, **kw)
        try:
            with pytest.raises(ProblemError) as info:
                c.render(PHONES)
            if kind.startswith("grpc"):
                assert info.value.code == code.name
                with pytest.raises(ProblemError) as unknown:  # a method the server does not know
                    c.speakers()
                assert (unknown.value.status, unknown.value.code) == (501, "UNIMPLEMENTED")
        finally:
            c.close()
        seen = grpc_calls if kind.startswith("grpc") else calls
    assert len(seen) == tries and (info.value.status, info.value.attempts) == (status, tries)
    assert "disabled" in info.value.detail


def test_a_retry_policy_cannot_list_501_or_unimplemented() -> None:
    from lipsync_client.retry import RETRY_CODES, RETRY_STATUSES

    with pytest.raises(ValueError, match="501"):
        RetryPolicy(statuses=RETRY_STATUSES | {501})
    with pytest.raises(ValueError, match="UNIMPLEMENTED"):
        RetryPolicy(codes=RETRY_CODES | {"UNIMPLEMENTED"})
    assert 501 not in RetryPolicy().statuses and "UNIMPLEMENTED" not in RetryPolicy().codes


# --- frame_rate reaches the gRPC server only when given ----------------------------------------------


def _presence_pb() -> Any:
    """``lipsync_pb2`` with ``frame_rate`` of Utterance and StreamOptions as proto3 ``optional`` (as it
    is being made; wire compatible), built from the shipped descriptor, so presence can be checked
    whichever way the shipped .proto declares it."""
    import types

    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    from lipsync.api.proto.lipsync.v1 import lipsync_pb2 as pb

    fdp = descriptor_pb2.FileDescriptorProto()
    pb.DESCRIPTOR.CopyToProto(fdp)
    optional = {("Utterance", "frame_rate"), ("StreamOptions", "frame_rate")}
    for msg in fdp.message_type:
        for f in msg.field:
            if (msg.name, f.name) in optional and not f.proto3_optional:
                f.proto3_optional = True
                f.oneof_index = len(msg.oneof_decl)
                msg.oneof_decl.add(name="_frame_rate")
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    return types.SimpleNamespace(**{
        m.name: message_factory.GetMessageClass(pool.FindMessageTypeByName(f"{fdp.package}.{m.name}"))
        for m in fdp.message_type})


def test_grpc_sets_frame_rate_only_when_given(monkeypatch: pytest.MonkeyPatch) -> None:
    from lipsync_client import grpc_codec as client_grpc

    monkeypatch.setattr(client_grpc, "pb", _presence_pb())
    for rate, present in [(None, False), (0, True), (0.0, True), (60, True)]:
        u = client_grpc._utterance(PHONES, None, None, "phmm", None, rate)
        opts = client_grpc._stream_options(None, "phmm", None, rate, "parameters", None).options
        for m in (u, opts):
            assert m.HasField("frame_rate") is present, (rate, m)
            assert m.frame_rate == float(rate or 0)


# --- the command line, in-process, against the same servers -------------------------------------------


def _where(kind: str, servers: Any) -> list[str]:
    """CLI options reaching ``servers`` (anything with ``url`` and ``grpc_target``) by ``kind``."""
    return ["--url", servers.url] if kind == "rest" else ["--grpc", servers.grpc_target]


@pytest.mark.parametrize("kind", ["rest", "grpc"])
def test_cli_say_sends_the_tts_phones_and_audio(kind: str, servers: Servers, tmp_path: Any,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    from lipsync import tts
    from lipsync_client.cli import main

    if not any(tts.available().values()):
        pytest.skip("neither festival nor espeak-ng is installed")
    out, wav = tmp_path / "hello.mp4", tmp_path / "hello.wav"
    servers.renderer.seen.clear()
    rc = main([*_where(kind, servers), "say", "Hello there.", "-o", str(out), "--wav", str(wav),
               "--size", "256"])
    assert rc == 0, capsys.readouterr().err
    (info,) = servers.renderer.seen
    assert info["audio"] == wav.stat().st_size > 1000, "the TTS WAV went to the service whole"
    assert info["size"] == 256
    assert info["phones"][0] == "pau" and {"hh", "dh"} & set(info["phones"])
    assert out.read_bytes() == b"\x00\x00\x00\x18ftypisom" + json.dumps(info).encode()


@pytest.mark.parametrize("kind", ["rest", "grpc"])
def test_cli_say_writes_trajectories_csv(kind: str, servers: Servers, tmp_path: Any) -> None:
    from lipsync import tts
    from lipsync_client.cli import main

    if not any(tts.available().values()):
        pytest.skip("neither festival nor espeak-ng is installed")
    out = tmp_path / "hello.csv"
    assert main([*_where(kind, servers), "say", "Hello.", "--tts", "espeak" if not tts.available()["festival"]
                 else "festival", "-o", str(out)]) == 0
    rows = out.read_text().splitlines()
    assert rows[0] == "time," + ",".join(PARAMS)
    values = [[float(v) for v in r.split(",")] for r in rows[1:]]
    assert [v[1] for v in values] == [float(t) for t in range(len(values))], "frame index column of the stub"
    assert values[-1][0] == pytest.approx((len(values) - 1) / RATE)


XSAMPA = {"pau": "_", "m": "m", "aa": "A"}


@pytest.mark.parametrize("suffix,fmt,text", [
    (".lab", "htk", "".join(f"{round(s * 1e7)} {round(e * 1e7)} {p}\n" for p, s, e in PHONES)),
    (".pho", "mbrola", "".join(f"{XSAMPA[p]} {round((e - s) * 1000)}\n" for p, s, e in PHONES)),
    (".json", "espeak", json.dumps([{"phone": p, "start": s, "end": e} for p, s, e in PHONES])),
])
def test_cli_trajectories_from_label_files(suffix: str, fmt: str, text: str, servers: Servers, tmp_path: Any,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    from lipsync_client.cli import main

    labels = tmp_path / f"utt{suffix}"
    labels.write_text(text)
    phone_set = "xsampa" if fmt == "mbrola" else "arpabet"
    rc = main(["--url", servers.url, "trajectories", str(labels), "--phone-set", phone_set])
    assert rc == 0, capsys.readouterr().err
    got = json.loads(capsys.readouterr().out)
    assert got["frames"] == expected_frames(PHONES)


def test_cli_reports_problems_and_unreachable_servers(servers: Servers, tmp_path: Any,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    from lipsync_client.cli import main

    assert main(["--url", servers.url, "boundaries", "--phones", "pau:0.1 qq:0.1"]) == 1
    err = capsys.readouterr().err
    assert "422" in err and "qq" in err
    assert main(["--url", servers.url, "render", "--phones", "pau:0.1", "-o", str(tmp_path / "x.mp4"),
                 "--size", "5000"]) == 1
    assert "size" in capsys.readouterr().err
    assert main(["--url", "http://127.0.0.1:9", "--retries", "0", "speakers"]) == 3
    assert main(["--url", servers.url, "trajectories"]) == 2
    assert main(["--url", servers.url, "say", "hi", "-o", str(tmp_path / "x.gif")]) == 2


def test_cli_speakers_and_boundaries(servers: Servers, capsys: pytest.CaptureFixture[str]) -> None:
    from lipsync_client.cli import main

    assert main(["--grpc", servers.grpc_target, "speakers"]) == 0
    assert json.loads(capsys.readouterr().out)["default"] == "stub"
    assert main(["--url", servers.url, "boundaries", "--phones", "pau:0.1 m:0.1 aa:0.2"]) == 0
    phones = json.loads(capsys.readouterr().out)["phones"]
    assert [p["phone"] for p in phones] == ["pau", "m", "aa"]
    assert phones[2]["gesture_start"] == pytest.approx(0.2 - LEAD)


# --- the dialog-manager example ------------------------------------------------------------------------


def _dialog_module() -> Any:
    import importlib.util
    import sys
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "clients" / "examples" / "dialog_loop.py"
    spec = importlib.util.spec_from_file_location("dialog_loop", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("kind", ["rest", "grpc"])
def test_dialog_loop_gives_audio_and_face_per_turn(kind: str, servers: Servers, tmp_path: Any) -> None:
    from lipsync import tts

    if not any(tts.available().values()):
        pytest.skip("neither festival nor espeak-ng is installed")
    dialog_loop = _dialog_module()
    frames: list[tuple[float, list[float]]] = []

    async def go(mode: str) -> list[Any]:
        target = servers.grpc_target
        client: Any = AsyncLipsyncClient(servers.url) if kind == "rest" else AsyncGrpcClient(target)
        lines = ["hello", "", "what is the weather?"]
        try:
            return list(await dialog_loop.dialog(client, lines, tmp_path / mode, mode=mode, realtime=False,
                                                 on_frame=lambda t, names, v: frames.append((t, v))))
        finally:
            await client.close()

    servers.renderer.seen.clear()
    videos = asyncio.run(go("video"))
    assert [v.name for v in videos] == ["turn-001.mp4", "turn-003.mp4"]
    assert [s["audio"] for s in servers.renderer.seen] == [
        (tmp_path / "video" / f"turn-00{i}.wav").stat().st_size for i in (1, 3)]
    trajs = asyncio.run(go("trajectories"))
    assert len(trajs) == 2
    n = [len(json.loads(p.read_text())["frames"]) for p in trajs]
    assert len(frames) == sum(n) and n[0] > 10
    assert [t for t, _ in frames[: n[0]]] == pytest.approx([i / RATE for i in range(n[0])])


# --- through the compose load balancer's nginx.conf ----------------------------------------------------


@pytest.fixture(scope="module")
def balancer(servers: Servers) -> Iterator[tuple[str, str]]:
    """docker/nginx.conf, run by the local nginx with the replica name ``lipsync`` pointed at the test
    servers and its listen ports moved to free ones; otherwise the file as compose mounts it."""
    import re
    import shutil
    import subprocess
    import tempfile
    from pathlib import Path

    import httpx

    if shutil.which("nginx") is None:
        pytest.skip("nginx is not installed (apt-get install nginx-light)")
    conf = (Path(__file__).resolve().parents[2] / "docker" / "nginx.conf").read_text()
    rest_port = int(servers.url.rsplit(":", 1)[1])
    grpc_port = int(servers.grpc_target.rsplit(":", 1)[1])
    ports = []
    for _ in range(2):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            ports.append(s.getsockname()[1])
    conf = conf.replace("lipsync:8000", f"127.0.0.1:{rest_port}")
    conf = conf.replace("lipsync:50051", f"127.0.0.1:{grpc_port}")
    conf = re.sub(r"listen\s+8000\s*;", f"listen 127.0.0.1:{ports[0]};", conf)
    conf = re.sub(r"listen\s+50051\s+http2\s*;", f"listen 127.0.0.1:{ports[1]} http2;", conf)
    # nginx's workers run as an unprivileged user: its temp folders must be reachable by it, as /tmp
    # (a tmpfs) is in the container, which pytest's private tmp_path is not.
    prefix = Path(tempfile.mkdtemp(prefix="lipsync-nginx-"))
    prefix.chmod(0o755)
    conf = conf.replace("/tmp/", f"{prefix}/")
    (prefix / "nginx.conf").write_text(conf)
    command = ["nginx", "-p", str(prefix), "-c", str(prefix / "nginx.conf"), "-g", "daemon off;"]
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        url = f"http://127.0.0.1:{ports[0]}"
        deadline = time.monotonic() + 20
        while True:
            try:
                if httpx.get(f"{url}/lb/healthz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"nginx did not start: {proc.stderr.read() if proc.stderr else ''!r}")
            time.sleep(0.1)
        yield url, f"127.0.0.1:{ports[1]}"
    finally:
        proc.terminate()
        proc.wait(10)
        shutil.rmtree(prefix, ignore_errors=True)


@pytest.mark.parametrize("kind", ["rest", "grpc"])
def test_through_the_balancer(kind: str, balancer: tuple[str, str], servers: Servers) -> None:
    url, target = balancer
    c: Any = LipsyncClient(url, sleep=Recorder()) if kind == "rest" else GrpcClient(target, sleep=Recorder())
    try:
        assert c.trajectories(PHONES).frames == expected_frames(PHONES)
        audio = wav_bytes()
        info = json.loads(c.render(PHONES, audio=audio).data[len(b"\x00\x00\x00\x18ftypisom"):])
        assert info["audio"] == len(audio)
        servers.renderer.busy, servers.renderer.calls = 1, 0
        try:
            c.render(PHONES)
        finally:
            servers.renderer.busy = 0
        assert servers.renderer.calls == 2 and c.sleep.waits == [3.0], "Retry-After survives the balancer"
        with pytest.raises(ProblemError) as info_err:
            c.trajectories([("qq", 0.0, 0.1)])
        assert info_err.value.status == 422 and info_err.value.errors
    finally:
        c.close()


# --- gRPC streaming --------------------------------------------------------------------------------------


def test_grpc_stream_trajectories_equal_the_unary_call(servers: Servers) -> None:
    with GrpcClient(servers.grpc_target, sleep=Recorder()) as c:
        chunks = list(c.stream_trajectories(PHONES, chunk_frames=7))
        whole = c.trajectories(PHONES)
    assert [ch.first_frame for ch in chunks] == list(range(0, 50, 7))
    assert [ch.last for ch in chunks] == [False] * (len(chunks) - 1) + [True]
    assert [row for ch in chunks for row in ch.frames] == whole.frames == expected_frames(PHONES)
    assert chunks[-1].parameters == PARAMS and chunks[-1].times[-1] == pytest.approx(49 / RATE)


def test_grpc_stream_render_retries_until_the_first_piece(servers: Servers) -> None:
    recorder = AsyncRecorder()
    audio = wav_bytes()

    async def go() -> bytes:
        async with AsyncGrpcClient(servers.grpc_target, sleep=recorder) as c:
            return b"".join([piece async for piece in c.stream_render(PHONES, audio=audio, chunk_bytes=16)])

    servers.renderer.busy, servers.renderer.calls = 2, 0
    try:
        data = asyncio.run(go())
    finally:
        servers.renderer.busy = 0
    assert servers.renderer.calls == 3 and recorder.waits == [3.0, 3.0]
    assert json.loads(data[len(b"\x00\x00\x00\x18ftypisom"):])["audio"] == len(audio)
    with GrpcClient(servers.grpc_target, sleep=Recorder()) as c, pytest.raises(ProblemError) as info:
        list(c.stream_trajectories([("qq", 0.0, 0.1)]))
    assert info.value.status == 422
