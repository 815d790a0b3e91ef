"""Shared helpers of the service tests (test_service_*, test_rest*, test_grpc*): the tiny clone, the
bad-input table both protocols must answer alike, and a free-port uvicorn runner."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lipsync.core import LipsyncService
from lipsync.settings import Settings

PHONES = [
    {"phone": "pau", "start": 0.0, "end": 0.22},
    {"phone": "dh", "start": 0.22, "end": 0.257},
    {"phone": "ah", "start": 0.257, "end": 0.33},
    {"phone": "pau", "start": 0.33, "end": 0.5},
]
HTK = "0 2200000 pau\n2200000 2570000 dh\n2570000 3300000 ah\n3300000 5000000 pau\n"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass(frozen=True)
class BadInput:
    """A bad request: ``body`` (JSON) for both protocols, the HTTP status and the gRPC code expected;
    ``field`` is a substring one of the problem's ``errors[].field`` must contain."""

    id: str
    body: dict[str, Any]
    status: int
    grpc_code: str
    field: str


BAD_INPUTS = [
    BadInput(
        "unknown-phones",
        {
            "phones": [
                {"phone": "xx", "start": 0, "end": 0.1},
                {"phone": "ah", "start": 0.1, "end": 0.2},
                {"phone": "qq", "start": 0.2, "end": 0.3},
            ]
        },
        422,
        "INVALID_ARGUMENT",
        "phones/2",
    ),
    BadInput(
        "overlap",
        {"phones": [{"phone": "aa", "start": 0, "end": 0.2}, {"phone": "b", "start": 0.1, "end": 0.3}]},
        422,
        "INVALID_ARGUMENT",
        "phones/1/start",
    ),
    BadInput(
        "unordered",
        {"phones": [{"phone": "aa", "start": 0.5, "end": 0.6}, {"phone": "b", "start": 0.1, "end": 0.3}]},
        422,
        "INVALID_ARGUMENT",
        "phones/1/start",
    ),
    BadInput(
        "negative",
        {"phones": [{"phone": "aa", "start": -0.1, "end": 0.2}]},
        422,
        "INVALID_ARGUMENT",
        "phones/0/start",
    ),
    BadInput(
        "zero-length",
        {"phones": [{"phone": "aa", "start": 0.1, "end": 0.1}]},
        422,
        "INVALID_ARGUMENT",
        "phones/0/end",
    ),
    BadInput(
        "bad-duration",
        {"phones": [{"phone": "aa", "duration": 0.0}]},
        422,
        "INVALID_ARGUMENT",
        "phones/0/duration",
    ),
    BadInput("no-phones", {"phones": []}, 422, "INVALID_ARGUMENT", "phones"),
    BadInput(
        "unparsable-labels",
        {"labels": {"format": "htk", "text": "0 100 aa\nzero 200 b\n"}},
        400,
        "INVALID_ARGUMENT",
        "labels",
    ),
    BadInput("unknown-speaker", {"speaker": "nobody", "phones": PHONES}, 404, "NOT_FOUND", "speaker"),
    BadInput(
        "too-long",
        {"phones": [{"phone": "aa", "duration": 100.0}, {"phone": "b", "duration": 30.0}]},
        422,
        "INVALID_ARGUMENT",
        "phones",
    ),
    BadInput(
        "too-many-phones",
        {"phones": [{"phone": "aa", "duration": 0.01}] * 5001},
        422,
        "INVALID_ARGUMENT",
        "phones",
    ),
    BadInput("frame-rate", {"phones": PHONES, "frame_rate": 1e6}, 422, "INVALID_ARGUMENT", "frame_rate"),
    BadInput(
        "unknown-phone-set", {"phones": PHONES, "phone_set": "klingon"}, 422, "INVALID_ARGUMENT", "phone_set"
    ),
]

#: render-only faults
BAD_RENDERS = [
    BadInput("size-small", {"phones": PHONES, "size": 100}, 422, "INVALID_ARGUMENT", "size"),
    BadInput("size-big", {"phones": PHONES, "size": 4000}, 422, "INVALID_ARGUMENT", "size"),
    BadInput("fps", {"phones": PHONES, "fps": 1000}, 422, "INVALID_ARGUMENT", "fps"),
    BadInput("not-wav", {"phones": PHONES, "audio": "aGVsbG8gd29ybGQ="}, 422, "INVALID_ARGUMENT", "audio"),
]


def write_wav(seconds: float, rate: int = 16000) -> bytes:
    import io
    import math
    import struct
    import wave

    buf = io.BytesIO()
    with wave.open(buf, "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(rate)
        n = int(seconds * rate)
        w.writeframes(b"".join(struct.pack("<h", int(3000 * math.sin(i / 20))) for i in range(n)))
    return buf.getvalue()


@contextmanager
def running_uvicorn(service: LipsyncService, **app_kw: Any) -> Iterator[str]:
    """A real uvicorn (h11) on a free port in a thread; yields the base URL."""
    import httpx
    import uvicorn
    from lipsync.api.http import create_app

    port = free_port()
    server = uvicorn.Server(
        uvicorn.Config(
            create_app(service), host="127.0.0.1", port=port, log_level="warning", access_log=False
        )
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        try:
            if httpx.get(url + "/healthz", timeout=1).status_code == 200:
                break
        except httpx.HTTPError:
            time.sleep(0.05)
    try:
        yield url
    finally:
        server.should_exit = True
        thread.join(10)


def service_settings(models: Path, **kw: Any) -> Settings:
    return Settings(models=models, **kw)


def build_tiny_clone(directory: Path, *, n_utterances: int = 30, seed: int = 1, face: bool = True) -> Path:
    """Train a real control model on a synthetic corpus (about a second) and save it as a clone; with
    ``face``, a shape model (the renderer's stand-in basis over the default face mesh) and an appearance
    model built from the virtual speaker at a small texture size (about two seconds more)."""
    import numpy as np
    from lipsync.clone import Clone, save_clone
    from lipsync.control import train
    from lipsync.control.synthetic import make_corpus

    corpus = make_corpus(n_utterances, seed=seed)
    control = train(corpus, progress=False)
    meta = {
        "name": directory.name,
        "frame_rate": corpus.frame_rate,
        "parameters": list(corpus.parameters),
        "units": dict(corpus.units),
        "phone_set": "arpabet",
        "report": {"utterances": n_utterances, "source": "lipsync.control.synthetic"},
    }
    shape = appearance = None
    if face:
        from lipsync.appearance import build_default_appearance
        from lipsync.shape import ShapeModel
        from standins import sample_params, standin_shape_model

        st = standin_shape_model()
        regions = {k: np.asarray(v) for k, v in st.mesh.regions.items()}
        mouth = np.asarray(getattr(st.mesh, "mouth_opening", np.zeros(0, np.int64)))
        shape = ShapeModel(
            parameters=list(control.parameters),
            mean=st.mean,
            basis=st.basis,
            triangles=st.triangles,
            uv=st.uv,
            regions=regions,
            mouth_opening=mouth,
        )
        appearance = build_default_appearance(
            shape, sample_params(20, len(control.parameters)), texture_size=128, image_size=128
        )
    return save_clone(directory, Clone(meta=meta, control=control, shape=shape, appearance=appearance))


def segments(phones: list[dict[str, Any]]) -> list[Any]:
    from lipsync.segments import Segment

    return [Segment(p["phone"], p["start"], p["end"]) for p in phones]
