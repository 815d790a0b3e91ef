"""REST API, version 1 (FastAPI). Handlers convert wire <-> :mod:`lipsync.core` objects and nothing
else; :func:`problem_response` is the one place a :class:`lipsync.errors.LipsyncError` becomes HTTP.

``create_app(service)`` serves a built :class:`~lipsync.core.LipsyncService`; ``create_app(settings)``
builds one first; ``create_app(None)`` gives an app with no service (schema generation only).
"""

from __future__ import annotations

import asyncio
import functools
import hmac
import json
import logging
import time
from collections.abc import Awaitable, Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

import numpy as np
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from .. import core
from ..control import systems as control_systems
from ..control.model import load_kernels
from ..errors import (
    DeadlineExceeded,
    FieldError,
    InvalidInput,
    LipsyncError,
    NotAcceptable,
    Overloaded,
    PayloadTooLarge,
    Unauthenticated,
    Unavailable,
    UnsupportedMediaType,
)
from ..labels import registry as label_formats
from ..rigs import registry as targets
from ..settings import Settings
from . import avatars, schemas

log = logging.getLogger("lipsync.api.rest")

PROBLEM = "application/problem+json"
T = TypeVar("T")
M = TypeVar("M", bound=schemas.UtteranceIn)

# ---------------------------------------------------------------------------------------------------
# errors -> HTTP: the one mapping


def problem_response(exc: LipsyncError) -> JSONResponse:
    headers: dict[str, str] = {}
    if isinstance(exc, Overloaded):
        headers["Retry-After"] = str(max(1, round(exc.retry_after)))
    if isinstance(exc, Unavailable):
        headers["Retry-After"] = "1"
    if isinstance(exc, Unauthenticated):
        headers["WWW-Authenticate"] = "Bearer"
    return JSONResponse(exc.problem(), status_code=exc.status, media_type=PROBLEM, headers=headers)


def _http_problem(
    status: int, title: str, detail: str, errors: list[FieldError] | None = None
) -> JSONResponse:
    slug = title.lower().replace(" ", "-")
    body = {
        "type": f"https://lipsync.dev/problems/{slug}",
        "title": title,
        "status": status,
        "detail": detail,
        "errors": [e.as_dict() for e in errors or []],
    }
    return JSONResponse(body, status_code=status, media_type=PROBLEM)


def validation_error(errors: Sequence[Any], prefix: str = "") -> InvalidInput:
    """Pydantic/FastAPI validation errors as :class:`InvalidInput` (one FieldError per fault)."""
    out = []
    for e in errors:
        loc = [str(x) for x in e.get("loc", ())]
        if loc and loc[0] == "body":
            loc = loc[1:]
        elif loc and loc[0] in ("query", "path", "header"):
            loc = loc[1:]
        out.append(
            FieldError("/".join([prefix] + loc if prefix else loc) or "body", str(e.get("msg", "invalid")))
        )
    return InvalidInput(f"{len(out)} invalid field(s) in the request", out)


# ---------------------------------------------------------------------------------------------------
# middleware: body size limit and metrics (pure ASGI, so it costs little per request)


