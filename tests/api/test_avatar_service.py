"""The caller's avatar over REST and gRPC, on a real render pool (one spawned worker, real GL) and
the default clone: a GLB the test builds itself (glb_support) says /m/ and /aa/ and blinks; bad
avatars get a 4xx problem+json (gRPC: INVALID_ARGUMENT / NOT_FOUND with the problem metadata)."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path

import grpc
import httpx
import numpy as np
import pytest
from glb_support import EYES, MOUTH_AT, build_glb
from lipsync.api.grpc import PROBLEM_KEY, GrpcServer
from lipsync.api.proto.lipsync.v1 import lipsync_pb2 as pb
from lipsync.api.proto.lipsync.v1 import lipsync_pb2_grpc as pb_grpc
from lipsync.avatar import load_avatar
from lipsync.core import LipsyncService
from lipsync.idle import idle_track
from lipsync.render.avatar_gl import avatar_camera
from lipsync.settings import Settings
from service_support import running_uvicorn

JD3 = Path(__file__).resolve().parents[2] / "models" / "jd3"
pytestmark = pytest.mark.skipif(not (JD3 / "manifest.json").is_file(), reason="models/jd3 is not here")

SIZE, FPS, SEED = 256, 25, 5
# /m/ and /aa/ twice, then a pause long enough for a blink (the first comes within 2.5 s)
DURATIONS = [("pau", 0.3), ("m", 0.25), ("aa", 0.35), ("m", 0.25), ("aa", 0.35), ("pau", 1.5)]


def _phones() -> list[dict]:
    out, t = [], 0.0
    for p, d in DURATIONS:
        out.append({"phone": p, "start": round(t, 3), "end": round(t + d, 3)})
        t += d
    return out


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LipsyncService]:
    avatars = tmp_path_factory.mktemp("avatars")
    (avatars / "alice.glb").write_bytes(build_glb("arkit"))
    (avatars / "broken.glb").write_bytes(b"not a model")
    svc = LipsyncService(Settings(models=JD3, workers=1, avatars=avatars, max_avatar_bytes=2_000_000))
    yield svc
    svc.close()


@pytest.fixture(scope="module")
def url(service: LipsyncService) -> Iterator[str]:
    with running_uvicorn(service) as base:
        deadline = time.monotonic() + 120
        while httpx.get(base + "/readyz", timeout=5).status_code != 200:
            assert time.monotonic() < deadline, "the renderer did not start"
            time.sleep(0.2)
        yield base


@pytest.fixture(scope="module")
def stub(service: LipsyncService) -> Iterator[pb_grpc.LipsyncStub]:
    server = GrpcServer(service, "127.0.0.1", 0).start()
    ch = grpc.insecure_channel(f"127.0.0.1:{server.port}")
    yield pb_grpc.LipsyncStub(ch)
    ch.close()
    server.stop(1)


def _frames(mp4: bytes, tmp: Path) -> np.ndarray:
    import imageio_ffmpeg

    path = tmp / "v.mp4"
    path.write_bytes(mp4)
    reader = imageio_ffmpeg.read_frames(str(path))
    w, h = next(reader)["size"]
    return np.stack([np.frombuffer(f, np.uint8).reshape(h, w, 3) for f in reader])


def _check_video(frames: np.ndarray) -> None:
    """Lips closed on /m/, open on /aa/ (mid-phone frames); the eyes shut on the idle track's blinks."""
    avatar = load_avatar(build_glb("arkit"))
    cam = avatar_camera(avatar, "head", SIZE)
    (m,), _ = cam.project((MOUTH_AT - [0, 0.006, 0])[None] * 1000)
    eyes, _ = cam.project(EYES * 1000)

    def patch(f: np.ndarray, p: np.ndarray) -> float:
        c, r = int(round(p[0])), int(round(p[1]))
        return float(f[r - 3:r + 4, c - 3:c + 4].mean())

    assert len(frames) == round(sum(d for _, d in DURATIONS) * FPS)
    t = np.arange(len(frames)) / FPS
    starts = np.cumsum([0.0] + [d for _, d in DURATIONS])
    mids = (starts[:-1] + starts[1:]) / 2
    mouth = [patch(frames[int(np.argmin(np.abs(t - mids[k])))], m) for k in (1, 2, 3, 4)]
    assert min(mouth[0], mouth[2]) > max(mouth[1], mouth[3]) + 20, mouth
    track = idle_track(len(frames) / FPS, FPS, SEED, n_frames=len(frames))
    shut = track.blink[:, 0] > 0.99
    assert shut.any()
    eye = np.array([patch(f, eyes[0]) for f in frames])
    assert eye[shut].min() > eye[track.blink[:, 0] < 0.01].mean() + 40


