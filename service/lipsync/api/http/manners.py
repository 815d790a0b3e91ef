"""HTTP manners every route keeps, in one pure-ASGI layer in front of the router (so they cost a
dictionary look-up per request, and no route can forget them):

- ``HEAD`` is served wherever ``GET`` is: the request is routed as ``GET`` and the body dropped
  (headers, ``Content-Length`` included, as ``GET`` would send them; RFC 9110 section 9.3.2);
- a request body with a ``Content-Encoding`` other than ``identity`` is refused with 415 naming the
  header (RFC 9110 section 15.5.16; the body is never decoded, so nothing else could read it);
- ``Accept`` is honoured on every route: a request whose ``Accept`` allows none of the media types
  the route produces (:data:`PRODUCES`) gets 406 naming the ones it does; every response of such a
  route says ``Vary: Accept`` (its content depends on that header: a type, or a 406).

- responses go through ``gzip`` (Starlette's ``GZipMiddleware``, given as ``compress``) only when
  the request's ``Accept-Encoding`` names gzip, so the usual uncompressed request pays nothing for
  it; ``Vary`` then says ``Accept-Encoding`` as well.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from ...errors import FieldError, NotAcceptable, UnsupportedMediaType
from .problems import problem_response


def parse_accept(header: str) -> list[tuple[str, float]]:
    """``Accept`` as (media range, q) pairs, lower-case, parameters other than ``q`` dropped;
    a malformed q counts as 1 (lenient, as most servers are)."""
    out = []
    for part in header.split(","):
        fields = [f.strip() for f in part.split(";")]
        if not fields[0]:
            continue
        q = 1.0
        for f in fields[1:]:
            name, _, value = f.partition("=")
            if name.strip().lower() == "q":
                try:
                    q = float(value)
                except ValueError:
                    q = 1.0
        out.append((fields[0].lower(), q))
    return out


def acceptable(header: str | None, offered: Sequence[str]) -> str | None:
    """The first of ``offered`` that ``header`` (an ``Accept`` value, None = anything) allows with
    the highest q, or None when it allows none of them."""
    if header is None or not header.strip():
        return offered[0] if offered else None
    ranges = parse_accept(header)
    best, best_q = None, 0.0
    for media in offered:
        major = media.split("/")[0]
        # the most specific range that matches decides the type's q (RFC 9110 section 12.5.1)
        q = None
        for specific in (media, f"{major}/*", "*/*"):
            qs = [rq for r, rq in ranges if r == specific]
            if qs:
                q = max(qs)
                break
        if q is not None and q > best_q:
            best, best_q = media, q
    return best


class Manners:
    """See the module docstring. ``produces(scope)`` is the media types the request's route
    answers with (None: the route negotiates nothing, e.g. an unknown path)."""

    def __init__(self, app: ASGIApp, produces: Callable[[Scope], Sequence[str] | None],
                 compress: Callable[[ASGIApp], ASGIApp] | None = None) -> None:
        self.app = app
        self.produces = produces
        self.compressed = compress(app) if compress is not None else app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        head = scope["method"] == "HEAD"
        if head:
            scope = {**scope, "method": "GET"}
        headers = _headers(scope)
        encoding = headers.get(b"content-encoding")
        if encoding is not None and encoding.strip().lower() not in (b"", b"identity"):
            await self._refuse(scope, receive, send, head, UnsupportedMediaType(
                f"request bodies are not decoded: Content-Encoding {encoding.decode('latin-1')!r}",
                [FieldError("content-encoding", "only identity (no encoding) is accepted")]))
            return
        offered = self.produces(scope)
        if offered:
            accept = headers.get(b"accept")
            if acceptable(None if accept is None else accept.decode("latin-1"), offered) is None:
                await self._refuse(scope, receive, send, head, NotAcceptable(
                    f"this resource is {' or '.join(offered)}",
                    [FieldError("accept", f"must allow {' or '.join(offered)}")]), vary=True)
                return

        gzip = b"gzip" in headers.get(b"accept-encoding", b"")

        async def polite(message: Message) -> None:
            if message["type"] == "http.response.start" and offered:
                message = {**message, "headers": _vary(message.get("headers", []))}
            elif message["type"] == "http.response.body" and head:
                message = {**message, "body": b""}
            await send(message)

        await (self.compressed if gzip else self.app)(scope, receive, polite)

    @staticmethod
    async def _refuse(scope: Scope, receive: Receive, send: Send, head: bool, exc: Any,
                      vary: bool = False) -> None:
        resp = problem_response(exc)
        if vary:
            resp.headers["Vary"] = "Accept"

        async def body_less(message: Message) -> None:
            if head and message["type"] == "http.response.body":
                message = {**message, "body": b""}
            await send(message)

        await resp(scope, receive, body_less)


def _headers(scope: Scope) -> dict[bytes, bytes]:
    """The request's headers (names lower-case, as ASGI gives them); a repeated one: its last."""
    return {k: v for k, v in scope.get("headers", ())}


def _vary(headers: Sequence[tuple[bytes, bytes]]) -> list[tuple[bytes, bytes]]:
    """``headers`` with ``Accept`` and ``Accept-Encoding`` in ``Vary`` (merged into an existing one):
    what the body depends on besides the request's path and body."""
    out = list(headers)
    for i, (k, v) in enumerate(out):
        if k.lower() == b"vary":
            have = [x.strip().lower() for x in v.split(b",")]
            extra = [name for name in (b"Accept", b"Accept-Encoding") if name.lower() not in have]
            out[i] = (k, b", ".join([v, *extra]) if extra else v)
            return out
    out.append((b"vary", b"Accept, Accept-Encoding"))
    return out


def route_table(routes: Callable[[], Sequence[Any]], produces: Mapping[str, Sequence[str]]
                ) -> Callable[[Scope], Sequence[str] | None]:
    """``produces(scope)`` for :class:`Manners`: the media types of the route (path template ->
    types, ``produces``) that ``scope`` matches, found once per distinct path and remembered
    (at most 4096 paths: a scan with random paths cannot grow it without bound)."""
    from starlette.routing import Match

    memo: dict[tuple[str, str], Sequence[str] | None] = {}

    def lookup(scope: Scope) -> Sequence[str] | None:
        key = (scope["method"], scope["path"])
        if key in memo:
            return memo[key]
        found = None
        for route in routes():
            if route.matches(scope)[0] == Match.FULL:
                found = produces.get(str(getattr(route, "path", "")))
                break
        if len(memo) < 4096:
            memo[key] = found
        return found

    return lookup
