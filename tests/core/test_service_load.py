"""Behaviour under load, over a real uvicorn and a real render pool (spawned workers, real GL):
renders and trajectories together, the bounded queue (503 + Retry-After / RESOURCE_EXHAUSTED), time
limits (504 / DEADLINE_EXCEEDED), readiness, and SIGTERM draining `lipsync serve`."""

from __future__ import annotations

import asyncio
import base64
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import grpc
import httpx
import pytest
from lipsync.api.grpc import GrpcServer
from lipsync.api.proto.lipsync.v1 import lipsync_pb2 as pb
from lipsync.api.proto.lipsync.v1 import lipsync_pb2_grpc as pb_grpc
from lipsync.core import LipsyncService, PhoneSpec, RenderRequest
from lipsync.settings import Settings
from service_support import PHONES, free_port, running_uvicorn, write_wav

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")


def long_phones(seconds: float) -> list[dict]:
    """Alternating vowels and consonants covering ``seconds``."""
    out, t, cycle = [], 0.0, ["aa", "m", "iy", "s", "uw", "t"]
    i = 0
    while t < seconds - 1e-9:
        d = min(0.1, seconds - t)
        out.append({"phone": cycle[i % len(cycle)], "start": round(t, 6), "end": round(t + d, 6)})
        t += d
        i += 1
    return out


def wait_ready(url: str, timeout: float = 120.0) -> dict:
    deadline = time.monotonic() + timeout
    body: dict = {}
    while time.monotonic() < deadline:
        r = httpx.get(url + "/readyz?require=clones,renderer", timeout=5)  # these tests render
        body = r.json()
        if r.status_code == 200:
            return body
        assert body["renderer"] in ("starting", "ready"), body
        time.sleep(0.2)
    raise AssertionError(f"not ready: {body}")


@pytest.fixture(scope="module")
def render_service(service_models: Path) -> Iterator[LipsyncService]:
    """One render worker and no waiting room: a second concurrent render is refused."""
    svc = LipsyncService(Settings(models=service_models, workers=1, render_queue=0, retry_after=3))
    yield svc
    svc.close()


@pytest.fixture(scope="module")
def url(render_service: LipsyncService) -> Iterator[str]:
    with running_uvicorn(render_service) as base:
        wait_ready(base)
        yield base


def test_render_mp4(url: str) -> None:
    audio = base64.b64encode(write_wav(0.5)).decode()
    r = httpx.post(
        url + "/v1/render", json={"phones": PHONES, "size": 256, "fps": 25, "audio": audio}, timeout=120
    )
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "video/mp4"
    assert r.content[4:8] == b"ftyp"
    multipart = httpx.post(
        url + "/v1/render",
        files={
            "request": (None, _json({"phones": PHONES, "size": 256})),
            "audio": ("a.wav", write_wav(0.5), "audio/wav"),
        },
        timeout=120,
    )
    assert multipart.status_code == 200 and multipart.content[4:8] == b"ftyp"
    metrics = httpx.get(url + "/metrics").text
    frames = [line for line in metrics.splitlines() if line.startswith("lipsync_frames_rendered_total")]
    assert frames and float(frames[0].split()[-1]) >= 2 * round(0.5 * 25)


def test_render_frame_count_follows_the_labels_at_60_fps(url: str, tmp_path: Path) -> None:
    """The labels end at 0.55 s: round(0.55 * 60) = 33 video frames, whatever the 50 Hz trajectory's
    length (28 frames = 0.56 s would give 34)."""
    import imageio_ffmpeg

    phones = [*PHONES[:-1], {"phone": "pau", "start": 0.33, "end": 0.55}]
    r = httpx.post(url + "/v1/render", json={"phones": phones, "size": 256, "fps": 60}, timeout=120)
    assert r.status_code == 200, r.text
    path = tmp_path / "v.mp4"
    path.write_bytes(r.content)
    frames, _secs = imageio_ffmpeg.count_frames_and_secs(str(path))
    assert frames == 33


def test_audio_of_the_wrong_length_is_a_4xx(url: str) -> None:
    audio = base64.b64encode(write_wav(3.0)).decode()
    r = httpx.post(url + "/v1/render", json={"phones": PHONES, "size": 256, "audio": audio}, timeout=120)
    assert r.status_code == 422 and r.json()["type"].endswith("bad-audio"), r.text


def _json(obj: object) -> str:
    import json

    return json.dumps(obj)


