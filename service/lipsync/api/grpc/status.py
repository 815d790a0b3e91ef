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

from ...errors import FieldError, LipsyncError, Overloaded
from ..proto.lipsync.v1 import lipsync_pb2 as pb

log = logging.getLogger("lipsync.api.grpc")

SERVICE_NAME = pb.DESCRIPTOR.services_by_name["Lipsync"].full_name
PROBLEM_KEY = "lipsync-problem-bin"
F = TypeVar("F", bound=Callable[..., Any])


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
