"""gRPC API ``lipsync.v1`` (grpcio) over the same :class:`~lipsync.core.LipsyncService` as REST, plus
the standard health-checking service and server reflection.

:func:`abort` is the one place a :class:`lipsync.errors.LipsyncError` becomes a gRPC status: the code
named by the class (``STATUS_TABLE``), the detail sentence, and the RFC 7807 problem as JSON in the
trailing metadata ``lipsync-problem-bin`` (``retry-after`` too when overloaded).
"""

from __future__ import annotations

import functools
import hmac
import json
import logging
import threading
import time
from collections.abc import Callable, Iterator
from concurrent import futures
from typing import Any, NoReturn, TypeVar

import grpc
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection

from .. import core
from ..errors import DeadlineExceeded, FieldError, InvalidInput, LipsyncError, Overloaded, PayloadTooLarge
from .proto.lipsync.v1 import lipsync_pb2 as pb
from .proto.lipsync.v1 import lipsync_pb2_grpc as pb_grpc

log = logging.getLogger("lipsync.api.grpc")

SERVICE_NAME = pb.DESCRIPTOR.services_by_name["Lipsync"].full_name
PROBLEM_KEY = "lipsync-problem-bin"
F = TypeVar("F", bound=Callable[..., Any])


# ---------------------------------------------------------------------------------------------------
# errors -> gRPC: the one mapping


def status_code(exc: LipsyncError) -> grpc.StatusCode:
    return getattr(grpc.StatusCode, exc.grpc_code)


def abort(context: grpc.ServicerContext, exc: LipsyncError) -> NoReturn:
    metadata: list[tuple[str, str | bytes]] = [(PROBLEM_KEY, json.dumps(exc.problem()).encode())]
    if isinstance(exc, Overloaded):
        metadata.append(("retry-after", str(max(1, round(exc.retry_after)))))
    context.set_trailing_metadata(tuple(metadata))
    context.abort(status_code(exc), str(exc))
    raise AssertionError("unreachable")  # context.abort raises


def _handled(endpoint: str, streaming: bool = False) -> Callable[[F], F]:
    """Metrics, the time limit check and error mapping around one RPC method."""

    def wrap(fn: F) -> F:
        if streaming:

            @functools.wraps(fn)
            def stream(self: LipsyncServicer, request: Any, context: grpc.ServicerContext) -> Iterator[Any]:
                t0 = time.perf_counter()
                code = "OK"
                try:
                    yield from fn(self, request, context)
                except LipsyncError as exc:
                    code = exc.grpc_code
                    abort(context, exc)
                except Exception:
                    if context.code() is None:  # not an abort of ours
                        code = "INTERNAL"
                        log.exception("internal error in %s", endpoint)
                        context.abort(grpc.StatusCode.INTERNAL, "internal error; the fault is logged")
                    raise
                finally:
                    self.service.metrics.observe(endpoint, "grpc", code, time.perf_counter() - t0)

            return stream  # type: ignore[return-value]

        @functools.wraps(fn)
        def unary(self: LipsyncServicer, request: Any, context: grpc.ServicerContext) -> Any:
            t0 = time.perf_counter()
            code = "OK"
            try:
                return fn(self, request, context)
            except LipsyncError as exc:
                code = exc.grpc_code
                abort(context, exc)
            except Exception:
                if context.code() is None:
                    code = "INTERNAL"
                    log.exception("internal error in %s", endpoint)
                    context.abort(grpc.StatusCode.INTERNAL, "internal error; the fault is logged")
                raise
            finally:
                self.service.metrics.observe(endpoint, "grpc", code, time.perf_counter() - t0)

        return unary  # type: ignore[return-value]

    return wrap


# ---------------------------------------------------------------------------------------------------
# wire -> domain


def utterance_fields(u: pb.Utterance) -> dict[str, Any]:
    which = u.WhichOneof("input")
    phones: core.TimedPhones | list[core.PhoneSpec] | None = None
    labels = None
    if which == "phones" and not any(p.HasField("duration") for p in u.phones.phones):
        ps = u.phones.phones  # all timed: three lists, no object per phone (lipsync.core.TimedPhones)
        phones = core.TimedPhones([p.phone for p in ps], [p.start for p in ps], [p.end for p in ps])
    elif which == "phones":
        specs: list[core.PhoneSpec] = []
        phones = specs
        for p in u.phones.phones:
            if p.HasField("duration"):
                if p.start or p.end:
                    raise InvalidInput(
                        "a phone has both a duration and times",
                        [FieldError("phones", "give start/end or duration, not both")],
                    )
                specs.append(core.PhoneSpec(p.phone, duration=p.duration))
            else:
                specs.append(core.PhoneSpec(p.phone, start=p.start, end=p.end))
    elif which == "labels":
        labels = core.LabelText(u.labels.format, u.labels.text)
    return {
        "phones": phones,
        "labels": labels,
        "speaker": u.speaker or None,
        "system": u.system or "phmm",
        "phone_set": u.phone_set or None,
        "frame_rate": u.frame_rate or None,
    }


