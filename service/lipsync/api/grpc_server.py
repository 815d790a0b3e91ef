"""gRPC API ``lipsync.v1`` (grpcio) over the same :class:`~lipsync.core.LipsyncService` as REST, plus
the standard health-checking service and server reflection.

:func:`abort` is the one place a :class:`lipsync.errors.LipsyncError` becomes a gRPC status: the code
named by the class (``STATUS_TABLE``), the detail sentence, and the RFC 7807 problem as JSON in the
trailing metadata ``lipsync-problem-bin`` (``retry-after`` too when overloaded), both kept under
``PROBLEM_BYTES`` + ``DETAILS_BYTES`` so that a long list of faults cannot push the trailers past
gRPC's metadata limit (the call would then fail as ``RESOURCE_EXHAUSTED``, which clients retry).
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
from ..errors import (
    DeadlineExceeded,
    FieldError,
    InvalidInput,
    LipsyncError,
    NotFound,
    Overloaded,
    PayloadTooLarge,
)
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


#: Bytes of the problem JSON and of the status details in the trailers: 4 KiB together (about 5 KiB as
#: sent, the problem base64-encoded), well inside gRPC's default metadata limit of 8 KiB.
PROBLEM_BYTES = 3072
DETAILS_BYTES = 1024
_DETAIL_BYTES = 600  # the detail sentence, within either bound
_FIELD_BYTES = 200
_REASON_BYTES = 300
_LEFT_OUT_BYTES = 80  # room kept for the entry that counts the faults left out


def _json_len(obj: object) -> int:
    return len(json.dumps(obj))


def _wire_len(text: str) -> int:
    """Length of ``text`` as gRPC sends a status message (UTF-8, percent-encoding bytes outside
    0x20-0x7E and ``%``; gRPC over HTTP/2 spec, "Responses": Status-Message)."""
    return sum(1 if 0x20 <= b <= 0x7E and b != 0x25 else 3 for b in text.encode())


def _fit(text: str, limit: int, size: Callable[[str], int]) -> str:
    """``text``, or its longest prefix + ``...`` whose ``size`` is at most ``limit``."""
    if size(text) <= limit:
        return text
    text = text[:limit]  # every character costs at least one byte
    lo, hi = 0, len(text)
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if size(text[:mid] + "...") <= limit:
            lo = mid
        else:
            hi = mid - 1
    return text[:lo] + "..."


def _left_out(n: int) -> FieldError:
    return FieldError("errors", f"{n} more fault(s) left out")


def wire_problem(exc: LipsyncError) -> dict[str, object]:
    """``exc.problem()`` within ``PROBLEM_BYTES`` of JSON: long texts cut (ending in ``...``), as
    many ``errors`` entries as fit, then one entry (field ``errors``) counting those left out."""
    p = exc.problem()
    p["detail"] = _fit(str(p.get("detail", "")), _DETAIL_BYTES, _json_len)
    entries = [
        FieldError(
            _fit(e.field, _FIELD_BYTES, _json_len), _fit(e.reason, _REASON_BYTES, _json_len), e.line
        ).as_dict()
        for e in exc.errors
    ]
    kept: list[dict[str, object]] = []
    p["errors"] = kept
    used = _json_len(p)
    for i, e in enumerate(entries):
        n = _json_len(e) + 2  # and the ", " before it
        if used + n + (_LEFT_OUT_BYTES if i < len(entries) - 1 else 0) > PROBLEM_BYTES:
            kept.append(_left_out(len(entries) - i).as_dict())
            break
        kept.append(e)
        used += n
    if _json_len(p) > PROBLEM_BYTES:  # a subclass's own long member: keep the standard ones only
        p = {k: p[k] for k in ("type", "title", "status", "detail") if k in p}
        p["errors"] = [_left_out(len(entries)).as_dict()] if entries else []
    return p


def wire_details(exc: LipsyncError) -> str:
    """``str(exc)`` (the detail sentence, then one line per fault) within ``DETAILS_BYTES`` as sent."""
    lines = [_fit(exc.detail, _DETAIL_BYTES, _wire_len)]
    used = _wire_len(lines[0])
    for i, e in enumerate(exc.errors):
        where = f"{e.field}:{e.line}" if e.line is not None else e.field
        line = "  " + _fit(f"{_fit(where, _FIELD_BYTES, _wire_len)}: {e.reason}", 240, _wire_len)
        n = _wire_len(line) + 3  # the newline, sent as %0A
        if used + n + (_LEFT_OUT_BYTES if i < len(exc.errors) - 1 else 0) > DETAILS_BYTES:
            lines.append(f"  ... {len(exc.errors) - i} more fault(s) left out")
            break
        lines.append(line)
        used += n
    return "\n".join(lines)


def abort(context: grpc.ServicerContext, exc: LipsyncError) -> NoReturn:
    metadata: list[tuple[str, str | bytes]] = [(PROBLEM_KEY, json.dumps(wire_problem(exc)).encode())]
    if isinstance(exc, Overloaded):
        metadata.append(("retry-after", str(max(1, round(exc.retry_after)))))
    context.set_trailing_metadata(tuple(metadata))
    context.abort(status_code(exc), wire_details(exc))
    raise AssertionError("unreachable")  # context.abort raises


def _gone(context: grpc.ServicerContext) -> str | None:
    """``CANCELLED`` or ``DEADLINE_EXCEEDED`` when the client has left the call, else ``None``."""
    if context.is_active():
        return None
    remaining = context.time_remaining()
    return "DEADLINE_EXCEEDED" if remaining is not None and remaining <= 0.01 else "CANCELLED"


def _left(context: grpc.ServicerContext, endpoint: str, code: str) -> NoReturn:
    """End a call the client has left: no status reaches it, so no error log (grpcio ends an aborted
    call quietly, where an exception of ours would be logged as a fault)."""
    log.debug("%s: the client left the call (%s)", endpoint, code)
    context.abort(getattr(grpc.StatusCode, code), "the client left the call")
    raise AssertionError("unreachable")


class Undecodable:
    """What :class:`DecodeFaults` hands a method for bytes that are not its request message."""

    def __init__(self, message: str, reason: str) -> None:
        self.message = message
        self.reason = reason

    def error(self) -> LipsyncError:
        return LipsyncError(
            f"the request is not a valid {self.message} message",
            [FieldError("request", self.reason)],
        )


def _decoded(request: Any) -> Any:
    if isinstance(request, Undecodable):
        raise request.error()
    return request


def _handled(endpoint: str, streaming: bool = False) -> Callable[[F], F]:
    """Metrics, error mapping and calls the client left (counted as ``CANCELLED`` or
    ``DEADLINE_EXCEEDED``, logged at debug level) around one RPC method."""

    def wrap(fn: F) -> F:
        if streaming:

            @functools.wraps(fn)
            def stream(self: LipsyncServicer, request: Any, context: grpc.ServicerContext) -> Iterator[Any]:
                t0 = time.perf_counter()
                code = "OK"
                try:
                    yield from fn(self, _decoded(request), context)
                except LipsyncError as exc:
                    gone = _gone(context)
                    code = gone or exc.grpc_code
                    if gone:
                        _left(context, endpoint, gone)
                    abort(context, exc)
                except GeneratorExit:  # grpcio dropped the response stream: the call is over
                    code = _gone(context) or "CANCELLED"
                    # the same debug line as _left's, whichever way grpcio ended the call
                    log.debug("%s: the client left the call (%s)", endpoint, code)
                    raise
                except Exception:
                    gone = _gone(context)
                    if gone:  # e.g. the request iterator raising on the client's cancellation
                        code = gone
                        _left(context, endpoint, gone)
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
                return fn(self, _decoded(request), context)
            except LipsyncError as exc:
                gone = _gone(context)
                code = gone or exc.grpc_code
                if gone:
                    _left(context, endpoint, gone)
                abort(context, exc)
            except Exception:
                gone = _gone(context)
                if gone:
                    code = gone
                    _left(context, endpoint, gone)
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
        both = [
            FieldError(f"phones/{i}/duration", "give start and end, or duration, not both")
            for i, p in enumerate(u.phones.phones)
            if p.HasField("duration") and (p.start or p.end)  # proto3: 0 is "unset"
        ]
        if both:
            raise InvalidInput(f"{len(both)} phone(s) with both a duration and times", both)
        for p in u.phones.phones:
            if p.HasField("duration"):
                specs.append(core.PhoneSpec(p.phone, duration=p.duration))
            else:
                specs.append(core.PhoneSpec(p.phone, start=p.start, end=p.end))
    elif which == "labels":
        labels = core.LabelText(u.labels.format, u.labels.text)
    return {
        "phones": phones,
        "labels": labels,
        "speaker": u.speaker or None,
        "system": u.system or None,
        "phone_set": u.phone_set or None,
        # unset: the clone's rate; a value (0 included) is checked by the core, as over REST
        "frame_rate": u.frame_rate if u.HasField("frame_rate") else None,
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


#: Handler threads kept free of live streams, for unary calls and health checks (an idle
#: ``StreamUtterance`` holds its thread while it waits for the client's next message).
FREE_THREADS = 4


def live_stream_limit(grpc_threads: int) -> int:
    """Live ``StreamUtterance`` calls a server takes at once: ``grpc_threads - FREE_THREADS``, at least 1."""
    return max(1, grpc_threads - FREE_THREADS)


class LipsyncServicer(pb_grpc.LipsyncServicer):
    def __init__(self, service: core.LipsyncService) -> None:
        self.service = service
        self.settings = service.settings
        self.live_limit = live_stream_limit(self.settings.grpc_threads)
        self._live = threading.BoundedSemaphore(self.live_limit)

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
        """The server's own time limit, checked once the work is done (the client's deadline is
        grpcio's to enforce: comparing with the time it has left *now* would count the work twice)."""
        if time.perf_counter() - t0 > limit + 1e-3:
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
        if not request.id:  # as REST's /v1/speakers/{id}: no id names no speaker (not the default one)
            raise NotFound("a speaker id is required", [FieldError("id", "required")])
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
        t0 = time.perf_counter()
        for chunk in self.service.trajectory_chunks(req, request.chunk_frames):
            if first:  # the whole synthesis ran before the first chunk: the unary call's time limit
                self._after(context, t0, self.settings.request_timeout)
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

        if not self._live.acquire(blocking=False):
            raise Overloaded(
                f"this server already has its {self.live_limit} live streams open",
                self.settings.retry_after,
                [
                    FieldError(
                        "StreamUtterance",
                        f"at most {self.live_limit} live streams at once "
                        f"(LIPSYNC_GRPC_THREADS - {FREE_THREADS})",
                    )
                ],
            )
        try:
            yield from grpc_stream_utterance(self.service, map(_decoded, request_iterator), pb)
        finally:
            self._live.release()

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
# undecodable requests


