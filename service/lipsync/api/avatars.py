"""Wire side of the avatar outputs (docs/avatars.md): the live trajectory stream over HTTP
(server-sent events or JSON lines, full duplex) and gRPC (bidirectional), and the glTF export.
Handlers convert wire <-> :mod:`lipsync.core` / :mod:`lipsync.streaming` objects only; the REST
routes are added to the app of :func:`lipsync.api.rest.create_app` by :func:`add_routes`.

HTTP stream protocol (``POST /v1/trajectories/stream``). The request body is JSON lines
(``application/x-ndjson``), sent as the TTS front end produces phones: the first line holds the
options (``speaker system phone_set frame_rate target lookahead_s``, and optionally ``phones``),
each further line either ``{"phones": [...]}`` or one phone object, and ``{"end": true}`` (or the end
of the body) ends the utterance. An ``application/json`` body (one object with options and every
phone) is accepted too. The response (``text/event-stream`` when the ``Accept`` header asks for it,
else ``application/x-ndjson``) starts with a ``header`` message, then one ``frames`` message per
batch of fixed frames (``first_frame``, ``times`` s on the audio clock, ``frames``, Azure ``events``,
``final``), or an ``error`` message (``problem``: RFC 7807) after which the stream ends.
"""

from __future__ import annotations

import asyncio
import json
import logging
from collections.abc import AsyncIterator, Awaitable, Callable, Iterable, Iterator
from typing import Any, TypeVar

from fastapi import Request
from fastapi.responses import Response, StreamingResponse
from starlette.requests import ClientDisconnect

from ..control import systems as control_systems
from ..errors import DeadlineExceeded, FieldError, InvalidInput, LipsyncError, NotAcceptable, PayloadTooLarge
from ..rigs import registry as targets
from . import schemas

log = logging.getLogger("lipsync.api.avatars")
T = TypeVar("T")

STREAM_MEDIA_TYPES = ("application/x-ndjson", "text/event-stream")

_NDJSON_EXAMPLE = (
    '{"speaker":"jd3","target":"arkit","frame_rate":60}\n'
    '{"phones":[{"phone":"pau","start":0,"end":0.22}]}\n'
    '{"phone":"dh","start":0.22,"end":0.257}\n{"end":true}\n'
)

_PHONE_SCHEMA = {
    "type": "object",
    "required": ["phone"],
    "properties": {
        "phone": {"type": "string"},
        "start": {"type": "number"},
        "end": {"type": "number"},
        "duration": {"type": "number"},
    },
}

#: The options line (or the whole body as one JSON object).
_STREAM_BODY_SCHEMA = {
    "type": "object",
    "properties": {
        "speaker": {"type": "string"},
        "system": {"type": "string", "enum": list(control_systems.streaming_names())},
        "phone_set": {"type": "string"},
        "frame_rate": {"type": "number"},
        "target": {"type": "string", "enum": list(targets.streaming_names())},
        "lookahead_s": {"type": "number"},
        "phones": {"type": "array", "items": _PHONE_SCHEMA},
        "end": {"type": "boolean"},
    },
}

_STREAM_BODY_EXAMPLE = {
    "target": "oculus",
    "frame_rate": 60,
    "phones": [
        {"phone": "pau", "start": 0.0, "end": 0.22},
        {"phone": "dh", "start": 0.22, "end": 0.257},
        {"phone": "ah", "start": 0.257, "end": 0.33},
        {"phone": "pau", "start": 0.33, "end": 0.5},
    ],
}

_FORMAT_PARAM = {
    "name": "format",
    "in": "query",
    "required": False,
    "schema": {"type": "string", "enum": ["gltf"], "default": "gltf"},
    "description": "gltf: binary glTF 2.0 (.glb)",
}


def _export_doc(body_doc: dict[str, Any]) -> dict[str, Any]:
    """The trajectory request's OpenAPI body and query parameters, plus ``format``."""
    return {**body_doc, "parameters": [*body_doc.get("parameters", []), _FORMAT_PARAM]}


# ---------------------------------------------------------------------------------------------------
# domain -> wire (shared by REST and gRPC)


def events_json(events: Iterable[Any]) -> list[dict[str, Any]]:
    return [
        {"viseme_id": e.viseme_id, "offset": e.offset, "audio_offset_ticks": e.audio_offset_ticks}
        for e in events
    ]


