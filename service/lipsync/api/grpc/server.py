"""The gRPC server of one service: the ``lipsync.v1`` servicer, the standard health-checking
service and server reflection, bearer-token authentication and lenient decoding (interceptors)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from concurrent import futures
from typing import Any

import grpc
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection

from ...core import LipsyncService
from ...errors import FieldError, Unauthenticated
from ..proto.lipsync.v1 import lipsync_pb2_grpc as pb_grpc
from ..wire import bearer_ok
from .servicer import LipsyncServicer
from .status import SERVICE_NAME, Undecodable, abort


class BearerAuth(grpc.ServerInterceptor):
    """``authorization: Bearer <key>`` on every lipsync.v1 call (health and reflection stay open)."""

    def __init__(self, keys: list[str]) -> None:
        self.keys = [k.encode() for k in keys]

    def intercept_service(self, continuation: Callable[[Any], Any], details: Any) -> Any:
        if not details.method.startswith(f"/{SERVICE_NAME}/"):
            return continuation(details)
        authorization = ""  # the last one sent, as the HTTP side reads its header
        for key, value in details.invocation_metadata or ():
            if key == "authorization":
                authorization = str(value)
        if bearer_ok(authorization, self.keys):
            return continuation(details)
        handler = continuation(details)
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
    which :func:`lipsync.api.grpc.status.handled` answers as a ``LipsyncError`` (``INVALID_ARGUMENT``
    with the problem), where grpcio itself would answer ``INTERNAL`` "Exception deserializing
    request!"."""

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
# metrics of the standard services


def _code(context: Any, default: str = "OK") -> str:
    code = context.code() if hasattr(context, "code") else None
    return code.name if isinstance(code, grpc.StatusCode) else default


class CountStandardCalls(grpc.ServerInterceptor):
    """Counts the calls of the standard services (health checking, reflection) in the service's
    metrics as lipsync.v1's methods count theirs (:func:`lipsync.api.grpc.status.handled`):
    endpoint = the full method name, protocol ``grpc``, status = the call's code."""

    def __init__(self, metrics: Any) -> None:
        self.metrics = metrics

    def intercept_service(self, continuation: Callable[[Any], Any], details: Any) -> Any:
        handler = continuation(details)
        if handler is None or details.method.startswith(f"/{SERVICE_NAME}/"):
            return handler
        endpoint, observe = details.method, self.metrics.observe
        if handler.unary_unary is not None:
            inner = handler.unary_unary

            def unary(request: Any, context: Any) -> Any:
                t0, code = time.perf_counter(), "UNKNOWN"
                try:
                    result = inner(request, context)
                    code = _code(context)
                    return result
                finally:
                    observe(endpoint, "grpc", code, time.perf_counter() - t0)

            return handler._replace(unary_unary=unary)
        if handler.unary_stream is not None:
            inner_us = handler.unary_stream

            def unary_stream(request: Any, context: Any, send_response_callback: Any = None) -> Any:
                t0 = time.perf_counter()
                if send_response_callback is None:
                    return _counted(inner_us(request, context), context, endpoint, observe, t0)

                def send(response: Any) -> None:  # grpcio's non-blocking stream ends on None
                    if response is None:
                        observe(endpoint, "grpc", _code(context), time.perf_counter() - t0)
                    send_response_callback(response)

                return inner_us(request, context, send_response_callback=send)

            # grpcio passes a callback (no thread held per open Watch) only to a behaviour that says so
            for attr in ("experimental_non_blocking", "experimental_thread_pool"):
                if hasattr(inner_us, attr):
                    setattr(unary_stream, attr, getattr(inner_us, attr))
            return handler._replace(unary_stream=unary_stream)
        if handler.stream_stream is not None:
            inner_ss = handler.stream_stream

            def stream_stream(requests: Any, context: Any) -> Any:
                return _counted(inner_ss(requests, context), context, endpoint, observe, time.perf_counter())

            return handler._replace(stream_stream=stream_stream)
        return handler


def _counted(responses: Any, context: Any, endpoint: str, observe: Callable[..., None], t0: float) -> Any:
    code = "CANCELLED"
    try:
        yield from responses or ()
        code = _code(context)
    except Exception:
        code = _code(context, "UNKNOWN")
        raise
    finally:
        observe(endpoint, "grpc", code, time.perf_counter() - t0)


# ---------------------------------------------------------------------------------------------------
# reflection


#: the released reflection protocol; grpcio-reflection serves only v1alpha, whose messages are the
#: same on the wire (same fields and numbers), so v1 is v1alpha's servicer under v1's name
REFLECTION_V1 = "grpc.reflection.v1.ServerReflection"