def _events_pb(events: list[Any]) -> list[Any]:
    if not events:  # the usual answer: no import of the avatar routes (they import FastAPI)
        return []
    from .avatars import events_pb

    return events_pb(events, pb)


def _speaker(s: core.SpeakerInfo) -> pb.Speaker:
    return pb.Speaker(
        id=s.id,
        name=s.name,
        frame_rate=s.frame_rate,
        parameters=s.parameters,
        units=s.units,
        phone_set=s.phone_set,
        systems=s.systems,
        can_render=s.can_render,
        report_json=json.dumps(s.report),
    )


class LipsyncServicer(pb_grpc.LipsyncServicer):
    def __init__(self, service: core.LipsyncService) -> None:
        self.service = service
        self.settings = service.settings

    def _check_size(self, request: Any) -> None:
        limit = self.settings.max_body_bytes
        if request.ByteSize() > limit:
            raise PayloadTooLarge(
                f"the request exceeds the limit of {limit} bytes",
                [FieldError("request", f"at most {limit} bytes")],
            )

    def _deadline(self, context: grpc.ServicerContext, limit: float) -> float:
        remaining = context.time_remaining()
        return limit if remaining is None else max(0.0, min(limit, remaining))

    def _after(self, context: grpc.ServicerContext, t0: float, limit: float) -> None:
        if time.perf_counter() - t0 > self._deadline(context, limit) + 1e-3:
            raise DeadlineExceeded(f"the request took longer than its time limit ({limit} s)")

    @_handled("ListSpeakers")
    def ListSpeakers(
        self, request: pb.ListSpeakersRequest, context: grpc.ServicerContext
    ) -> pb.ListSpeakersResponse:
        return pb.ListSpeakersResponse(
            default_speaker=self.service.default_speaker,
            speakers=[_speaker(s) for s in self.service.speakers()],
        )

    @_handled("GetSpeaker")
    def GetSpeaker(self, request: pb.GetSpeakerRequest, context: grpc.ServicerContext) -> pb.Speaker:
        return _speaker(self.service.speaker(request.id))

    @_handled("Trajectories")
    def Trajectories(self, request: pb.TrajectoryRequest, context: grpc.ServicerContext) -> pb.Trajectory:
        self._check_size(request)
        t0 = time.perf_counter()
        t = self.service.trajectories(
            core.TrajectoryRequest(
                **utterance_fields(request.utterance), target=request.target or "parameters"
            )
        )
        self._after(context, t0, self.settings.request_timeout)
        return pb.Trajectory(
            target=t.target,
            visemes=_events_pb(t.events),
            speaker=t.speaker,
            system=t.system,
            frame_rate=t.frame_rate,
            parameters=t.parameters,
            start=t.start,
            num_frames=t.frames.shape[0],
            values=t.frames.ravel().tolist(),
        )

    @_handled("StreamTrajectories", streaming=True)
    def StreamTrajectories(
        self, request: pb.TrajectoryRequest, context: grpc.ServicerContext
    ) -> Iterator[pb.TrajectoryChunk]:
        self._check_size(request)
        req = core.TrajectoryRequest(
            **utterance_fields(request.utterance), target=request.target or "parameters"
        )
        first = True
        for chunk in self.service.trajectory_chunks(req, request.chunk_frames):
            msg = pb.TrajectoryChunk(
                first_frame=chunk.first_frame,
                num_frames=chunk.frames.shape[0],
                values=chunk.frames.ravel().tolist(),
                last=chunk.last,
                visemes=_events_pb(chunk.events),
            )
            if first:
                h = chunk.header
                msg.speaker, msg.system, msg.frame_rate, msg.start, msg.target = (
                    h.speaker,
                    h.system,
                    h.frame_rate,
                    h.start,
                    h.target,
                )
                msg.parameters.extend(h.parameters)
                first = False
            yield msg

    @_handled("StreamUtterance", streaming=True)
    def StreamUtterance(
        self, request_iterator: Iterator[Any], context: grpc.ServicerContext
    ) -> Iterator[pb.TrajectoryChunk]:
        from .avatars import grpc_stream_utterance

        yield from grpc_stream_utterance(self.service, request_iterator, pb)

    @_handled("Boundaries")
    def Boundaries(self, request: pb.BoundaryRequest, context: grpc.ServicerContext) -> pb.BoundaryResponse:
        self._check_size(request)
        t0 = time.perf_counter()
        b = self.service.boundaries(core.BoundaryRequest(**utterance_fields(request.utterance)))
        self._after(context, t0, self.settings.request_timeout)
        return pb.BoundaryResponse(
            speaker=b.speaker,
            system=b.system,
            phones=[
                pb.PhoneBoundary(
                    phone=p.phone,
                    start=p.start,
                    end=p.end,
                    gesture_start=p.gesture_start,
                    gesture_end=p.gesture_end,
                    lag=p.lag,
                )
                for p in b.phones
            ],
        )

    def _render_request(self, request: pb.RenderRequest) -> core.RenderRequest:
        self._check_size(request)
        return core.RenderRequest(
            **utterance_fields(request.utterance),
            size=request.size or None,
            fps=request.fps or None,
            audio=request.audio_wav or None,
        )

    @_handled("Render")
    def Render(self, request: pb.RenderRequest, context: grpc.ServicerContext) -> pb.Video:
        req = self._render_request(request)
        result = self.service.render(req, timeout=self._deadline(context, self.settings.render_timeout))
        return pb.Video(mp4=result.mp4, frames=result.frames)

    @_handled("StreamRender", streaming=True)
    def StreamRender(
        self, request: pb.RenderRequest, context: grpc.ServicerContext
    ) -> Iterator[pb.VideoChunk]:
        req = self._render_request(request)
        for data in self.service.render_chunks(
            req,
            request.chunk_bytes or 64 * 1024,
            timeout=self._deadline(context, self.settings.render_timeout),
        ):
            yield pb.VideoChunk(data=data)