def test_rest_renders_an_uploaded_avatar(url: str, tmp_path: Path) -> None:
    r = httpx.post(url + "/v1/render", files={
        "request": (None, json.dumps({"phones": _phones(), "size": SIZE, "fps": FPS, "seed": SEED})),
        "avatar": ("me.glb", build_glb("arkit"), "model/gltf-binary"),
    }, timeout=300)
    assert r.status_code == 200, r.text
    _check_video(_frames(r.content, tmp_path))


def test_rest_renders_a_server_side_avatar_and_lists_them(url: str) -> None:
    listed = httpx.get(url + "/v1/avatars").json()["avatars"]
    by_id = {a["id"]: a for a in listed}
    assert by_id["alice"]["drives"] == "arkit" and "jawOpen" in by_id["alice"]["arkit"]
    assert "not a GLB" in by_id["broken"]["error"]
    r = httpx.post(url + "/v1/render", json={"phones": _phones()[:3], "size": SIZE, "avatar": "alice",
                                             "idle": False}, timeout=300)
    assert r.status_code == 200 and r.content[4:8] == b"ftyp", r.text


@pytest.mark.parametrize("part, body, status, field", [
    (b"hello", {}, 422, "avatar"),
    (build_glb("none"), {}, 422, "avatar/morph_targets"),
    (build_glb("arkit", texture=b"\x89PNG broken"), {}, 422, "avatar/images/0"),
    (None, {"avatar": "bob"}, 404, "avatar"),
    (None, {"avatar": "broken"}, 422, "avatar"),
    (build_glb("arkit"), {"avatar": "alice"}, 422, "avatar"),
    (b"glTF" + b"\0" * 2_000_000, {}, 413, "avatar"),
])
def test_rest_refuses_bad_avatars(url: str, part: bytes | None, body: dict, status: int, field: str) -> None:
    files = {"request": (None, json.dumps({"phones": _phones()[:3], "size": SIZE, **body}))}
    if part is not None:
        files["avatar"] = ("a.glb", part, "model/gltf-binary")
    r = httpx.post(url + "/v1/render", files=files, timeout=60)
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    assert field in [e["field"] for e in r.json()["errors"]]


def test_grpc_renders_an_avatar_and_refuses_a_bad_one(stub: pb_grpc.LipsyncStub, tmp_path: Path) -> None:
    utt = pb.Utterance(phones=pb.PhoneList(phones=[pb.Phone(**p) for p in _phones()]))
    video = stub.Render(pb.RenderRequest(utterance=utt, size=SIZE, fps=FPS, avatar_glb=build_glb("arkit"),
                                         seed=SEED), timeout=300)
    _check_video(_frames(video.mp4, tmp_path))
    bad = [(build_glb("none"), "", grpc.StatusCode.INVALID_ARGUMENT, "avatar/morph_targets"),
           (b"", "bob", grpc.StatusCode.NOT_FOUND, "avatar")]
    for glb, aid, code, field in bad:
        with pytest.raises(grpc.RpcError) as info:
            stub.Render(pb.RenderRequest(utterance=utt, size=SIZE, avatar_glb=glb, avatar_id=aid), timeout=60)
        assert info.value.code() == code
        problem = json.loads(dict(info.value.trailing_metadata())[PROBLEM_KEY])
        assert field in [e["field"] for e in problem["errors"]]


def test_arkit_output_blinks_like_the_video_and_carries_the_head_rotation(
        url: str, stub: pb_grpc.LipsyncStub) -> None:
    body = {"phones": _phones(), "target": "arkit", "frame_rate": float(FPS), "seed": SEED}
    t = httpx.post(url + "/v1/trajectories", json=body, timeout=60).json()
    frames, head = np.array(t["frames"]), np.array(t["head"])
    track = idle_track(len(frames) / FPS, FPS, SEED, n_frames=len(frames))
    blink = frames[:, t["parameters"].index("eyeBlinkLeft")]
    assert head.shape == (len(frames), 3) and np.abs(head).max() > 1e-3
    np.testing.assert_allclose(blink[track.blink[:, 0] > 0.99], 1.0, atol=1e-5)
    np.testing.assert_allclose(head, track.head, atol=1e-5)
    still = httpx.post(url + "/v1/trajectories", json={**body, "idle": False}, timeout=60).json()
    still_blink = np.array(still["frames"])[:, t["parameters"].index("eyeBlinkLeft")]
    assert "head" not in still and still_blink.max() < 0.5
    utt = pb.Utterance(phones=pb.PhoneList(phones=[pb.Phone(**p) for p in _phones()]), frame_rate=float(FPS))
    g = stub.Trajectories(pb.TrajectoryRequest(utterance=utt, target="arkit", seed=SEED))
    np.testing.assert_allclose(np.array(g.head).reshape(-1, 3), track.head, atol=1e-9)
    off = stub.Trajectories(pb.TrajectoryRequest(utterance=utt, target="arkit", idle=False))
    assert len(off.head) == 0
