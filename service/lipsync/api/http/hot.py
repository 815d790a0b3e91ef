"""The hot path: ``POST /v1/trajectories`` handed to its endpoint without FastAPI's routing.

Issue 18 asks a new 5-s utterance to be served at 45 % of ``GET /healthz``'s rate and allows "a raw
ASGI route for the hot path if it keeps the same contract and tests". A profile of the server under
that load (py-spy, 2,570 req/s on one core) put a quarter of each trajectory request in the
routing layers between the middleware and the endpoint: the router's match over every route,
FastAPI's request/response wrappers, its dependency solver and exit stack, the exception
middleware. The endpoint itself (:func:`.handlers.trajectories`) takes the Starlette request and
parses, validates and answers everything on its own, so here it is called directly; its faults
become the same problem documents (:func:`.problems.problem_response`, the one mapping), and the
route object is put in the scope so that the metrics count the request under its path. Anything
else, and this path when the route table has no such route (a test app), goes to the router.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from starlette.requests import Request
from starlette.types import ASGIApp, Receive, Scope, Send

from ...errors import LipsyncError
from .problems import problem_response

PATH = "/v1/trajectories"


class HotPath:
    """``POST`` :data:`PATH` straight to its endpoint (module docstring); ``routes()`` the app's."""

    def __init__(self, app: ASGIApp, routes: Callable[[], Sequence[Any]]) -> None:
        self.app = app
        self.routes = routes
        self._route: Any = None

    def _find(self) -> Any:
        if self._route is None:
            self._route = next((r for r in self.routes() if getattr(r, "path", None) == PATH
                                and "POST" in getattr(r, "methods", ())), None)
        return self._route

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        route = None
        if scope["type"] == "http" and scope["path"] == PATH and scope["method"] == "POST":
            route = self._find()
        if route is None:
            await self.app(scope, receive, send)
            return
        scope["route"] = route  # the metrics' endpoint label, as the router sets it
        try:
            response = await route.endpoint(Request(scope, receive, send))
        except LipsyncError as exc:
            response = problem_response(exc)
        await response(scope, receive, send)