class LimitsAndMetrics:
    def __init__(
        self, app: ASGIApp, service_ref: Callable[[], core.LipsyncService | None], max_body: int,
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
        return PayloadTooLarge(
            f"the body exceeds the limit of {self.max_body} bytes",
            [FieldError("body", f"at most {self.max_body} bytes")],
        )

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


# ---------------------------------------------------------------------------------------------------
# request parsing


async def read_body(request: Request, limit: int) -> bytes:
    chunks: list[bytes] = []
    size = 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise PayloadTooLarge(
                f"the body exceeds the limit of {limit} bytes", [FieldError("body", f"at most {limit} bytes")]
            )
        chunks.append(chunk)
    return b"".join(chunks)


def _media_type(request: Request) -> str:
    return request.headers.get("content-type", "application/json").split(";")[0].strip().lower()


def parse_json_model(model: type[M], data: bytes | str, prefix: str = "") -> M:
    """``model`` from JSON ``data``; text that is no JSON at all is a 400 (a malformed request, as
    openapi.yaml says), well-formed JSON with wrong fields a 422."""
    try:
        return model.model_validate_json(data)
    except ValidationError as exc:
        errors = exc.errors(include_url=False, include_context=False)
        bad = next((e for e in errors if e.get("type") == "json_invalid"), None)
        if bad is not None:
            where = prefix or "body"
            fault = FieldError(where, str(bad.get("msg")))
            raise LipsyncError("the body is not valid JSON", [fault]) from None
        raise validation_error(errors, prefix) from None


def _label_text(body: bytes, charset: str | None) -> str:
    """A raw label body as text: the content type's ``charset``, else UTF-16 where a byte-order mark
    says so (Praat writes non-ASCII TextGrids in UTF-16), else UTF-8 (a BOM dropped)."""
    if charset is None and body[:2] in (b"\xff\xfe", b"\xfe\xff"):
        charset = "utf-16"
    try:
        return body.decode(charset or "utf-8-sig").lstrip("\ufeff")
    except LookupError:
        raise InvalidInput(f"unknown charset {charset!r}", [FieldError("content-type", "unknown charset")]
                           ) from None
    except UnicodeError as exc:  # UnicodeDecodeError, and what codecs such as idna raise
        raise InvalidInput(f"label text is not valid {charset or 'UTF-8'}", [FieldError("body", str(exc))]
                           ) from None


def _charset(request: Request) -> str | None:
    for param in request.headers.get("content-type", "").split(";")[1:]:
        key, _, value = param.partition("=")
        if key.strip().lower() == "charset" and value.strip():
            return value.strip().strip('"')
    return None


def _raw_labels_model(model: type[M], fmt: str, body: bytes, query: dict[str, Any],
                      charset: str | None = None) -> M:
    text = _label_text(body, charset)
    try:
        return model.model_validate({**query, "labels": {"format": fmt, "text": text}})
    except ValidationError as exc:
        raise validation_error(exc.errors(include_url=False, include_context=False)) from None


#: query parameters of the POST endpoints (for raw label bodies; they fill unset JSON fields)
QUERY_FIELDS = ("speaker", "system", "phone_set", "frame_rate")
TRAJECTORY_QUERY_FIELDS = (*QUERY_FIELDS, "target")
RENDER_QUERY_FIELDS = (*QUERY_FIELDS, "size", "fps")


def _query_names(model: type[BaseModel]) -> tuple[str, ...]:
    if model is schemas.RenderIn:
        return RENDER_QUERY_FIELDS
    return TRAJECTORY_QUERY_FIELDS if issubclass(model, schemas.TrajectoryIn) else QUERY_FIELDS


def _query(request: Request, model: type[BaseModel], own: tuple[str, ...] = ()) -> dict[str, Any]:
    """The query parameters of a POST endpoint that fill request fields; one it does not take (its
    ``own``, e.g. the export's ``format``, are read by the route), or one left empty, is refused (as
    an unknown JSON field is) rather than silently ignored."""
    q = request.query_params
    if not q:
        return {}
    names = _query_names(model)
    errors = [
        FieldError(k, f"not a query parameter of this endpoint (it takes {', '.join(names + own)})")
        for k in q if k not in names and k not in own
    ]
    errors += [FieldError(k, "empty value") for k in names if k in q and not q[k]]
    out: dict[str, Any] = {}
    for k in names:
        if q.get(k):
            try:  # the body's numbers are strict JSON numbers: a query's text is converted here
                out[k] = _QUERY_NUMBERS[k](q[k]) if k in _QUERY_NUMBERS else q[k]
            except ValueError:
                errors.append(FieldError(k, f"must be a number, got {q[k]!r}"))
    if errors:
        raise InvalidInput(f"{len(errors)} fault(s) in the query parameters", errors)
    return out


_QUERY_NUMBERS: dict[str, Callable[[str], Any]] = {"frame_rate": float, "fps": float, "size": int}


def _merge_query(obj: M, query: dict[str, Any]) -> M:
    """Query parameters fill the fields a JSON body leaves unset (validated like body fields)."""
    missing = {k: v for k, v in query.items() if k not in obj.model_fields_set}
    if not missing:
        return obj
    try:
        return type(obj).model_validate({**missing, **obj.model_dump(exclude_unset=True)})
    except ValidationError as exc:
        raise validation_error(exc.errors(include_url=False, include_context=False)) from None


async def read_utterance(request: Request, model: type[M], limit: int, own_query: tuple[str, ...] = ()
                         ) -> tuple[M, bytes | None]:
    """The request model from a JSON body, a raw label body, or (render) multipart, with the query
    parameters; plus the uploaded audio bytes of a multipart body. Parsed here rather than by
    FastAPI's parameter machinery, which cost about as much as a no-op request."""
    mtype = _media_type(request)
    query = _query(request, model, own_query)
    label_types = label_formats.by_media_type()
    if mtype in ("application/json", "") or mtype.endswith("+json") and mtype not in label_types:
        return _merge_query(parse_json_model(model, await read_body(request, limit)), query), None
    if mtype in label_types:
        return _raw_labels_model(
            model, label_types[mtype].name, await read_body(request, limit), query, _charset(request)
        ), None
    if mtype == "multipart/form-data" and model is schemas.RenderIn:
        # two files at most: curl -F request=@req.json sends the request part as a file too
        form = await request.form(max_files=2, max_fields=4, max_part_size=limit)
        try:
            raw = form.get("request")
            if raw is None:
                raise InvalidInput(
                    "the multipart body lacks its 'request' part",
                    [FieldError("request", "required: the JSON render request")],
                )
            text = raw if isinstance(raw, str) else (await raw.read()).decode("utf-8", "replace")
            obj = _merge_query(parse_json_model(model, text, "request"), query)
            audio = form.get("audio")
            data: bytes | None = None
            if audio is not None:
                data = audio.encode() if isinstance(audio, str) else await audio.read()
            return obj, data
        finally:
            await form.close()
    accepted = ["application/json", *label_types]
    if model is schemas.RenderIn:
        accepted.append("multipart/form-data")
    raise UnsupportedMediaType(
        f"content type {mtype!r} is not accepted here",
        [FieldError("content-type", f"one of {', '.join(accepted)}")],
    )


async def read_request(
    request: Request, model: type[schemas.TrajectoryIn] | type[schemas.BoundaryIn], limit: int,
    own_query: tuple[str, ...] = (),
) -> core.TrajectoryRequest | core.BoundaryRequest:
    """The domain request of a trajectory or boundary call: a JSON body without query parameters
    through :func:`schemas.fast_request` (msgspec) when it has the usual form, else pydantic, as
    :func:`read_utterance` does for every other body."""
    if not request.scope.get("query_string") and _media_type(request) == "application/json":
        body = await read_body(request, limit)
        fast = schemas.fast_request(model, body)
        return fast if fast is not None else parse_json_model(model, body).to_domain()
    obj, _ = await read_utterance(request, model, limit, own_query)
    return obj.to_domain()


#: trajectory values encoded on the event loop (about 1 ms of formatting); larger answers in a thread
_INLINE_VALUES = 100_000

#: the Accept headers clients usually send, answered without parsing
_JSON_ACCEPTS = frozenset(("*/*", "application/json"))


def wants_csv(request: Request) -> bool:
    """Content negotiation for trajectories: JSON unless ``text/csv`` is preferred."""
    accept = request.headers.get("accept")
    if not accept or accept in _JSON_ACCEPTS:
        return False
    best: tuple[float, str] | None = None
    for part in accept.split(","):
        bits = [b.strip() for b in part.split(";")]
        mt = bits[0].lower()
        q = 1.0
        for b in bits[1:]:
            if b.startswith("q="):
                try:
                    q = float(b[2:])
                except ValueError:
                    q = 0.0
        if mt in ("text/csv", "application/json", "*/*", "application/*", "text/*") and q > 0:
            if best is None or q > best[0]:
                best = (q, mt)
    if best is None:
        raise NotAcceptable(
            "trajectories are available as application/json or text/csv",
            [FieldError("accept", "application/json or text/csv")],
        )
    return best[1] in ("text/csv", "text/*")


def trajectory_csv(t: core.Trajectory) -> bytes:
    """Header ``time,<parameters...>``, one row per frame, every number with 5 decimals as in the
    JSON (the same compiled formatter); for ``azure`` (no columns) the viseme events instead:
    header ``viseme_id,offset,audio_offset_ticks``, one row per event (as the Python client's
    ``Trajectories.to_csv``)."""
    if targets.get(t.target).events:
        rows = [f"{e.viseme_id},{e.offset:.6f},{e.audio_offset_ticks}\n" for e in t.events]
        return ("viseme_id,offset,audio_offset_ticks\n" + "".join(rows)).encode()
    head = ("time," + ",".join(t.parameters) + "\n").encode()
    n = t.frames.shape[0]
    if n == 0:
        return head
    times = t.start + np.arange(n) / t.frame_rate
    body = frames_json(np.column_stack([times, t.frames]))  # [[t,a,...],[t,a,...]]: no other brackets
    return head + body[2:-2].replace(b"],[", b"\n") + b"\n"


def frames_json(frames: np.ndarray) -> bytes:
    """``frames`` (T, D) as a JSON array of rows, each number with 5 decimals (``-0.20457``), written
    by a compiled formatter (:func:`lipsync.control.kernels.fixed_json`): Python's float repr was
    most of the cost of a trajectory response (docs/service.md)."""
    out = load_kernels().fixed_json(np.ascontiguousarray(frames, dtype=np.float64), 5)
    if len(out):
        return out.tobytes()
    if not np.all(np.isfinite(frames)):
        raise ValueError("non-finite trajectory values")
    # beyond the formatter's integers; never an articulator
    return json.dumps(np.round(frames, 5).tolist(), separators=(",", ":")).encode()


@functools.lru_cache(maxsize=256)
def _trajectory_head(speaker: str, system: str, frame_rate: float, parameters: tuple[str, ...], start: float,
                     target: str) -> bytes:
    """The JSON of a trajectory up to its ``events``, without the closing brace (the same few heads
    come back on every request)."""
    head = {"speaker": speaker, "system": system, "frame_rate": frame_rate, "parameters": list(parameters),
            "start": start, "target": target}
    return json.dumps(head, separators=(",", ":"))[:-1].encode()


def trajectory_json(t: core.Trajectory) -> bytes:
    head = _trajectory_head(t.speaker, t.system, t.frame_rate, tuple(t.parameters), t.start, t.target)
    events = json.dumps(avatars.events_json(t.events), separators=(",", ":")).encode() if t.events else b"[]"
    frames = t.memo.get("frames_json")
    if frames is None:
        frames = t.memo["frames_json"] = frames_json(t.frames)
    return b"".join((head, b',"events":', events, b',"frames":', frames, b"}"))  # one copy of the frames


def _json(obj: Any, status: int = 200) -> Response:
    return Response(
        json.dumps(obj, separators=(",", ":")).encode(), status_code=status, media_type="application/json"
    )


# ---------------------------------------------------------------------------------------------------
# OpenAPI documentation of the bodies that handlers parse themselves

_ERRORS = {
    400: "unparsable labels or JSON",
    401: "missing or wrong bearer token",
    404: "unknown speaker",
    406: "not acceptable",
    413: "body over the size limit",
    415: "unsupported content type",
    422: "invalid input: unknown phones, bad segments, limits, render options, bad audio",
    501: "not offered by this server (rendering with no render workers): do not retry",
    503: "overloaded (Retry-After) or not ready",
    504: "time limit exceeded",
}


def _error_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    return {
        c: {
            "description": _ERRORS[c],
            "model": schemas.Problem,
            "content": {PROBLEM: {"schema": {"$ref": "#/components/schemas/Problem"}}},
        }
        for c in codes
    }


def _raw_label_examples() -> dict[str, str]:
    """Canonical media type -> sample body of every registered label format (lipsync.labels.registry)."""
    return {f.media_types[0]: f.example for f in label_formats.formats()}


def _choices(names: Sequence[str]) -> str:
    """``a, b, c or d``."""
    return " or ".join([", ".join(names[:-1]), names[-1]]) if len(names) > 1 else "".join(names)


_QUERY_DOC: dict[str, tuple[dict[str, Any], str]] = {
    "speaker": ({"type": "string"}, "speaker id"),
    "system": ({"type": "string", "enum": list(control_systems.names())}, "trajectory formation system"),
    "phone_set": ({"type": "string"}, "phone set of the symbols"),
    "frame_rate": ({"type": "number"}, "output frame rate (Hz)"),
    "target": ({"type": "string", "enum": list(targets.names())}, "output: " + _choices(
        [f"{n} (default)" if n == targets.DEFAULT else n for n in targets.names()])),
    "size": ({"type": "integer"}, "frame side in pixels, 256-1080"),
    "fps": ({"type": "number"}, "video frame rate: 25, 30, 50 or 60"),
}


def _query_doc(names: tuple[str, ...]) -> list[dict[str, Any]]:
    return [
        {
            "name": n,
            "in": "query",
            "required": False,
            "schema": _QUERY_DOC[n][0],
            "description": f"{_QUERY_DOC[n][1]} (raw label bodies; fills an unset JSON field)",
        }
        for n in names
    ]


def _request_body(schema_name: str, multipart: bool = False, target: bool = False) -> dict[str, Any]:
    content: dict[str, Any] = {
        "application/json": {"schema": {"$ref": f"#/components/schemas/{schema_name}"}}
    }
    for ct, ex in _raw_label_examples().items():
        content[ct] = {"schema": {"type": "string"}, "example": ex}
    if multipart:
        content["multipart/form-data"] = {
            "schema": {
                "type": "object",
                "required": ["request"],
                "properties": {
                    "request": {"type": "string", "description": "the RenderRequest as JSON"},
                    "audio": {"type": "string", "format": "binary", "description": "PCM WAV to mux"},
                },
            }
        }
    names = RENDER_QUERY_FIELDS if multipart else TRAJECTORY_QUERY_FIELDS if target else QUERY_FIELDS
    return {"parameters": _query_doc(names), "requestBody": {"required": True, "content": content}}


# ---------------------------------------------------------------------------------------------------
# the app


def create_app(source: core.LipsyncService | Settings | None = None) -> FastAPI:
    if isinstance(source, Settings):
        service: core.LipsyncService | None = core.LipsyncService(source)
    else:
        service = source
    settings = service.settings if service is not None else (Settings())
    executor = ThreadPoolExecutor(max_workers=8, thread_name_prefix="lipsync-rest")
    keys = [k.encode() for k in settings.api_keys]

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
    app.add_middleware(
        LimitsAndMetrics, service_ref=lambda: app.state.service, max_body=settings.max_body_bytes,
        routes=lambda: app.routes,
    )
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["GET", "POST"],
            allow_headers=["*"],
            # what a browser client needs to read: when to retry, how to authenticate, the file name
            expose_headers=["Retry-After", "WWW-Authenticate", "Content-Disposition"],
        )

    @app.exception_handler(LipsyncError)
    async def _lipsync_error(request: Request, exc: LipsyncError) -> JSONResponse:
        return problem_response(exc)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        return problem_response(validation_error(list(exc.errors())))

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        titles = {404: "Not found", 405: "Method not allowed", 400: "Bad request", 413: "Payload too large"}
        # the part of the request at fault: the path, the method, or (multipart parser) the body
        where = {404: "path", 405: "method"}.get(exc.status_code, "body")
        resp = _http_problem(exc.status_code, titles.get(exc.status_code, "HTTP error"), str(exc.detail),
                             [FieldError(where, str(exc.detail))])
        if exc.headers:
            resp.headers.update(exc.headers)
        return resp

    @app.exception_handler(Exception)
    async def _internal(request: Request, exc: Exception) -> JSONResponse:
        log.exception("internal error on %s %s", request.method, request.url.path)
        return _http_problem(500, "Internal error", "the server failed to answer; the fault is logged")

    def _service() -> core.LipsyncService:
        s: core.LipsyncService | None = app.state.service
        if s is None:
            raise Unavailable("no clone is loaded")
        return s

    def _auth(request: Request) -> None:
        if not keys:
            return
        header = request.headers.get("authorization", "")
        scheme, _, token = header.partition(" ")
        if scheme.lower() != "bearer" or not any(
            hmac.compare_digest(token.strip().encode(), k) for k in keys
        ):
            raise Unauthenticated(
                "a valid bearer token is required",
                [FieldError("authorization", "expected 'Bearer <api key>'")],
            )

    async def _limited(fn: Callable[..., T], *args: Any) -> T:
        """Run ``fn`` off the event loop under the request time limit."""
        loop = asyncio.get_running_loop()
        limit = settings.request_timeout
        t0 = time.perf_counter()  # not loop.time(): uvloop's clock moves in whole milliseconds
        fut: Awaitable[T] = loop.run_in_executor(executor, functools.partial(fn, *args))
        try:
            result = await asyncio.wait_for(fut, limit)
        except (TimeoutError, asyncio.TimeoutError):
            raise DeadlineExceeded(f"the request took longer than {limit} s") from None
        # The worker holds the GIL for most of its work, so the timer may only fire once it is done.
        if time.perf_counter() - t0 > limit:
            raise DeadlineExceeded(f"the request took longer than {limit} s")
        return result

    async def _run(fn: Callable[[Any], T], req: core.Utterance) -> T:
        """Small requests (the usual case: a sentence, a few ms of work) run on the event loop, which
        saves a thread hop and GIL hand-offs per request; large ones run off the loop under the time
        limit."""
        small = (req.phones is not None and len(req.phones) <= 500) or (
            req.labels is not None and len(req.labels.text) <= 32 * 1024
        )
        if small:
            p = _service().prepare(req)
            if p.duration <= settings.inline_max_duration:
                return fn(p)
            return await _limited(fn, p)
        return await _limited(fn, req)

    @app.post(
        "/v1/trajectories",
        tags=["v1"],
        summary="Articulatory trajectories for timed phones",
        response_model=None,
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
            **_error_responses(400, 401, 404, 406, 413, 415, 422, 503, 504),
        },
        openapi_extra=_request_body("TrajectoryIn", target=True),
    )
    async def trajectories(request: Request) -> Response:
        _auth(request)
        service = _service()
        csv = wants_csv(request)
        req = await read_request(request, schemas.TrajectoryIn, settings.max_body_bytes)
        t = await _run(service.trajectories, req)
        encode = trajectory_csv if csv else trajectory_json
        # a long utterance at a high rate (up to tens of MB) is encoded off the event loop, which
        # keeps answering the other requests meanwhile
        body = encode(t) if t.frames.size <= _INLINE_VALUES else await _limited(encode, t)
        return Response(body, media_type="text/csv" if csv else "application/json")

    @app.post(
        "/v1/boundaries",
        tags=["v1"],
        summary="Acoustic and predicted gestural boundaries per phone",
        response_model=None,
        responses={
            200: {"model": schemas.BoundariesOut},
            **_error_responses(400, 401, 404, 413, 415, 422, 503, 504),
        },
        openapi_extra=_request_body("BoundaryIn"),
    )
    async def boundaries(request: Request) -> Response:
        _auth(request)
        service = _service()
        req = await read_request(request, schemas.BoundaryIn, settings.max_body_bytes)
        b = await _run(service.boundaries, req)
        return _json(
            {
                "speaker": b.speaker,
                "system": b.system,
                "phones": [
                    {  # full doubles, as over gRPC (the clients' Boundaries compare equal)
                        "phone": p.phone,
                        "start": p.start,
                        "end": p.end,
                        "gesture_start": p.gesture_start,
                        "gesture_end": p.gesture_end,
                        "lag": p.lag,
                    }
                    for p in b.phones
                ],
            }
        )

    @app.post(
        "/v1/render",
        tags=["v1"],
        summary="Talking-face MP4",
        response_class=Response,
        responses={
            200: {
                "description": "the video",
                "content": {"video/mp4": {"schema": {"type": "string", "format": "binary"}}},
            },
            **_error_responses(400, 401, 404, 413, 415, 422, 501, 503, 504),
        },
        openapi_extra=_request_body("RenderIn", multipart=True),
    )
    async def render(request: Request) -> Response:
        _auth(request)
        service = _service()
        body, audio = await read_utterance(request, schemas.RenderIn, settings.max_body_bytes)
        req = body.to_domain(audio)
        result = await service.render_async(req, executor)
        return Response(
            result.mp4,
            media_type="video/mp4",
            headers={"Content-Disposition": 'inline; filename="lipsync.mp4"'},
        )

    @app.get(
        "/v1/speakers", tags=["v1"], response_model=schemas.SpeakersOut, responses=_error_responses(401, 503)
    )
    async def speakers(request: Request) -> schemas.SpeakersOut:
        _auth(request)
        service = _service()
        return schemas.SpeakersOut(
            default=service.default_speaker,
            speakers=[schemas.SpeakerOut.from_domain(s) for s in service.speakers()],
        )

    @app.get(
        "/v1/speakers/{speaker_id}",
        tags=["v1"],
        response_model=schemas.SpeakerOut,
        responses=_error_responses(401, 404, 503),
    )
    async def speaker(request: Request, speaker_id: str) -> schemas.SpeakerOut:
        _auth(request)
        return schemas.SpeakerOut.from_domain(_service().speaker(speaker_id))

    @app.get(
        "/v1/noop",
        tags=["ops"],
        summary="Does nothing: the stack's ceiling for benchmarks",
        response_model=schemas.Health,
        responses=_error_responses(401),
    )
    async def noop(request: Request) -> Response:
        _auth(request)
        return _json({"status": "ok"})

    @app.get("/healthz", tags=["ops"], response_model=schemas.Health)
    async def healthz() -> Response:
        return _json({"status": "ok"})

    @app.get(
        "/readyz",
        tags=["ops"],
        response_model=schemas.Ready,
        responses={503: {"model": schemas.Ready, "description": "not ready"}},
    )
    async def readyz() -> Response:
        s: core.LipsyncService | None = app.state.service
        if s is None:
            return _json({"ready": False, "speakers": [], "renderer": "disabled"}, 503)
        r = s.readiness()
        return _json(r, 200 if r["ready"] else 503)

    @app.get(
        "/metrics",
        tags=["ops"],
        summary="Prometheus metrics",
        responses={200: {"content": {"text/plain": {"schema": {"type": "string"}}}}},
    )
    async def metrics() -> Response:
        from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

        s: core.LipsyncService | None = app.state.service
        data = generate_latest(s.metrics.registry) if s is not None else b""
        return Response(data, media_type=CONTENT_TYPE_LATEST)

    # live stream and glTF export (docs/avatars.md)
    avatars.add_routes(
        app, service_ref=_service, auth=_auth, limited=_limited, settings=settings, executor=executor
    )

    # request models that only openapi_extra references must still be components
    base_openapi = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = base_openapi()
            comps = schema.setdefault("components", {}).setdefault("schemas", {})
            for model in (schemas.TrajectoryIn, schemas.BoundaryIn, schemas.RenderIn, schemas.Problem):
                _add_component(comps, model)
            _problems_only(schema)
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
    return app