def test_render_and_trajectories_together(url: str) -> None:
    """Trajectories keep being answered while a long render runs; then both succeed."""
    result: dict = {}

    def render() -> None:
        result["r"] = httpx.post(
            url + "/v1/render", json={"phones": long_phones(10.0), "size": 512, "fps": 25}, timeout=120
        )

    t = threading.Thread(target=render)
    t0 = time.monotonic()
    t.start()
    latencies = []
    while t.is_alive() and len(latencies) < 200:
        s = time.monotonic()
        r = httpx.post(url + "/v1/trajectories", json={"phones": long_phones(5.0)}, timeout=10)
        latencies.append(time.monotonic() - s)
        assert r.status_code == 200
    t.join(120)
    render_s = time.monotonic() - t0
    assert result["r"].status_code == 200 and result["r"].content[4:8] == b"ftyp"
    # Answered while the render was in flight (the loop only runs while it is): the server process
    # is not blocked by renders. How fast is for benchmarks/service.py, not for a unit test.
    assert len(latencies) >= 3, f"only {len(latencies)} trajectory requests during a {render_s:.1f} s render"


def test_full_queue_is_503_with_retry_after(url: str, render_service: LipsyncService) -> None:
    done: dict = {}

    def render() -> None:
        done["r"] = httpx.post(
            url + "/v1/render", json={"phones": long_phones(3.0), "size": 256}, timeout=120
        )

    t = threading.Thread(target=render)
    t.start()
    deadline = time.monotonic() + 10
    while render_service.pool.in_flight == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    r = httpx.post(url + "/v1/render", json={"phones": PHONES, "size": 256}, timeout=30)
    assert r.status_code == 503 and r.headers["retry-after"] == "3", r.text
    assert r.json()["type"].endswith("overloaded")
    assert "lipsync_render_queue_length 1.0" in httpx.get(url + "/metrics").text
    server = GrpcServer(render_service, "127.0.0.1", 0).start()
    try:
        with grpc.insecure_channel(f"127.0.0.1:{server.port}") as ch:
            stub = pb_grpc.LipsyncStub(ch)
            req = pb.RenderRequest(
                utterance=pb.Utterance(phones=pb.PhoneList(phones=[pb.Phone(**p) for p in PHONES])), size=256
            )
            with pytest.raises(grpc.RpcError) as info:
                stub.Render(req)
            assert info.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
            assert dict(info.value.trailing_metadata())["retry-after"] == "3"
    finally:
        server.stop(1)
    t.join(120)
    assert done["r"].status_code == 200


def test_time_limits(service_models: Path) -> None:
    svc = LipsyncService(
        Settings(models=service_models, workers=1, render_timeout=0.2, request_timeout=0.0001)
    )
    try:
        with running_uvicorn(svc) as base:
            wait_ready(base)
            r = httpx.post(base + "/v1/render", json={"phones": long_phones(3.0), "size": 256}, timeout=60)
            assert r.status_code == 504 and r.json()["type"].endswith("deadline-exceeded"), r.text
            r = httpx.post(base + "/v1/trajectories", json={"phones": long_phones(30.0)}, timeout=60)
            assert r.status_code == 504, r.text
        server = GrpcServer(svc, "127.0.0.1", 0).start()
        try:
            with grpc.insecure_channel(f"127.0.0.1:{server.port}") as ch:
                stub = pb_grpc.LipsyncStub(ch)
                u = pb.Utterance(phones=pb.PhoneList(phones=[pb.Phone(**p) for p in long_phones(3.0)]))
                with pytest.raises(grpc.RpcError) as info:
                    stub.Render(pb.RenderRequest(utterance=u, size=256), timeout=30)
                assert info.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED
                # the streamed trajectory keeps the unary call's limit (it ignored request_timeout)
                long = pb.Utterance(phones=pb.PhoneList(phones=[pb.Phone(**p) for p in long_phones(60.0)]),
                                    frame_rate=1000.0)  # 60 000 resampled frames: well past 1 ms
                with pytest.raises(grpc.RpcError) as info:
                    list(stub.StreamTrajectories(pb.TrajectoryRequest(utterance=long), timeout=30))
                assert info.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED
        finally:
            server.stop(1)
    finally:
        svc.close()


def test_sigterm_drains_requests_in_flight(service_models: Path, tmp_path: Path) -> None:
    port, gport = free_port(), free_port()
    env = {**os.environ, "LIPSYNC_DRAIN_TIMEOUT": "60"}
    log = open(tmp_path / "serve.log", "wb")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "lipsync.cli",
            "serve",
            "--models",
            str(service_models),
            "--port",
            str(port),
            "--grpc-port",
            str(gport),
            "--workers",
            "1",
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
        env=env,
    )
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                if httpx.get(base + "/healthz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.1)
        wait_ready(base)
        result: dict = {}

        def render() -> None:
            result["r"] = httpx.post(
                base + "/v1/render", json={"phones": long_phones(4.0), "size": 512}, timeout=120
            )

        t = threading.Thread(target=render)
        t.start()
        time.sleep(0.5)  # the render is in flight
        proc.send_signal(signal.SIGTERM)
        t.join(120)
        assert result["r"].status_code == 200 and result["r"].content[4:8] == b"ftyp"
        assert proc.wait(60) == 0
        with pytest.raises(httpx.HTTPError):
            httpx.get(base + "/healthz", timeout=1)
    finally:
        if proc.poll() is None:
            proc.kill()
        log.close()
    assert b"lipsync: stopped" in (tmp_path / "serve.log").read_bytes()


def test_refuses_a_clone_that_fails_its_check(service_models: Path, tmp_path: Path) -> None:
    import shutil

    bad = tmp_path / "models"
    shutil.copytree(service_models, bad)
    npz = bad / "tiny" / "control.npz"
    npz.write_bytes(npz.read_bytes()[:-10] + b"0123456789")
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "lipsync.cli",
            "serve",
            "--models",
            str(bad),
            "--port",
            str(free_port()),
            "--grpc-port",
            "-1",
        ],
        capture_output=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert b"sha256" in proc.stderr and b"control.npz" in proc.stderr


