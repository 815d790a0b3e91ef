"""The HTTP app (FastAPI): every route declared in one table (:func:`routes`, as Starlette's
``applications.py`` lists routes), the middleware, the problem+json handlers and the OpenAPI
post-processing. ``create_app(service)`` serves a built :class:`~lipsync.core.LipsyncService`;
``create_app(settings)`` builds one first; ``create_app(None)`` gives an app with no service
(schema generation only).

Adding an endpoint: a handler in :mod:`.handlers` (wire -> domain -> wire, no docstring), one row
in :func:`routes`, then ``python -m lipsync.api.gen_openapi``.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import Response

from ...core import LipsyncService
from ...settings import Settings
from .. import schemas, wire
from . import handlers, stream
from .context import Context
from .docs import (
    NDJSON_EXAMPLE,
    STREAM_BODY_EXAMPLE,
    STREAM_MEDIA_TYPES,
    error_responses,
    export_doc,
    install_openapi,
    request_body,
    stream_body_schema,
)
from .edge import EdgeTimeouts
from .gzip import GZip
from .hot import HotPath
from .manners import Manners, route_table
from .middleware import LimitsAndMetrics
from .problems import install_handlers


@dataclass(frozen=True)
class Route:
    """One endpoint: ``method path -> endpoint``, with FastAPI's documentation options."""

    method: str
    path: str
    endpoint: Callable[..., Any]
    options: dict[str, Any] = field(default_factory=dict)


_STREAM_DESCRIPTION = (
    "Send the body as JSON lines (`application/x-ndjson`, chunked) while the TTS produces "
    'phones; the first line holds the options, each further line `{"phones": [...]}` or one '
    'phone, and `{"end": true}` ends. Example body:\n\n```\n' + NDJSON_EXAMPLE + "```\n\n"
    "A single `application/json` object (options and every phone) is accepted too. The "
    "response streams `header`, `frames` and `error` messages as server-sent events "
    "(`Accept: text/event-stream`) or JSON lines. See docs/avatars.md."
)

def routes() -> list[Route]:
    """Every route of the app, in the order of openapi.yaml. Made per app: the documented request
    bodies list the label formats registered when the app is made (a format registered later, e.g.
    a test's toy, must not stay in every later app's schema)."""
    return [
        Route("POST", "/v1/trajectories", handlers.trajectories, dict(
            tags=["v1"], summary="Articulatory trajectories for timed phones", response_model=None,
            responses={
                200: {
                    "model": schemas.TrajectoryOut,
                    "content": {
                        "text/csv": {
                            "schema": {"type": "string"},
                            "example": "time,jaw,lips1\n0.00000,0.1,-0.2\n",
                        }
                    },
                },
                **error_responses(400, 401, 404, 406, 413, 415, 422, 503, 504),
            },
            openapi_extra=request_body("TrajectoryIn", target=True),
        )),
        Route("POST", "/v1/boundaries", handlers.boundaries, dict(
            tags=["v1"], summary="Acoustic and predicted gestural boundaries per phone", response_model=None,
            responses={
                200: {"model": schemas.BoundariesOut},
                **error_responses(400, 401, 404, 413, 415, 422, 503, 504),
            },
            openapi_extra=request_body("BoundaryIn"),
        )),
        Route("POST", "/v1/render", handlers.render, dict(
            tags=["v1"], summary="Talking-face MP4", response_class=Response,
            responses={
                200: {
                    "description": "the video",
                    "content": {"video/mp4": {"schema": {"type": "string", "format": "binary"}}},
                },
                **error_responses(400, 401, 404, 413, 415, 422, 501, 503, 504),
            },
            openapi_extra=request_body("RenderIn", multipart=True),
        )),
        Route("GET", "/v1/speakers", handlers.speakers, dict(
            tags=["v1"], response_model=schemas.SpeakersOut, responses=error_responses(401, 503),
        )),
        Route("GET", "/v1/speakers/{speaker_id}", handlers.speaker, dict(
            tags=["v1"], response_model=schemas.SpeakerOut, responses=error_responses(401, 404, 503),
        )),
        Route("GET", "/v1/avatars", handlers.avatars, dict(
            tags=["v1"], summary="Server-side avatars (the .glb files of LIPSYNC_AVATARS)",
            response_model=schemas.AvatarsOut, responses=error_responses(401, 503),
        )),
        Route("GET", "/v1/noop", handlers.noop, dict(
            tags=["ops"], summary="Does nothing: the stack's ceiling for benchmarks",
            response_model=schemas.Health,
            responses=error_responses(401),
        )),
        Route("GET", "/healthz", handlers.healthz, dict(tags=["ops"], response_model=schemas.Health)),
        Route("GET", "/readyz", handlers.readyz, dict(
            tags=["ops"], response_model=schemas.Ready,
            description="Ready when not draining and every required capability is ready: by default the "
            "clones (trajectories are served while the renderer starts); `?require=clones,renderer` for a "
            "render pool. Each capability's state is in `capabilities`.",
            responses={503: {"model": schemas.Ready, "description": "not ready"}, **error_responses(422)},
            openapi_extra={"parameters": [{
                "name": "require", "in": "query", "required": False,
                "description": "comma-separated capabilities that must be ready: clones, renderer",
                "schema": {"type": "string", "default": "clones"}}]},
        )),
        Route("GET", "/metrics", handlers.metrics, dict(
            tags=["ops"], summary="Prometheus metrics (the text format, or OpenMetrics by Accept)",
            response_class=Response,
            responses={200: {"description": "the metrics", "content": {
                "text/plain": {"schema": {"type": "string"}},
                "application/openmetrics-text": {"schema": {"type": "string"}}}}},
        )),
        Route("POST", "/v1/trajectories/stream", stream.trajectories_stream, dict(
            tags=["v1"],
            summary="Live trajectories: phones in as they are produced, frames out as soon as fixed",
            response_class=Response,
            responses={
                200: {
                    "description": "header, frames and error messages",
                    "content": {mt: {"schema": {"type": "string"}} for mt in STREAM_MEDIA_TYPES},
                },
                **error_responses(400, 401, 404, 413, 415, 422, 503, 504),
            },
            description=_STREAM_DESCRIPTION,
            openapi_extra={
                "requestBody": {
                    "required": True,
                    "content": {
                        "application/json": {"schema": stream_body_schema(), "example": STREAM_BODY_EXAMPLE}
                    },
                }
            },
        )),
        Route("POST", "/v1/export", handlers.export, dict(
            tags=["v1"],
            summary="The clone's mesh, morph targets and the utterance's animation as binary glTF 2.0",
            response_class=Response,
            responses={
                200: {
                    "description": "a .glb file",
                    "content": {"model/gltf-binary": {"schema": {"type": "string", "format": "binary"}}},
                },
                **error_responses(400, 401, 404, 406, 413, 415, 422, 503, 504),
            },
            openapi_extra=export_doc(request_body("TrajectoryIn")),
        )),
    ]



