"""``render(..., avatar=...)``, ``avatars()`` and ``lipsync-client --avatar`` on the four clients
(REST / gRPC, sync / async) against a real server: models/jd3 with one spawned render worker (real
GL), uvicorn on a free port and gRPC on port 0 over the same service, a directory of server-side
avatars holding a GLB that the test builds itself (tests/glb_support.py) and a broken one.

An avatar render is checked to be the avatar's, not the speaker's face: its frames are far from
those of the same utterance rendered without an avatar, and the server-side copy of the same GLB
gives the same frames as the upload. Renders are kept small (256 px, 25 fps, 0.6 s)."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from glb_support import build_glb
from lipsync.core import LipsyncService
from lipsync.render import probe
from lipsync.settings import Settings
from lipsync_client import InputError, ProblemError
from lipsync_client.cli import main
from service_support import running_uvicorn
from test_client import KINDS, new_client

JD3 = Path(__file__).resolve().parents[2] / "models" / "jd3"
pytestmark = pytest.mark.skipif(not (JD3 / "manifest.json").is_file(), reason="models/jd3 is not here")

SIZE, FPS = 256, 25
PHONES = [("pau", 0.0, 0.1), ("m", 0.1, 0.25), ("aa", 0.25, 0.45), ("pau", 0.45, 0.6)]
N_FRAMES = round(0.6 * FPS)
GLB = build_glb("arkit")


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, str]]:
    from lipsync.api.grpc import GrpcServer

    avatars = tmp_path_factory.mktemp("avatars")
    (avatars / "alice.glb").write_bytes(GLB)
    (avatars / "broken.glb").write_bytes(b"not a model")
    service = LipsyncService(Settings(models=JD3, workers=1, avatars=avatars, max_avatar_bytes=2_000_000))
    grpc_server = GrpcServer(service, "127.0.0.1", 0).start()
    try:
        with running_uvicorn(service) as url:
            deadline = time.monotonic() + 120
            while httpx.get(url + "/readyz", timeout=5).status_code != 200:
                assert time.monotonic() < deadline, "the renderer did not start"
                time.sleep(0.2)
            yield url, f"127.0.0.1:{grpc_server.port}"
    finally:
        grpc_server.stop(0)
        service.close()


@pytest.fixture(params=KINDS)
def client(request: pytest.FixtureRequest, served: tuple[str, str]) -> Iterator[Any]:
    c = new_client(request.param, *served)
    yield c
    c.close()


def _frames(mp4: bytes, tmp: Path, name: str = "v.mp4") -> np.ndarray:
    """The decoded frames (N, H, W, 3) of an MP4, after checking its streams with ``probe``.
    ffmpeg is run by ``subprocess.run`` rather than ``imageio_ffmpeg.read_frames``, whose
    ``preexec_fn`` makes Python fork() (not vfork): gRPC's fork handlers then hang the child while
    the async gRPC clients' threads are running."""
    import imageio_ffmpeg

    path = tmp / name
    path.write_bytes(mp4)
    info = probe(path)
    assert (info.codec, info.width, info.height, info.frames) == ("h264", SIZE, SIZE, N_FRAMES), info
    raw = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-v", "error", "-i", str(path), "-f", "rawvideo",
                          "-pix_fmt", "rgb24", "-"], capture_output=True, check=True).stdout
    return np.frombuffer(raw, np.uint8).reshape(-1, SIZE, SIZE, 3).astype(np.float64)


def _render(c: Any, **kw: Any) -> bytes:
    return bytes(c.render(PHONES, size=SIZE, fps=FPS, **kw).data)


@pytest.fixture(scope="module")
def plain(served: tuple[str, str], tmp_path_factory: pytest.TempPathFactory) -> np.ndarray:
    """The utterance rendered with the speaker's own face (no avatar)."""
    c = new_client("rest", *served)
    try:
        return _frames(_render(c), tmp_path_factory.mktemp("plain"))
    finally:
        c.close()


@pytest.fixture(scope="module")
def uploaded(served: tuple[str, str], tmp_path_factory: pytest.TempPathFactory) -> np.ndarray:
    """The utterance rendered with the GLB uploaded (REST, from bytes)."""
    c = new_client("rest", *served)
    try:
        return _frames(_render(c, avatar=GLB), tmp_path_factory.mktemp("uploaded"))
    finally:
        c.close()


def _is_the_avatar(frames: np.ndarray, plain: np.ndarray, uploaded: np.ndarray) -> None:
    # The avatar fills a different part of the picture than the clone's face: mean |difference| of
    # tens of grey levels. Two renders of one GLB differ by the encoder's rounding only.
    assert np.abs(frames - plain).mean() > 10.0
    assert np.abs(frames - uploaded).mean() < 1.0