def test_a_dead_worker_is_replaced(service_models: Path) -> None:
    """A render worker killed mid-render: that request gets 503, the pool restarts, the next renders."""
    svc = LipsyncService(Settings(models=service_models, workers=1))
    try:
        with running_uvicorn(svc) as base:
            wait_ready(base)
            result: dict = {}

            def render() -> None:
                result["r"] = httpx.post(
                    base + "/v1/render", json={"phones": long_phones(4.0), "size": 512}, timeout=120
                )

            t = threading.Thread(target=render)
            t.start()
            deadline = time.monotonic() + 10
            while svc.pool.in_flight == 0 and time.monotonic() < deadline:
                time.sleep(0.01)
            time.sleep(0.3)
            executor = svc.pool._executor
            assert executor is not None
            for proc in list(executor._processes.values()):  # type: ignore[attr-defined]
                proc.kill()
            t.join(60)
            assert result["r"].status_code == 503, result["r"].text
            wait_ready(base)
            again = httpx.post(base + "/v1/render", json={"phones": PHONES, "size": 256}, timeout=120)
            assert again.status_code == 200 and again.content[4:8] == b"ftyp"
    finally:
        svc.close()


DEFAULT_MODELS = Path(__file__).resolve().parents[2] / "models"


@pytest.mark.skipif(
    not (DEFAULT_MODELS / "jd3" / "manifest.json").is_file(), reason="models/jd3 not there yet"
)
def test_the_default_clone_end_to_end() -> None:
    """Default settings (models/jd3): trajectories, boundaries and a render with audio over HTTP."""
    svc = LipsyncService(Settings(workers=1))
    try:
        with running_uvicorn(svc) as base:
            wait_ready(base)
            assert httpx.get(base + "/v1/speakers").json()["default"] == "jd3"
            t = httpx.post(base + "/v1/trajectories", json={"phones": PHONES}).json()
            assert len(t["frames"]) == 25 and len(t["frames"][0]) == len(t["parameters"])
            b = httpx.post(base + "/v1/boundaries", json={"phones": PHONES}).json()
            assert [p["phone"] for p in b["phones"]] == [p["phone"] for p in PHONES]
            audio = base64.b64encode(write_wav(0.5)).decode()
            r = httpx.post(
                base + "/v1/render", json={"phones": PHONES, "audio": audio, "size": 256}, timeout=120
            )
            assert r.status_code == 200 and r.content[4:8] == b"ftyp", r.text[:300]
    finally:
        svc.close()


def test_a_drain_running_out_cancels_the_queued_renders(service_models: Path) -> None:
    """begin_drain: a second before the grace ends, the renders no worker has started are cancelled
    and their callers get Unavailable (503 / UNAVAILABLE, retried elsewhere) instead of being cut
    off by the server's shutdown (a 500), and the pool does not render them after the drain."""
    from lipsync.errors import Unavailable

    svc = LipsyncService(Settings(models=service_models, workers=1, render_queue=4))
    try:
        deadline = time.monotonic() + 120
        while svc.readiness()["renderer"] != "ready" and time.monotonic() < deadline:
            time.sleep(0.1)
        phones = [PhoneSpec(p["phone"], p["start"], p["end"]) for p in long_phones(12.0)]  # 2-3 s to render

        async def main() -> list[object]:
            jobs = [asyncio.ensure_future(svc.render_async(RenderRequest(phones=phones))) for _ in range(5)]
            await asyncio.sleep(0.8)  # admitted; one running, one in the worker's queue, three waiting
            svc.begin_drain(1.0)  # the grace runs out at once: cancel the queued ones now
            return list(await asyncio.gather(*jobs, return_exceptions=True))

        results = asyncio.run(main())
        done = [r for r in results if not isinstance(r, BaseException)]
        refused = [r for r in results if isinstance(r, Unavailable)]
        # the one a worker had started is rendered; the rest are refused, including the one the
        # executor had already put in the worker's queue (a future that cannot be cancelled)
        assert len(done) == 1 and len(refused) == 4, results
        assert all(getattr(r, "mp4", b"")[4:8] == b"ftyp" for r in done)
        assert svc.draining and svc.pool.in_flight == 0
    finally:
        svc.close()