#: the media types each route answers with (its 2xx bodies; errors are problem+json), the first the
#: default: :class:`.manners.Manners` answers 406 to an ``Accept`` that allows none of them and adds
#: ``Vary: Accept``. ``tests/api/test_http_manners.py`` checks it against :func:`routes` and the OpenAPI.
PRODUCES: dict[str, tuple[str, ...]] = {
    "/v1/trajectories": ("application/json", "text/csv"),
    "/v1/boundaries": ("application/json",),
    "/v1/render": ("video/mp4",),
    "/v1/speakers": ("application/json",),
    "/v1/speakers/{speaker_id}": ("application/json",),
    "/v1/avatars": ("application/json",),
    "/v1/noop": ("application/json",),
    "/healthz": ("application/json",),
    "/readyz": ("application/json",),
    "/metrics": ("text/plain", "application/openmetrics-text"),
    "/v1/trajectories/stream": STREAM_MEDIA_TYPES,
    "/v1/export": ("model/gltf-binary", "application/octet-stream"),
    "/openapi.json": ("application/json",),
    "/docs": ("text/html",),
}
#: bodies never compressed: video (already is), live streams (gzip would hold frames back until a
#: block fills) and gRPC
NO_GZIP = ("video/*", "text/event-stream", "application/x-ndjson", "application/grpc")


def create_app(source: LipsyncService | Settings | None = None) -> FastAPI:
    service = LipsyncService(source) if isinstance(source, Settings) else source
    settings = service.settings if service is not None else Settings()
    # live-stream feeds and render submissions (large requests have a lane of their own: Context.heavy)
    executor = ThreadPoolExecutor(max_workers=8, thread_name_prefix="lipsync-rest")
    app = FastAPI(
        title="lipsync",
        version="1.0.0",
        description="Lip-sync from timed phonemes: articulatory trajectories, gestural boundaries and "
        "talking-face MP4 from a speaker clone (Bailly et al. 2009). See docs/service.md.",
        docs_url="/docs",
        redoc_url=None,
    )
    app.state.service = service
    app.state.executor = executor
    app.state.ctx = Context(lambda: app.state.service, settings, executor)
    # innermost, the hot path (POST /v1/trajectories past the router: hot.py); then the manners
    # (HEAD, 415, 406, Vary, and gzip where the client accepts it), then outside them the limits and
    # metrics, which so count every answer, 406 and 415 included
    app.add_middleware(HotPath, routes=lambda: app.routes)
    app.add_middleware(Manners, produces=route_table(lambda: app.routes, PRODUCES),
                       compress=lambda inner: GZip(inner, minimum_size=settings.gzip_min_bytes,
                                                   compresslevel=5, exclude_content_types=NO_GZIP,
                                                   nice=settings.heavy_nice))
    app.add_middleware(
        LimitsAndMetrics, service_ref=lambda: app.state.service, max_body=settings.max_body_bytes,
        routes=lambda: app.routes,
    )
    # outermost: the body-read and send timeouts hold for every route, the errors' answers too
    app.add_middleware(EdgeTimeouts, send_timeout=settings.send_timeout, body_timeout=settings.body_timeout,
                       exempt=("/v1/trajectories/stream",))
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["GET", "HEAD", "POST"],
            allow_headers=["*"],
            # what a browser client needs to read: when to retry, how to authenticate, the file name
            expose_headers=["Retry-After", "WWW-Authenticate", "Content-Disposition"],
        )
    install_handlers(app)
    for r in routes():
        app.add_api_route(r.path, r.endpoint, methods=[r.method], **r.options)
    install_openapi(app)
    if service is not None:
        wire.warm_up()  # the JSON formatter compiled before the first request
    return app


def openapi_document() -> dict[str, Any]:
    """The generated schema of the default app (what ``openapi.yaml`` must equal)."""
    return create_app(None).openapi()
