"""Response compression with the large bodies compressed at a low CPU priority.

Starlette's ``GZipMiddleware`` compresses bodies of 128 KiB and more in AnyIO's worker threads, at
the event loop's priority. A trajectory of minutes at a high rate is megabytes of JSON (6 MB:
0.2 s of zlib at level 5), and eight at once took the 2 cores from the probes and the small
requests (issue 19, attack 1: /healthz p99 over 100 ms). Here those bodies are compressed in a
small pool of threads of their own at the large-request lane's priority
(:func:`lipsync.core.budget.lower_priority`; AnyIO's threads cannot be used: a thread's priority
can be lowered but, unprivileged, never raised back). Relies on ``GZipResponder``'s
``apply_compression`` / ``_compress_body`` hooks (Starlette 1.x, pinned by constraints.txt).
"""

from __future__ import annotations

import asyncio
from concurrent.futures import ThreadPoolExecutor

from starlette.datastructures import Headers
from starlette.middleware.gzip import GZipMiddleware, GZipResponder
from starlette.types import ASGIApp, Receive, Scope, Send

from ...core.budget import lower_priority


class _Responder(GZipResponder):
    pool: ThreadPoolExecutor

    async def apply_compression(self, body: bytes, *, more_body: bool) -> bytes:
        if len(body) < self.thread_minimum_size:
            return self._compress_body(body, more_body)
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self.pool, self._compress_body, body, more_body)


class GZip(GZipMiddleware):
    """``GZipMiddleware(app, minimum_size, compresslevel, exclude_content_types=...)`` whose large
    bodies are compressed in ``threads`` threads at CPU priority ``nice``."""

    def __init__(self, app: ASGIApp, minimum_size: int, compresslevel: int, *,
                 exclude_content_types: tuple[str, ...], threads: int = 2, nice: int = 10) -> None:
        super().__init__(app, minimum_size, compresslevel, exclude_content_types=exclude_content_types)
        self.pool = ThreadPoolExecutor(threads, thread_name_prefix="lipsync-gzip", initializer=lower_priority,
                                       initargs=(nice,))

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or "gzip" not in Headers(scope=scope).get("accept-encoding", ""):
            await super().__call__(scope, receive, send)
            return
        responder = _Responder(self.app, self.minimum_size, compresslevel=self.compresslevel,
                               thread_minimum_size=self.thread_minimum_size,
                               exclude_content_types=self.exclude_content_types)
        responder.pool = self.pool
        await responder(scope, receive, send)