def _add_reflection(server: grpc.Server, services: tuple[str, ...]) -> None:
    """Server reflection as ``grpc.reflection.v1alpha.ServerReflection`` (grpcio-reflection) and as
    ``grpc.reflection.v1.ServerReflection`` (what grpcurl and newer clients ask first)."""
    from grpc_reflection.v1alpha import reflection_pb2

    names = (*services, reflection.SERVICE_NAME, REFLECTION_V1)
    reflection.enable_server_reflection(names, server)
    servicer = reflection.ReflectionServicer(names)
    handler = grpc.stream_stream_rpc_method_handler(
        servicer.ServerReflectionInfo,
        request_deserializer=reflection_pb2.ServerReflectionRequest.FromString,
        response_serializer=reflection_pb2.ServerReflectionResponse.SerializeToString,
    )
    server.add_generic_rpc_handlers(
        (grpc.method_handlers_generic_handler(REFLECTION_V1, {"ServerReflectionInfo": handler}),)
    )


# ---------------------------------------------------------------------------------------------------
# health


class Health(health.HealthServicer):
    """grpcio's health servicer, plus :meth:`end_watches`: a ``Watch`` stream otherwise stays open
    until the client leaves, so one open watch made every shutdown wait for the whole grace."""

    def end_watches(self) -> int:
        """End every open ``Watch`` stream with status OK (after its last status was sent);
        returns how many."""
        with self._lock:
            callbacks = [cb for cbs in self._send_response_callbacks.values() for cb in cbs]
        for cb in callbacks:
            cb(None)  # grpcio's non-blocking stream (or the blocking watcher) ends on None
        return len(callbacks)


# ---------------------------------------------------------------------------------------------------
# server


def edge_options(s: Any) -> list[tuple[str, int]]:
    """The connection limits of the gRPC server (docs/service.md, "Limits against hostile clients"):
    keepalive pings (a peer gone silent is dropped), idle connections closed, every connection
    retired (GOAWAY, then a grace for its calls) after ``grpc_max_connection_age``."""

    def ms(seconds: float) -> int:
        return int(seconds * 1000)

    return [
        ("grpc.keepalive_time_ms", ms(s.grpc_keepalive_time)),
        ("grpc.keepalive_timeout_ms", ms(s.grpc_keepalive_timeout)),
        ("grpc.max_connection_idle_ms", ms(s.grpc_max_connection_idle)),
        ("grpc.max_connection_age_ms", ms(s.grpc_max_connection_age)),
        ("grpc.max_connection_age_grace_ms", ms(s.drain_timeout)),
        # a client may ping at most once a minute without calls in flight (grpcio's default policy)
        ("grpc.http2.min_ping_interval_without_data_ms", 60_000),
        ("grpc.max_concurrent_streams", 2 * s.grpc_threads),
    ]



class GrpcServer:
    """The gRPC server of one service: ``start()`` binds (port 0 = free port, see ``port``)."""

    def __init__(self, service: LipsyncService, host: str = "127.0.0.1", port: int = 0) -> None:
        s = service.settings
        self.service = service
        interceptors: list[grpc.ServerInterceptor] = [DecodeFaults(), CountStandardCalls(service.metrics)]
        if s.api_keys:
            interceptors.append(BearerAuth(s.api_keys))
        # grpc's own receive limit sits above ours so that an over-size request gets our error.
        self.server = grpc.server(
            futures.ThreadPoolExecutor(max_workers=s.grpc_threads, thread_name_prefix="lipsync-grpc"),
            interceptors=interceptors,
            options=[
                ("grpc.max_receive_message_length", 2 * s.max_body_bytes + 1024),
                ("grpc.max_send_message_length", 512 * 1024 * 1024),
                *edge_options(s),
            ],
        )
        pb_grpc.add_LipsyncServicer_to_server(LipsyncServicer(service), self.server)
        self.health = Health()
        health_pb2_grpc.add_HealthServicer_to_server(self.health, self.server)
        health_name = health_pb2.DESCRIPTOR.services_by_name["Health"].full_name
        _add_reflection(self.server, (SERVICE_NAME, health_name))
        self.port = self.server.add_insecure_port(f"{host}:{port}")
        self._stop = threading.Event()

    def start(self) -> GrpcServer:
        self.server.start()
        self.health.set("", health_pb2.HealthCheckResponse.SERVING)
        self.health.set(SERVICE_NAME, health_pb2.HealthCheckResponse.NOT_SERVING)
        threading.Thread(target=self._watch_ready, daemon=True, name="grpc-health").start()
        return self

    def _watch_ready(self) -> None:
        """Follow the service's default readiness (the clones; not draining) in the health status of
        ``lipsync.v1.Lipsync``. ``set`` sends to every ``Watch`` stream, so it is called on a change
        only (the protocol sends a status when it changes)."""
        last = None
        while not self._stop.is_set():
            status = (health_pb2.HealthCheckResponse.SERVING if self.service.readiness()["ready"]
                      else health_pb2.HealthCheckResponse.NOT_SERVING)
            if status != last:
                self.health.set(SERVICE_NAME, status)
                last = status
            self._stop.wait(0.5)

    def stop(self, grace: float | None = None) -> None:
        """Refuse new calls, let those in flight finish within ``grace`` seconds. Health watchers
        get NOT_SERVING and then the end of their stream at once, so they do not hold the grace."""
        self._stop.set()
        self.health.enter_graceful_shutdown()
        stopped = self.server.stop(grace)
        self.health.end_watches()
        stopped.wait()
