"""The app's outermost layer (pure ASGI, so it costs little per request): the body size limit,
declared or counted as a chunked body arrives, and the request metrics."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from ...core import LipsyncService
from ...errors import PayloadTooLarge
from ..wire import too_large
from .problems import problem_response


class LimitsAndMetrics:
    """Refuses a body over ``max_body`` bytes (413) before routing, and observes every request's
    status and latency in the service's metrics under its route's path template."""

    def __init__(
        self, app: ASGIApp, service_ref: Callable[[], LipsyncService | None], max_body: int,
        routes: Callable[[], Sequence[Any]] = lambda: (),
    ) -> None:
        self.app = app
        self.service_ref = service_ref
        self.max_body = max_body
        self.routes = routes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = False
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                declared = True
                try:
                    too_big = int(value) > self.max_body
                except ValueError:
                    too_big = False
                if too_big:
                    resp = problem_response(self._too_large())
                    await resp(scope, receive, send)
                    self._observe(scope, 413, 0.0, self._endpoint(scope))
                    return
        if not declared and scope.get("method") in ("POST", "PUT", "PATCH"):
            # a chunked body declares no length: count it as it arrives, whatever reads it (the
            # multipart parser too), and stop at the limit
            receive = self._counting(receive)
        t0 = time.perf_counter()
        status = 500

        async def send_wrapper(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_wrapper)
        finally:
            self._observe(scope, status, time.perf_counter() - t0)

    def _too_large(self) -> PayloadTooLarge:
        return too_large("body", self.max_body)

    def _counting(self, receive: Receive) -> Receive:
        seen = 0

        async def counted() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_body:
                    raise self._too_large()
            return message

        return counted

    def _endpoint(self, scope: Scope) -> str:
        """The route a request refused before routing was meant for (its path template, so the
        metric's labels stay the app's endpoints), or ``other``."""
        from starlette.routing import Match

        for route in self.routes():
            if route.matches(scope)[0] != Match.NONE:
                return str(getattr(route, "path", "other"))
        return "other"

    def _observe(self, scope: Scope, status: int, seconds: float, endpoint: str | None = None) -> None:
        service = self.service_ref()
        if service is None:
            return
        if endpoint is None:
            endpoint = getattr(scope.get("route"), "path", None) or "other"
        service.metrics.observe(endpoint, "http", status, seconds)
