"""Timeouts at the HTTP edge (issue 19, attacks 4 and 5), for uvicorn without a front proxy
(docker/nginx.conf sets the same limits where nginx fronts the service):

- **header timeout** (``LIPSYNC_HEADER_TIMEOUT``): :class:`HeaderTimeoutProtocol`, uvicorn's
  httptools protocol with a timer from the first byte of a request (or the connection's opening)
  to the end of its headers; a connection that has not sent them in time gets a 408 and is closed,
  so sockets that never finish their headers cannot hold every file descriptor;
- **body timeout** (``LIPSYNC_BODY_TIMEOUT``): :class:`EdgeTimeouts` bounds each wait for the next
  piece of a request body (a 408 problem); the live stream has its own idle limit instead;
- **send timeout** (``LIPSYNC_SEND_TIMEOUT``): :class:`EdgeTimeouts` bounds each wait for the client
  to take a piece of a large or streamed answer; past it the connection is dropped (uvicorn closes
  it), and the answer's memory with it;
- :func:`uvicorn_options`: the keep-alive timeout, the connection limit, the open-file limit.
"""

from __future__ import annotations

import asyncio
import logging
import resource
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send
from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

from ...errors import FieldError, RequestTimeout

log = logging.getLogger("lipsync.api.http")

#: answers smaller than this, sent whole, never wait for the client (uvicorn writes them into the
#: transport's buffer): they skip the send timer, which keeps it off the small requests' path
_SMALL_BODY = 16 * 1024
#: larger answers are sent in pieces of this many bytes, each within the send timeout
_PIECE = 256 * 1024


#: the start of the warning logged when an answer is dropped at the send timeout (tests wait for it)
DROPPED = "the client took no part of the answer"


class SendTimeout(Exception):
    """The client took no part of the answer for ``LIPSYNC_SEND_TIMEOUT`` seconds."""


class EdgeTimeouts:
    """Body-read and send timeouts of every HTTP request (module docstring); ``exempt`` paths
    (the live stream) keep their own limits on the body."""

    def __init__(self, app: ASGIApp, send_timeout: float, body_timeout: float,
                 exempt: tuple[str, ...] = ()) -> None:
        self.app = app
        self.send_timeout = send_timeout
        self.body_timeout = body_timeout
        self.exempt = exempt

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.send_timeout

        async def send_within(message: Message) -> None:
            try:
                async with asyncio.timeout(limit):
                    await send(message)
            except TimeoutError:
                raise SendTimeout(f"{DROPPED} for {limit} s; the connection is dropped") from None

        async def timed_send(message: Message) -> None:
            if message["type"] != "http.response.body":
                await send(message)
                return
            body = message.get("body", b"")
            more = message.get("more_body", False)
            if len(body) > _PIECE:
                # uvicorn writes a whole body into the transport's buffer at once and waits for the
                # client only before its next piece: sent in pieces, each wait is timed
                for i in range(0, len(body), _PIECE):
                    last = i + _PIECE >= len(body)
                    await send_within({"type": "http.response.body", "body": body[i:i + _PIECE],
                                       "more_body": more or not last})
            elif more or len(body) > _SMALL_BODY:
                await send_within(message)
            else:
                await send(message)

        if scope.get("method") not in ("POST", "PUT", "PATCH") or scope.get("path", "") in self.exempt:
            await self._run(scope, receive, timed_send)
            return
        body_limit = self.body_timeout
        done = False

        async def timed_receive() -> Message:
            nonlocal done
            if done:  # the body is in: later receives wait for the disconnect, without a limit
                return await receive()
            try:
                async with asyncio.timeout(body_limit):
                    message = await receive()
            except TimeoutError:
                raise RequestTimeout(
                    f"no part of the request body arrived for {body_limit} s",
                    [FieldError("body", f"send the body without pauses of {body_limit} s "
                                "(LIPSYNC_BODY_TIMEOUT)")],
                ) from None
            if message["type"] != "http.request" or not message.get("more_body", False):
                done = True
            return message

        await self._run(scope, timed_receive, timed_send)

    async def _run(self, scope: Scope, receive: Receive, send: Send) -> None:
        try:
            await self.app(scope, receive, send)
        except SendTimeout as exc:  # uvicorn closes the connection of an unfinished answer
            log.warning("%s %s: %s", scope.get("method"), scope.get("path"), exc)


_LATE_HEADERS = b"HTTP/1.1 408 Request Timeout\r\ncontent-length: 0\r\nconnection: close\r\n\r\n"


class HeaderTimeoutProtocol(HttpToolsProtocol):
    """uvicorn's httptools protocol with a header timeout (module docstring); the limit is the
    class attribute ``header_timeout``, set by :func:`protocol_class`."""

    header_timeout = 10.0

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._header_timer: asyncio.TimerHandle | None = None

    def _arm(self) -> None:
        if self._header_timer is None:
            self._header_timer = self.loop.call_later(self.header_timeout, self._headers_late)

    def _disarm(self) -> None:
        if self._header_timer is not None:
            self._header_timer.cancel()
            self._header_timer = None

    def _headers_late(self) -> None:
        self._header_timer = None
        if self.transport is not None and not self.transport.is_closing():
            self.transport.write(_LATE_HEADERS)
            self.transport.close()

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm()

    def on_message_begin(self) -> None:
        super().on_message_begin()
        self._arm()

    def on_headers_complete(self) -> None:
        self._disarm()
        super().on_headers_complete()

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)


def protocol_class(header_timeout: float) -> type[HeaderTimeoutProtocol]:
    """A :class:`HeaderTimeoutProtocol` with ``header_timeout`` seconds."""
    return type("HeaderTimeoutProtocol", (HeaderTimeoutProtocol,), {"header_timeout": header_timeout})


def raise_open_file_limit(want: int) -> int:
    """The soft ``nofile`` limit raised towards ``want`` (within the hard limit); the new limit.
    The common default of 1,024 is less than the connections a server is asked to hold."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    target = want if hard == resource.RLIM_INFINITY else min(want, hard)
    if target > soft:
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (target, hard))
            return target
        except (ValueError, OSError):
            log.warning("cannot raise the open-file limit from %d to %d", soft, target)
    return soft


def uvicorn_options(settings: Any) -> dict[str, Any]:
    """The uvicorn options of the edge limits (docs/service.md, "Limits against hostile clients")."""
    return {
        "http": protocol_class(settings.header_timeout),
        "timeout_keep_alive": max(1, round(settings.keep_alive_timeout)),
        "limit_concurrency": settings.max_connections or None,
        "backlog": 2048,
    }