def events_pb(events: Iterable[Any], pb: Any) -> list[Any]:
    """Viseme events as ``lipsync.v1.VisemeEvent`` messages of the generated module ``pb``."""
    return [pb.VisemeEvent(viseme_id=e.viseme_id, offset=e.offset, audio_offset_ticks=e.audio_offset_ticks)
            for e in events]


def header_json(live: Any) -> dict[str, Any]:
    s = live.session
    return {
        "type": "header",
        "speaker": live.speaker,
        "system": live.system,
        "target": s.target,
        "frame_rate": s.fps,
        "names": live.names,
        "start": 0.0,
        "lookahead_s": s.engine.lookahead_s,
        "lookahead_phones": s.engine.lookahead_phones,
    }


def chunk_json(chunk: Any) -> dict[str, Any]:
    out = chunk.output
    return {
        "type": "frames",
        "first_frame": chunk.first_frame,
        "times": out.times.round(6).tolist(),
        "frames": out.frames.round(5).tolist(),
        "events": events_json(out.events),
        "final": chunk.final,
    }


def phone_specs(items: Any, offset: int = 0) -> list[Any]:
    """``core.PhoneSpec`` list of JSON phone objects (``phone`` + ``start``/``end`` or ``duration``)."""
    from ..core import PhoneSpec

    if isinstance(items, dict):
        items = [items]
    if not isinstance(items, list):
        raise InvalidInput("phones must be a list of phone objects", [FieldError("phones", "not a list")])
    out: list[Any] = []
    errors: list[FieldError] = []
    for i, p in enumerate(items):
        where = f"phones/{offset + i}"
        if not isinstance(p, dict) or not isinstance(p.get("phone"), str):
            errors.append(FieldError(f"{where}/phone", "each phone is an object with a string 'phone'"))
            continue
        extra = set(p) - {"phone", "start", "end", "duration"}
        if extra:
            errors.append(FieldError(where, f"unknown field(s) {sorted(extra)}"))
            continue
        nums = {k: p.get(k) for k in ("start", "end", "duration")}
        # strict JSON numbers, as offline requests: true is no time
        bad = [k for k, v in nums.items()
               if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)))]
        if bad:
            errors.append(FieldError(f"{where}/{bad[0]}", "must be a number"))
            continue
        out.append(PhoneSpec(p["phone"], start=nums["start"], end=nums["end"], duration=nums["duration"]))
    if errors:
        raise InvalidInput(f"{len(errors)} fault(s) in the streamed phones", errors)
    return out


_OPTION_KEYS = ("speaker", "system", "phone_set", "frame_rate", "target", "lookahead_s")


def stream_options(obj: Any) -> Any:
    """:class:`lipsync.streaming.StreamOptions` of the first message (a JSON object)."""
    from ..streaming import StreamOptions

    if not isinstance(obj, dict):
        raise InvalidInput(
            "the first line must be a JSON object of options", [FieldError("body", "not an object")]
        )
    extra = set(obj) - set(_OPTION_KEYS) - {"phones", "end"}
    if extra:
        raise InvalidInput("unknown option(s)", [FieldError(k, "unknown field") for k in sorted(extra)])
    for k in ("speaker", "system", "phone_set", "target"):
        if obj.get(k) is not None and not isinstance(obj[k], str):
            raise InvalidInput(f"{k} must be a string", [FieldError(k, "must be a string")])
        if obj.get(k) == "" and k in ("speaker", "phone_set"):  # as offline: "" is no default
            raise InvalidInput(f"{k} is empty", [FieldError(k, "a non-empty string, or leave it out")])
    for k in ("frame_rate", "lookahead_s"):
        v = obj.get(k)
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))):
            raise InvalidInput(f"{k} must be a number", [FieldError(k, "must be a number")])
    return StreamOptions(
        speaker=obj.get("speaker"),
        system=obj.get("system") or "phmm",
        phone_set=obj.get("phone_set"),
        frame_rate=obj.get("frame_rate"),
        target=obj.get("target") or "parameters",
        lookahead_s=obj.get("lookahead_s"),
    )


# ---------------------------------------------------------------------------------------------------
# REST