def _add_component(comps: dict[str, Any], model: type[BaseModel]) -> None:
    js = model.model_json_schema(ref_template="#/components/schemas/{model}", mode="validation")
    for name, sub in js.pop("$defs", {}).items():
        comps.setdefault(name, sub)
    comps.setdefault(model.__name__, js)


def openapi_document() -> dict[str, Any]:
    """The generated schema of the default app (what ``openapi.yaml`` must equal)."""
    return create_app(None).openapi()


def _problems_only(schema: dict[str, Any]) -> None:
    """Error responses are problem+json only: drop the application/json twin FastAPI adds for a
    response model, and its default 422 (HTTPValidationError), which our handler never sends."""
    problem = {"$ref": "#/components/schemas/Problem"}
    for ops in schema.get("paths", {}).values():
        for op in ops.values():
            for code, resp in op.get("responses", {}).items():
                refs = {c.get("schema", {}).get("$ref", "") for c in resp.get("content", {}).values()}
                if not str(code).startswith(("4", "5")) or any(r.endswith("/Ready") for r in refs):
                    continue
                resp["content"] = {PROBLEM: {"schema": problem}}
                if code == "422" and resp.get("description") == "Validation Error":
                    resp["description"] = "invalid input"
    comps = schema.get("components", {}).get("schemas", {})
    comps.pop("HTTPValidationError", None)
    comps.pop("ValidationError", None)
