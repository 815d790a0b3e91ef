"""What every HTTP handler reaches through ``request.app.state.ctx``: the service (or the
:class:`lipsync.errors.Unavailable` of an app without one), the settings, the bearer-token check and
the two ways of running domain work (inline on the event loop, or off it under the time limit)."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Awaitable, Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

from fastapi import Request
from fastapi.responses import Response

from ...core import LipsyncService, Utterance
from ...core.budget import Lane, Slots, by_size
from ...errors import DeadlineExceeded, FieldError, Unauthenticated, Unavailable
from ...settings import Settings
from ..wire import bearer_ok

T = TypeVar("T")


class Context:
    """One app's context; ``service_ref()`` reads the app's current service (``app.state.service``)."""

    def __init__(self, service_ref: Callable[[], LipsyncService | None], settings: Settings,
                 executor: ThreadPoolExecutor) -> None:
        self.service_ref = service_ref
        self.settings = settings
        self.executor = executor
        self.keys = [k.encode() for k in settings.api_keys]
        #: large requests (parsing, synthesis, encoding) in a lane of their own, bounded: they can
        #: neither take the threads of the live streams and renders nor queue without end
        self.heavy = Lane("large", settings.heavy_threads, settings.heavy_queue, settings.retry_after,
                          settings.heavy_nice)
        self.live_streams = Slots("live streams", settings.max_live_streams, "LIPSYNC_MAX_LIVE_STREAMS",
                                  settings.retry_after)

    def service(self) -> LipsyncService:
        s = self.service_ref()
        if s is None:
            raise Unavailable("no clone is loaded")
        return s

    def auth(self, request: Request) -> None:
        """:class:`Unauthenticated` unless the request bears one of the API keys (when any is set)."""
        if self.keys and not bearer_ok(request.headers.get("authorization", ""), self.keys):
            raise Unauthenticated(
                "a valid bearer token is required",
                [FieldError("authorization", "expected 'Bearer <api key>'")],
            )

    async def limited(self, fn: Callable[..., T], *args: Any) -> T:
        """Run ``fn`` off the event loop, in the lane of large requests (503 when it is full),
        under the request time limit: at the limit the caller gets its 504 and the job stops at its
        next :func:`lipsync.core.budget.checkpoint`, freeing its thread."""
        limit = self.settings.request_timeout
        t0 = time.perf_counter()  # not loop.time(): uvloop's clock moves in whole milliseconds
        fut: Awaitable[T] = asyncio.wrap_future(self.heavy.submit(time.monotonic() + limit, fn, *args))
        try:
            result = await asyncio.wait_for(fut, limit)
        except (TimeoutError, asyncio.TimeoutError):
            raise DeadlineExceeded(f"the request took longer than {limit} s") from None
        # The worker holds the GIL for most of its work, so the timer may only fire once it is done.
        if time.perf_counter() - t0 > limit:
            raise DeadlineExceeded(f"the request took longer than {limit} s")
        return result

    async def run(self, fn: Callable[[Any], T], req: Utterance) -> T:
        """Small requests (the usual case: a sentence, a few ms of work) run on the event loop, which
        saves a thread hop and GIL hand-offs per request; large ones run off the loop under the time
        limit (:func:`lipsync.core.budget.by_size`)."""
        work, small = by_size(self.service(), req, self.settings.inline_max_duration)
        return fn(work) if small else await self.limited(fn, work)


def context(request: Request) -> Context:
    """The context of the app serving ``request``."""
    ctx: Context = request.app.state.ctx
    return ctx


def json_response(obj: Any, status: int = 200) -> Response:
    """``obj`` as compact JSON."""
    return Response(
        json.dumps(obj, separators=(",", ":")).encode(), status_code=status, media_type="application/json"
    )
