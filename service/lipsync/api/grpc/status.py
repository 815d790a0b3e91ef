"""Errors -> gRPC, the one mapping: :func:`abort` turns a :class:`lipsync.errors.LipsyncError` into
the code named by the class (``STATUS_TABLE``), the detail sentence, and the RFC 7807 problem as JSON
in the trailing metadata ``lipsync-problem-bin`` (``retry-after`` too when overloaded), both kept
under ``PROBLEM_BYTES`` + ``DETAILS_BYTES`` so that a long list of faults cannot push the trailers
past gRPC's metadata limit (the call would then fail as ``RESOURCE_EXHAUSTED``, which clients retry).
:func:`handled` wraps every RPC method: metrics, this mapping, and calls the client left.
"""

from __future__ import annotations

import contextlib
import functools
import json
import logging
import time
from collections.abc import Callable, Iterator
from typing import Any, NoReturn, TypeVar

import grpc

from ...errors import FieldError, LipsyncError, Overloaded, Unavailable
from ..caps import DETAILS_BYTES, PROBLEM_BYTES, retry_after, wire_details, wire_problem
from ..proto.lipsync.v1 import lipsync_pb2 as pb

log = logging.getLogger("lipsync.api.grpc")

SERVICE_NAME = pb.DESCRIPTOR.services_by_name["Lipsync"].full_name
PROBLEM_KEY = "lipsync-problem-bin"
F = TypeVar("F", bound=Callable[..., Any])
__all__ = ["DETAILS_BYTES", "PROBLEM_BYTES", "abort", "handled", "wire_details", "wire_problem"]


def status_code(exc: LipsyncError) -> grpc.StatusCode:
    return getattr(grpc.StatusCode, exc.grpc_code)


def abort(context: grpc.ServicerContext, exc: LipsyncError) -> NoReturn:
    metadata: list[tuple[str, str | bytes]] = [(PROBLEM_KEY, json.dumps(wire_problem(exc)).encode())]
    if isinstance(exc, (Overloaded, Unavailable)):  # the same Retry-After as REST's
        metadata.append(("retry-after", retry_after(exc)))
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


def decoded(request: Any) -> Any:
    if isinstance(request, Undecodable):
        raise request.error()
    return request


@contextlib.contextmanager
def _call(metrics: Any, context: grpc.ServicerContext, endpoint: str) -> Iterator[None]:
    """One RPC's body: its status counted in ``metrics`` (a call the client left as ``CANCELLED`` or
    ``DEADLINE_EXCEEDED``, logged at debug level), a :class:`LipsyncError` answered by
    :func:`abort`, anything else as ``INTERNAL`` (logged)."""
    t0 = time.perf_counter()
    code = "OK"
    try:
        yield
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
        metrics.observe(endpoint, "grpc", code, time.perf_counter() - t0)


def handled(endpoint: str, streaming: bool = False) -> Callable[[F], F]:
    """:func:`_call` around one RPC method of a servicer with a ``service`` (its metrics)."""

    def wrap(fn: F) -> F:
        if streaming:

            @functools.wraps(fn)
            def stream(self: Any, request: Any, context: grpc.ServicerContext) -> Iterator[Any]:
                with _call(self.service.metrics, context, endpoint):
                    yield from fn(self, decoded(request), context)

            return stream  # type: ignore[return-value]

        @functools.wraps(fn)
        def unary(self: Any, request: Any, context: grpc.ServicerContext) -> Any:
            with _call(self.service.metrics, context, endpoint):
                return fn(self, decoded(request), context)

        return unary  # type: ignore[return-value]

    return wrap
