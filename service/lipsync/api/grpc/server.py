"""The gRPC server of one service: the ``lipsync.v1`` servicer, the standard health-checking
service and server reflection, bearer-token authentication and lenient decoding (interceptors)."""

from __future__ import annotations

import threading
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
                *edge_options(s),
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