def test_plain_and_avatar_renders_differ(plain: np.ndarray, uploaded: np.ndarray) -> None:
    assert np.abs(uploaded - plain).mean() > 10.0


@pytest.mark.parametrize("form", ["path", "str path", "bytes"])
def test_render_sends_the_callers_glb(form: str, client: Any, plain: np.ndarray, uploaded: np.ndarray,
                                      tmp_path: Path) -> None:
    glb = tmp_path / "me.glb"
    glb.write_bytes(GLB)
    avatar = {"path": glb, "str path": str(glb), "bytes": GLB}[form]
    _is_the_avatar(_frames(_render(client, avatar=avatar), tmp_path), plain, uploaded)


def test_render_with_a_listed_avatar_id(client: Any, plain: np.ndarray, uploaded: np.ndarray,
                                        tmp_path: Path) -> None:
    listed = {a.id: a for a in client.avatars()}
    assert listed["alice"].usable and listed["alice"].drives == "arkit" and "jawOpen" in listed["alice"].arkit
    assert not listed["broken"].usable and "not a GLB" in str(listed["broken"].error)
    _is_the_avatar(_frames(_render(client, avatar="alice"), tmp_path), plain, uploaded)


@pytest.mark.parametrize("avatar, status, field", [
    (build_glb("none"), 422, "avatar/morph_targets"),
    ("bob", 404, "avatar"),
    ("broken", 422, "avatar"),
])
def test_a_bad_avatar_is_the_servers_problem(client: Any, avatar: Any, status: int, field: str) -> None:
    with pytest.raises(ProblemError) as info:
        _render(client, avatar=avatar)
    assert info.value.status == status and info.value.attempts == 1
    assert field in [e.field for e in info.value.errors], info.value


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("avatar, reason", [
    (b"hello, not a GLB", "not a GLB"),
    (b"glTF\x01\x00\x00\x00" + b"\0" * 16, "version 1"),
    ("missing/me.glb", "No such file"),
    (Path("me.glb"), "No such file"),
])
def test_bad_local_input_is_refused_before_sending(kind: str, avatar: Any, reason: str, tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    # Nothing listens there: a request that was sent would end as a TransportError instead.
    c = new_client(kind, "http://127.0.0.1:9", "127.0.0.1:9", timeout=2)
    try:
        with pytest.raises(InputError) as info:
            _render(c, avatar=avatar)
    finally:
        c.close()
    assert [e.field for e in info.value.errors] == ["avatar"]
    assert reason in info.value.errors[0].reason and reason in str(info.value)


@pytest.mark.parametrize("protocol", ["--url", "--grpc"])
def test_cli_render_with_an_avatar(protocol: str, served: tuple[str, str], uploaded: np.ndarray,
                                   tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    url, target = served
    where = [protocol, url if protocol == "--url" else target]
    phones = " ".join(f"{p}:{e - s:g}" for p, s, e in PHONES)
    common = ["render", "--phones", phones, "--size", str(SIZE), "--fps", str(FPS)]
    glb = tmp_path / "me.glb"
    glb.write_bytes(GLB)
    for i, avatar in enumerate((str(glb), "alice")):
        out = tmp_path / f"out{i}.mp4"
        assert main([*where, *common, "--avatar", avatar, "-o", str(out)]) == 0, capsys.readouterr().err
        assert np.abs(_frames(out.read_bytes(), tmp_path, f"check{i}.mp4") - uploaded).mean() < 1.0
    assert main([*where, "avatars"]) == 0
    assert '"id": "alice"' in capsys.readouterr().out
    assert main([*where, *common, "--avatar", "bob", "-o", str(tmp_path / "bob.mp4")]) == 1
    err = capsys.readouterr().err
    assert "the service refused" in err and "avatar" in err and not (tmp_path / "bob.mp4").exists()


def test_cli_refuses_a_bad_avatar_file_before_any_call(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.glb"
    bad.write_bytes(b"PK\x03\x04 a zip")
    out = tmp_path / "o.mp4"
    base = ["--url", "http://127.0.0.1:9", "render", "--phones", "m:0.2"]
    assert main([*base, "--avatar", str(bad), "-o", str(out)]) == 2
    assert "--avatar: " in capsys.readouterr().err
    assert main([*base, "--avatar", str(tmp_path / "none.glb"), "-o", str(out)]) == 2
    assert "No such file" in capsys.readouterr().err
    say = ["--url", "http://127.0.0.1:9", "say", "Hi.", "--avatar", "alice", "-o", str(tmp_path / "t.csv")]
    assert main(say) == 2
    assert "--avatar applies to videos" in capsys.readouterr().err
