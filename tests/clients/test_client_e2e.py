"""The README's promise, end to end: ``lipsync serve`` on the default clone (a subprocess on free
ports), then ``lipsync-client say "..." -o out.mp4`` over REST and over gRPC gives an MP4 with a video
stream and the TTS audio in it. Where ``models/jd3`` is not built, the same runs on the tiny renderable
clone of ``tests/service_support.py`` (fixture ``service_models``). Skipped without a TTS front end."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CLONE = ROOT / "models" / "jd3"
SENTENCE = "Hello, I am your talking head."


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _tts_available() -> bool:
    from lipsync import tts

    return any(tts.available().values())


pytestmark = pytest.mark.skipif(not _tts_available(), reason="neither festival nor espeak-ng is installed")


def _bin(name: str) -> list[str]:
    exe = Path(sys.executable).with_name(name)
    return [str(exe)] if exe.exists() else [name]


@pytest.fixture(scope="module")
def models(request: pytest.FixtureRequest) -> Path:
    if (CLONE / "manifest.json").is_file():
        return CLONE
    path: Path = request.getfixturevalue("service_models")
    return path


@pytest.fixture(scope="module")
def server(models: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, str]]:
    import httpx

    port, grpc_port = _free_port(), _free_port()
    log = tmp_path_factory.mktemp("serve") / "serve.log"
    env = {**os.environ, "PYOPENGL_PLATFORM": os.environ.get("PYOPENGL_PLATFORM", "osmesa")}
    with log.open("w") as out:
        proc = subprocess.Popen(
            [
                *_bin("lipsync"),
                "serve",
                "--models",
                str(models),
                "--port",
                str(port),
                "--grpc-port",
                str(grpc_port),
                "--workers",
                "1",
                "--log-level",
                "warning",
            ],
            stdout=out,
            stderr=subprocess.STDOUT,
            env=env,
        )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 240
        state: dict[str, object] = {}
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                state = httpx.get(f"{url}/readyz?require=clones,renderer", timeout=2).json()
                if state.get("ready") or state.get("renderer") == "failed":
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.5)
        assert proc.poll() is None, f"lipsync serve exited:\n{log.read_text()[-3000:]}"
        assert state.get("ready"), f"not ready: {state}\n{log.read_text()[-3000:]}"
        yield url, f"127.0.0.1:{grpc_port}"
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


def _streams(mp4: Path) -> tuple[str, float]:
    """ffmpeg's description of the file's streams, and its duration (s)."""
    import imageio_ffmpeg

    probe = subprocess.run(
        [imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(mp4)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    m = re.search(r"Duration: (\d+):(\d+):(\d+\.\d+)", probe.stderr)
    assert m, probe.stderr
    return probe.stderr, int(m[1]) * 3600 + int(m[2]) * 60 + float(m[3])


@pytest.mark.parametrize("protocol", ["rest", "grpc"])
def test_say_gives_an_mp4_with_the_tts_audio(protocol: str, server: tuple[str, str], tmp_path: Path) -> None:
    import wave

    url, target = server
    out, wav = tmp_path / f"hello-{protocol}.mp4", tmp_path / "hello.wav"
    where = ["--url", url] if protocol == "rest" else ["--grpc", target]
    done = subprocess.run(
        [
            *_bin("lipsync-client"),
            *where,
            "say",
            SENTENCE,
            "-o",
            str(out),
            "--wav",
            str(wav),
            "--size",
            "256",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr
    info, duration = _streams(out)
    assert re.search(r"Stream #0:\d.*Video: h264", info), info
    assert re.search(r"Stream #0:\d.*Audio:", info), "the MP4 has no audio stream:\n" + info
    with wave.open(str(wav)) as w:
        speech = w.getnframes() / w.getframerate()
    assert abs(duration - speech) < 0.25, (duration, speech)