# ---------------------------------------------------------------------------------------------------
# authentication


class BearerAuth(grpc.ServerInterceptor):
    """``authorization: Bearer <key>`` on every lipsync.v1 call (health and reflection stay open)."""

    def __init__(self, keys: list[str]) -> None:
        self.keys = [k.encode() for k in keys]

    def intercept_service(self, continuation: Callable[[Any], Any], details: Any) -> Any:
        if not details.method.startswith(f"/{SERVICE_NAME}/"):
            return continuation(details)
        token = ""
        for key, value in details.invocation_metadata or ():
            if key == "authorization":
                scheme, _, token = str(value).partition(" ")
                if scheme.lower() != "bearer":
                    token = ""
        if token and any(hmac.compare_digest(token.strip().encode(), k) for k in self.keys):
            return continuation(details)
        handler = continuation(details)
        from ..errors import Unauthenticated

        exc = Unauthenticated(
            "a valid bearer token is required", [FieldError("authorization", "expected 'Bearer <api key>'")]
        )

        def deny(request: Any, context: grpc.ServicerContext) -> Any:
            abort(context, exc)

        if handler is not None and handler.request_streaming and handler.response_streaming:
            return grpc.stream_stream_rpc_method_handler(
                deny, handler.request_deserializer, handler.response_serializer
            )
        if handler is not None and handler.response_streaming:
            return grpc.unary_stream_rpc_method_handler(
                deny, handler.request_deserializer, handler.response_serializer
            )
        return grpc.unary_unary_rpc_method_handler(
            deny,
            handler.request_deserializer if handler else None,
            handler.response_serializer if handler else None,
        )


# ---------------------------------------------------------------------------------------------------
# server


class GrpcServer:
    """The gRPC server of one service: ``start()`` binds (port 0 = free port, see ``port``)."""

    def __init__(self, service: core.LipsyncService, host: str = "127.0.0.1", port: int = 0) -> None:
        s = service.settings
        self.service = service
        interceptors = [BearerAuth(s.api_keys)] if s.api_keys else []
        # grpc's own receive limit sits above ours so that an over-size request gets our error.
        self.server = grpc.server(
            futures.ThreadPoolExecutor(max_workers=s.grpc_threads, thread_name_prefix="lipsync-grpc"),
            interceptors=interceptors,
            options=[
                ("grpc.max_receive_message_length", 2 * s.max_body_bytes + 1024),
                ("grpc.max_send_message_length", 512 * 1024 * 1024),
            ],
        )
        pb_grpc.add_LipsyncServicer_to_server(LipsyncServicer(service), self.server)
        self.health = health.HealthServicer()
        health_pb2_grpc.add_HealthServicer_to_server(self.health, self.server)
        reflection.enable_server_reflection(
            (
                SERVICE_NAME,
                health_pb2.DESCRIPTOR.services_by_name["Health"].full_name,
                reflection.SERVICE_NAME,
            ),
            self.server,
        )
        self.port = self.server.add_insecure_port(f"{host}:{port}")
        self._stop = threading.Event()

    def start(self) -> GrpcServer:
        self.server.start()
        self.health.set("", health_pb2.HealthCheckResponse.SERVING)
        self.health.set(SERVICE_NAME, health_pb2.HealthCheckResponse.NOT_SERVING)
        threading.Thread(target=self._watch_ready, daemon=True, name="grpc-health").start()
        return self

    def _watch_ready(self) -> None:
        while not self._stop.is_set():
            ready = self.service.readiness()["ready"]
            self.health.set(
                SERVICE_NAME,
                health_pb2.HealthCheckResponse.SERVING
                if ready
                else health_pb2.HealthCheckResponse.NOT_SERVING,
            )
            self._stop.wait(0.5)

    def stop(self, grace: float | None = None) -> None:
        """Refuse new calls, let those in flight finish within ``grace`` seconds."""
        self._stop.set()
        self.health.enter_graceful_shutdown()
        self.server.stop(grace).wait()