async def json_lines(chunks: AsyncIterator[bytes], limit: int) -> AsyncIterator[Any]:
    """Parsed JSON objects of a JSON-lines byte stream (blank lines skipped), as they arrive;
    :class:`PayloadTooLarge` past ``limit`` bytes, :class:`InvalidInput` naming the bad line."""
    buf = b""
    size = 0
    line_no = 0
    async for chunk in chunks:
        size += len(chunk)
        if size > limit:
            raise PayloadTooLarge(
                f"the stream exceeds the limit of {limit} bytes",
                [FieldError("body", f"at most {limit} bytes")],
            )
        buf += chunk
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            line_no += 1
            if line.strip():
                yield _parse_line(line, line_no)
    if buf.strip():
        yield _parse_line(buf, line_no + 1)


def _parse_line(line: bytes, line_no: int) -> Any:
    try:
        return json.loads(line)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InvalidInput(f"line {line_no} is not JSON", [FieldError("body", str(exc), line_no)]) from None


async def _no_lines() -> AsyncIterator[Any]:
    return
    yield  # an async generator with nothing in it


#: what a line after the first may hold: phones, one phone, or the end
_LATER_KEYS = frozenset(("phones", "phone", "start", "end", "duration"))


def _check_later_line(obj: Any) -> None:
    """A line after the first: ``{"phones": [...]}``, one phone object, or ``{"end": true}``;
    anything else (options again, unknown keys) is a fault, not silently ignored."""
    if not isinstance(obj, dict):
        raise InvalidInput("each line must be a JSON object", [FieldError("body", "not an object")])
    extra = sorted(set(obj) - _LATER_KEYS)
    if not extra and "phone" not in obj and (set(obj) & {"start", "duration"}
                                             or ("end" in obj and obj["end"] is not True)):
        raise InvalidInput("a phone's times without its phone",
                           [FieldError("phone", "required with start, end or duration")])
    if extra:
        where = "options go in the first line only" if set(extra) & set(_OPTION_KEYS) else "unknown field"
        raise InvalidInput(f"unexpected field(s) {extra} after the first line",
                           [FieldError(k, where) for k in extra])


def _sse(obj: dict[str, Any]) -> bytes:
    return f"event: {obj['type']}\ndata: {json.dumps(obj, separators=(',', ':'))}\n\n".encode()


def _ndjson(obj: dict[str, Any]) -> bytes:
    return json.dumps(obj, separators=(",", ":")).encode() + b"\n"


def wants_sse(accept: str | None) -> bool:
    return bool(accept) and "text/event-stream" in str(accept).lower()