class DecodeFaults(grpc.ServerInterceptor):
    """Bytes that are not the method's request message reach the method as an :class:`Undecodable`,
    which :func:`_handled` answers as a ``LipsyncError`` (``INVALID_ARGUMENT`` with the problem),
    where grpcio itself would answer ``INTERNAL`` "Exception deserializing request!"."""

    def intercept_service(self, continuation: Callable[[Any], Any], details: Any) -> Any:
        handler = continuation(details)
        if handler is None or handler.request_deserializer is None:
            return handler
        if not details.method.startswith(f"/{SERVICE_NAME}/"):
            return handler
        return handler._replace(request_deserializer=_lenient(handler.request_deserializer))


def _lenient(deserialize: Callable[[bytes], Any]) -> Callable[[bytes], Any]:
    cls = getattr(deserialize, "__self__", None)  # pb.X.FromString
    name = getattr(getattr(cls, "DESCRIPTOR", None), "full_name", "request")

    def read(data: bytes) -> Any:
        try:
            return deserialize(data)
        except Exception as exc:  # whatever the parser raises, the fault is in the caller's bytes
            return Undecodable(name, str(exc) or type(exc).__name__)

    return read


# ---------------------------------------------------------------------------------------------------
# server


class GrpcServer:
    """The gRPC server of one service: ``start()`` binds (port 0 = free port, see ``port``)."""

    def __init__(self, service: core.LipsyncService, host: str = "127.0.0.1", port: int = 0) -> None:
        s = service.settings
        self.service = service
        interceptors: list[grpc.ServerInterceptor] = [DecodeFaults()]
        if s.api_keys:
            interceptors.append(BearerAuth(s.api_keys))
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
