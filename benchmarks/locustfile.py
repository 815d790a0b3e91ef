"""Load test of a running lipsync server, REST and gRPC (locust, headless).

Start a server, then (docs/clients.md has the measured figures and the exact commands):

    lipsync serve --port 8000 --grpc-port 50051 --workers 1 &
    locust -f benchmarks/locustfile.py --headless --host http://127.0.0.1:8000 \
        --grpc-target 127.0.0.1:50051 -u 16 -r 4 -t 60s --only-summary --csv /tmp/lipsync-load

Users: ``RestUser`` (``/v1/trajectories`` JSON and CSV, ``/v1/boundaries``, ``/v1/speakers``, and
``/v1/render`` with a WAV at ``--render-weight``) and ``GrpcUser`` (the same unary RPCs). Pick one
class with its name at the end of the command line (``... RestUser``). A 503 / RESOURCE_EXHAUSTED
(render queue full) is reported under its own name ``... [overloaded]``, as a success: it is the
server's designed answer to excess load, and the clients retry it after ``Retry-After``; real faults
are failures. Every request goes to the host given (loopback in the documented command) and the run
stops by itself after ``-t``.
"""

from __future__ import annotations

import base64
import io
import json
import random
import time
import wave
from typing import Any

from locust import FastHttpUser, User, events, task

# One utterance ("the lack of employment", about 1.5 s) in internal phones, with timings as a TTS
# front end gives them; fixed so that the load test needs no TTS.
_UTTERANCE = [
    ("pau", 0.20),
    ("dh", 0.04),
    ("ah", 0.06),
    ("l", 0.07),
    ("ae", 0.12),
    ("k", 0.08),
    ("ah", 0.05),
    ("v", 0.05),
    ("eh", 0.07),
    ("m", 0.07),
    ("p", 0.08),
    ("l", 0.06),
    ("oy", 0.16),
    ("m", 0.07),
    ("ah", 0.05),
    ("n", 0.06),
    ("t", 0.07),
    ("pau", 0.20),
]


def _phones() -> list[dict[str, Any]]:
    out, t = [], 0.0
    for phone, dur in _UTTERANCE:
        out.append({"phone": phone, "start": round(t, 4), "end": round(t + dur, 4)})
        t += dur
    return out


PHONES = _phones()
DURATION = PHONES[-1]["end"]