def add_routes(
    app: Any,
    *,
    service_ref: Callable[[], Any],
    auth: Callable[[Any], None],
    limited: Callable[..., Awaitable[Any]],
    settings: Any,
    executor: Any,
) -> None:
    """Add ``POST /v1/trajectories/stream`` and ``POST /v1/export`` to a FastAPI ``app``;
    ``service_ref()`` gives the service (or raises), ``auth(request)`` checks the token,
    ``limited(fn, *args)`` runs ``fn`` off the loop under the request time limit."""
    # (fastapi resolves the handlers' annotations in this module's globals: Request, schemas...)
    from . import rest

    class DuplexStreamingResponse(StreamingResponse):
        """A streaming response that does not consume the request while it streams (Starlette's
        disconnect listener would swallow the body chunks the handler is still reading)."""

        async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
            await self.stream_response(send)

    @app.post(
        "/v1/trajectories/stream",
        tags=["v1"],
        summary="Live trajectories: phones in as they are produced, frames out as soon as fixed",
        response_class=Response,
        responses={
            200: {
                "description": "header, frames and error messages",
                "content": {mt: {"schema": {"type": "string"}} for mt in STREAM_MEDIA_TYPES},
            },
            **rest._error_responses(400, 401, 404, 413, 415, 422, 503, 504),
        },
        description=(
            "Send the body as JSON lines (`application/x-ndjson`, chunked) while the TTS produces "
            'phones; the first line holds the options, each further line `{"phones": [...]}` or one '
            'phone, and `{"end": true}` ends. Example body:\n\n```\n' + _NDJSON_EXAMPLE + "```\n\n"
            "A single `application/json` object (options and every phone) is accepted too. The "
            "response streams `header`, `frames` and `error` messages as server-sent events "
            "(`Accept: text/event-stream`) or JSON lines. See docs/avatars.md."
        ),
        openapi_extra={
            "requestBody": {
                "required": True,
                "content": {
                    "application/json": {"schema": _STREAM_BODY_SCHEMA, "example": _STREAM_BODY_EXAMPLE}
                },
            }
        },
    )
    async def trajectories_stream(request: Request) -> Response:
        auth(request)
        service = service_ref()
        sse = wants_sse(request.headers.get("accept"))
        mtype = request.headers.get("content-type", "application/x-ndjson").split(";")[0].strip().lower()
        if mtype not in ("application/x-ndjson", "application/json", "application/jsonl", ""):
            from ..errors import UnsupportedMediaType

            raise UnsupportedMediaType(
                f"content type {mtype!r} is not accepted here",
                [FieldError("content-type", "application/x-ndjson or application/json")],
            )
        loop = asyncio.get_running_loop()
        idle, limit = settings.stream_idle_timeout, settings.stream_timeout
        deadline = loop.time() + limit

        async def within_limits(awaitable: Awaitable[T]) -> T:
            """``awaitable`` (the next piece of the request body) within the idle limit and the
            stream's time limit (a client that opens a stream and sends nothing holds no connection
            for ever); raised before the response starts, a fault is a plain 504 problem."""
            wait = min(idle, deadline - loop.time())
            try:
                if wait <= 0:
                    raise TimeoutError
                return await asyncio.wait_for(awaitable, wait)
            except (TimeoutError, asyncio.TimeoutError):
                if loop.time() >= deadline:
                    raise DeadlineExceeded(f"the stream took longer than {limit} s",
                                           [FieldError("body", f"a live stream lasts at most {limit} s")]
                                           ) from None
                raise DeadlineExceeded(f"no new line for {idle} s",
                                       [FieldError("body", f"send a line at least every {idle} s")]) from None

        async def next_line() -> Any:
            """The next line of the body, ``None`` at its end."""
            try:
                return await within_limits(lines.__anext__())
            except StopAsyncIteration:
                return None

        if mtype == "application/json":
            # one JSON object with options and every phone (pretty-printed too, so not split in lines)
            whole = await within_limits(rest.read_body(request, settings.max_body_bytes))
            if not whole.strip():
                raise InvalidInput("the body is empty", [FieldError("body", "a JSON object of options")])
            lines = _no_lines()
            first = _parse_line(whole, 1)
        else:
            lines = json_lines(request.stream(), settings.max_body_bytes)
            first = await next_line()
            if first is None:
                raise InvalidInput("the stream is empty",
                                   [FieldError("body", "the first line holds the options")])
        opts = stream_options(first)
        live = await limited(service.open_stream, opts)
        first_phones = phone_specs(first["phones"]) if first.get("phones") is not None else []
        pending = await limited(live.feed, first_phones) if first_phones else None
        ended = first.get("end") is True or mtype == "application/json"
        encode = _sse if sse else _ndjson

        async def body() -> AsyncIterator[bytes]:
            yield encode(header_json(live))
            try:
                if pending is not None and (len(pending) or pending.output.events):
                    yield encode(chunk_json(pending))
                n = len(first_phones)
                while not ended:
                    obj = await next_line()
                    if obj is None:
                        break
                    _check_later_line(obj)
                    if "phones" in obj or "phone" in obj:
                        specs = phone_specs(obj.get("phones", obj if "phone" in obj else []), n)
                        n += len(specs)
                        chunk = await loop.run_in_executor(executor, live.feed, specs)
                        if len(chunk) or chunk.output.events:
                            yield encode(chunk_json(chunk))
                    # {"end": true} closes; a phone's own "end" is its time
                    if obj.get("end") is True and "phone" not in obj:
                        break
                yield encode(chunk_json(await loop.run_in_executor(executor, live.finish)))
            except LipsyncError as exc:
                yield encode({"type": "error", "problem": exc.problem()})
            except ClientDisconnect:  # the client left while sending phones: nothing to answer
                log.info("live stream: the client disconnected")

        return DuplexStreamingResponse(
            body(),
            media_type="text/event-stream" if sse else "application/x-ndjson",
            headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
        )

    @app.post(
        "/v1/export",
        tags=["v1"],
        summary="The clone's mesh, morph targets and the utterance's animation as binary glTF 2.0",
        response_class=Response,
        responses={
            200: {
                "description": "a .glb file",
                "content": {"model/gltf-binary": {"schema": {"type": "string", "format": "binary"}}},
            },
            **rest._error_responses(400, 401, 404, 406, 413, 415, 422, 503, 504),
        },
        openapi_extra=_export_doc(rest._request_body("TrajectoryIn")),
    )
    async def export(request: Request) -> Response:
        auth(request)
        service = service_ref()
        fmt = request.query_params.get("format", "gltf")
        if fmt.lower() not in ("gltf", "glb"):
            raise InvalidInput(f"unknown export format {fmt!r}", [FieldError("format", "must be gltf")])
        # The body as /v1/trajectories reads it (JSON or raw labels; query parameters fill it).
        accept = request.headers.get("accept")
        if accept and not any(a.split(";")[0].strip().lower() in ("*/*", "model/*", "model/gltf-binary",
                                                                  "application/octet-stream")
                              for a in accept.split(",")):
            raise NotAcceptable("the export is model/gltf-binary",
                                [FieldError("accept", "model/gltf-binary")])
        req = await rest.read_request(request, schemas.TrajectoryIn, settings.max_body_bytes, ("format",))
        if getattr(req, "target", "parameters") != "parameters":
            # the glTF animates the clone's own morph targets; a rig's weights have no mesh here
            raise InvalidInput("the export animates the clone's own parameters",
                               [FieldError("target", "must be parameters (the default) for /v1/export")])
        data = await limited(service.export_gltf, req)
        return Response(
            data,
            media_type="model/gltf-binary",
            headers={"Content-Disposition": 'attachment; filename="lipsync.glb"'},
        )


# ---------------------------------------------------------------------------------------------------
# gRPC


def grpc_stream_utterance(service: Any, requests: Iterable[Any], pb: Any) -> Iterator[Any]:
    """``StreamUtterance``: the first request carries ``options`` (and maybe phones), later ones
    phones only (``options`` again is refused), ``end`` (or the end of the request stream) finishes.
    Yields ``TrajectoryChunk``s, the first with the header fields."""
    from ..core import PhoneSpec
    from ..streaming import StreamOptions

    it = iter(requests)
    first = next(it, None)
    if first is None or not first.HasField("options"):
        raise InvalidInput(
            "the first message must carry the options", [FieldError("options", "required first")]
        )
    o = first.options
    live = service.open_stream(
        StreamOptions(
            speaker=o.speaker or None,
            system=o.system or "phmm",
            phone_set=o.phone_set or None,
            # unset: the clone's rate; a value (0 included) is checked by the core, as over REST
            frame_rate=o.frame_rate if o.HasField("frame_rate") else None,
            target=o.target or "parameters",
            lookahead_s=o.lookahead_s if o.HasField("lookahead_s") else None,
        )
    )
    sent_header = False

    def message(chunk: Any) -> Any:
        nonlocal sent_header
        out = chunk.output
        msg = pb.TrajectoryChunk(
            first_frame=chunk.first_frame,
            num_frames=out.frames.shape[0],
            values=out.frames.ravel().tolist(),
            last=chunk.final,
            times=out.times.tolist(),
            target=out.target,
            visemes=events_pb(out.events, pb),
        )
        if not sent_header:
            msg.speaker, msg.system = live.speaker, live.system
            msg.frame_rate, msg.start = live.session.fps, 0.0
            msg.parameters.extend(live.names)
            sent_header = True
        return msg

    def specs(phones: Iterable[Any]) -> list[Any]:
        # proto3 cannot tell an unset start/end from 0: with a duration, a nonzero one is "given",
        # which the live stream refuses as the unary calls do
        return [
            PhoneSpec(p.phone, start=p.start or None, end=p.end or None, duration=p.duration)
            if p.HasField("duration")
            else PhoneSpec(p.phone, start=p.start, end=p.end)
            for p in phones
        ]

    req = first
    while True:
        if len(req.phones):
            chunk = live.feed(specs(req.phones))
            if len(chunk) or chunk.output.events or not sent_header:
                yield message(chunk)
        if req.end:
            break
        req = next(it, None)
        if req is None:
            break
        if req.HasField("options"):
            raise InvalidInput(
                "options go in the first message only",
                [FieldError("options", "allowed in the first message only")],
            )
    yield message(live.finish())