def _silent_wav(seconds: float, rate: int = 16000) -> bytes:
    buf = io.BytesIO()
    with wave.open(buf, "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes(b"\x00\x00" * int(seconds * rate))
    return buf.getvalue()


WAV = _silent_wav(DURATION)
BODY = {"system": "phmm", "phone_set": "internal", "phones": PHONES}
RENDER_BODY = {**BODY, "size": 256, "fps": 25, "audio": base64.b64encode(WAV).decode()}


@events.init_command_line_parser.add_listener
def _options(parser: Any) -> None:
    parser.add_argument("--grpc-target", default="127.0.0.1:50051", help="gRPC host:port for GrpcUser")
    parser.add_argument(
        "--think-time",
        type=float,
        default=0.2,
        help="each user waits uniform(0, this) seconds between requests (0: closed loop)",
    )
    parser.add_argument(
        "--render-weight",
        type=int,
        default=1,
        help="relative weight of render tasks (0: no renders; the others weigh 10, 4, 2, 1)",
    )


def _think(user: User) -> float:
    limit = float(getattr(user.environment.parsed_options, "think_time", 0.2) or 0.0)
    return random.uniform(0.0, limit) if limit > 0 else 0.0


def _render_weight(user: User) -> int:
    return int(getattr(user.environment.parsed_options, "render_weight", 1) or 0)


class RestUser(FastHttpUser):
    wait_time = _think

    def _post(self, path: str, name: str, **kw: Any) -> None:
        with self.client.post(path, name=name, catch_response=True, **kw) as r:
            if r.status_code == 503:
                r.success()
                # Re-report under its own name so that the share of overload answers is visible.
                r.request_meta["name"] = f"{name} [overloaded]"
            elif r.status_code != 200:
                r.failure(f"{r.status_code}: {(r.text or '')[:200]}")

    @task(10)
    def trajectories(self) -> None:
        self._post("/v1/trajectories", "POST /v1/trajectories", json=BODY)

    @task(4)
    def trajectories_csv(self) -> None:
        self._post(
            "/v1/trajectories", "POST /v1/trajectories (csv)", json=BODY, headers={"Accept": "text/csv"}
        )

    @task(4)
    def boundaries(self) -> None:
        self._post("/v1/boundaries", "POST /v1/boundaries", json=BODY)

    @task(2)
    def speakers(self) -> None:
        self.client.get("/v1/speakers", name="GET /v1/speakers")

    @task(1)
    def render(self) -> None:
        for _ in range(_render_weight(self)):
            self._post("/v1/render", "POST /v1/render", json=RENDER_BODY, headers={"Accept": "video/mp4"})


class GrpcUser(User):
    """Unary lipsync.v1 RPCs over one channel per user; timings reported to locust by hand."""

    wait_time = _think

    def __init__(self, environment: Any) -> None:
        super().__init__(environment)
        import grpc
        import grpc.experimental.gevent as grpc_gevent

        # locust runs users as gevent greenlets: grpc must cooperate with gevent's loop.
        grpc_gevent.init_gevent()
        from lipsync.api.proto.lipsync.v1 import lipsync_pb2 as pb
        from lipsync.api.proto.lipsync.v1 import lipsync_pb2_grpc as pb_grpc

        self.pb = pb
        self.grpc = grpc
        target = environment.parsed_options.grpc_target if environment.parsed_options else "127.0.0.1:50051"
        self.channel = grpc.insecure_channel(target, options=[("grpc.max_receive_message_length", 1 << 28)])
        self.stub = pb_grpc.LipsyncStub(self.channel)
        u = pb.Utterance(
            system="phmm",
            phone_set="internal",
            phones=pb.PhoneList(
                phones=[pb.Phone(phone=p["phone"], start=p["start"], end=p["end"]) for p in PHONES]
            ),
        )
        self.traj_req = pb.TrajectoryRequest(utterance=u)
        self.bound_req = pb.BoundaryRequest(utterance=u)
        self.render_req = pb.RenderRequest(utterance=u, size=256, fps=25, audio_wav=WAV)

    def on_stop(self) -> None:
        self.channel.close()

    def _call(self, name: str, fn: Any, request: Any, timeout: float = 60.0) -> None:
        t0 = time.perf_counter()
        exc: Exception | None = None
        size = 0
        try:
            size = fn(request, timeout=timeout).ByteSize()
        except self.grpc.RpcError as e:
            if e.code() == self.grpc.StatusCode.RESOURCE_EXHAUSTED:
                name = f"{name} [overloaded]"
            else:
                exc = e
        self.environment.events.request.fire(
            request_type="grpc",
            name=name,
            response_time=(time.perf_counter() - t0) * 1000,
            response_length=size,
            exception=exc,
            context={},
        )

    @task(10)
    def trajectories(self) -> None:
        self._call("Trajectories", self.stub.Trajectories, self.traj_req)

    @task(4)
    def boundaries(self) -> None:
        self._call("Boundaries", self.stub.Boundaries, self.bound_req)

    @task(2)
    def speakers(self) -> None:
        self._call("ListSpeakers", self.stub.ListSpeakers, self.pb.ListSpeakersRequest())

    @task(1)
    def render(self) -> None:
        for _ in range(_render_weight(self)):
            self._call("Render", self.stub.Render, self.render_req, timeout=300.0)


if __name__ == "__main__":
    print(json.dumps({"phones": len(PHONES), "duration_s": DURATION, "wav_bytes": len(WAV)}))
