"""HTTP request bodies -> domain requests: a JSON body (the usual one through msgspec,
:func:`lipsync.api.schemas.fast_request`), a raw label body (its content type names the format, its
query parameters the other fields) or, for renders, multipart with the WAV; and content negotiation
of the answer (JSON or CSV). Parsed here rather than by FastAPI's parameter machinery, which cost
about as much as a no-op request.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

from fastapi import Request
from pydantic import BaseModel, ValidationError

from ...core import BoundaryRequest, TrajectoryRequest
from ...errors import FieldError, InvalidInput, LipsyncError, NotAcceptable, UnsupportedMediaType
from ...labels import registry as label_formats
from .. import schemas
from ..wire import read_limited, too_large
from .context import context
from .problems import validation_error

M = TypeVar("M", bound=schemas.UtteranceIn)


async def read_body(request: Request, limit: int) -> bytes:
    """The body; :class:`lipsync.errors.PayloadTooLarge` past ``limit`` bytes."""
    return await read_limited(request.stream(), limit)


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
QUERY_FIELDS = ("speaker", "system", "phone_set", "frame_rate", "language", "approximate")
TRAJECTORY_QUERY_FIELDS = (*QUERY_FIELDS, "target")
RENDER_QUERY_FIELDS = (*QUERY_FIELDS, "size", "fps", "avatar", "idle", "seed")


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
                what = "true or false" if k == "approximate" else "a number"
                errors.append(FieldError(k, f"must be {what}, got {q[k]!r}"))
    if errors:
        raise InvalidInput(f"{len(errors)} fault(s) in the query parameters", errors)
    return out


def _flag(text: str) -> bool:
    if text.lower() in ("true", "1", "yes", "on"):
        return True
    if text.lower() in ("false", "0", "no", "off"):
        return False
    raise ValueError(text)


_QUERY_NUMBERS: dict[str, Callable[[str], Any]] = {"frame_rate": float, "fps": float, "size": int,
                                                   "seed": int, "idle": _flag, "approximate": _flag}


def _merge_query(obj: M, query: dict[str, Any]) -> M:
    """Query parameters fill the fields a JSON body leaves unset (validated like body fields)."""
    missing = {k: v for k, v in query.items() if k not in obj.model_fields_set}
    if not missing:
        return obj
    try:
        return type(obj).model_validate({**missing, **obj.model_dump(exclude_unset=True)})
    except ValidationError as exc:
        raise validation_error(exc.errors(include_url=False, include_context=False)) from None


async def read_utterance(request: Request, model: type[M], limit: int, own_query: tuple[str, ...] = (),
                         text_limit: int | None = None) -> tuple[M, bytes | None, bytes | None]:
    """The request model from a JSON body, a raw label body, or (render) multipart, with the query
    parameters; plus the uploaded audio and avatar bytes of a multipart body. Parsed here rather
    than by FastAPI's parameter machinery, which cost about as much as a no-op request. ``limit``
    bounds the whole body, ``text_limit`` (default ``limit``) a body or part without media."""
    mtype = _media_type(request)
    media_limit, limit = limit, min(limit, text_limit or limit)
    query = _query(request, model, own_query)
    label_types = label_formats.by_media_type()
    if mtype in ("application/json", "") or mtype.endswith("+json") and mtype not in label_types:
        body = await read_body(request, limit)
        if len(body) > INLINE_PARSE_BYTES:
            obj = await context(request).limited(parse_json_model, model, body)
            return _merge_query(obj, query), None, None
        return _merge_query(parse_json_model(model, body), query), None, None
    if mtype in label_types:
        return _raw_labels_model(
            model, label_types[mtype].name, await read_body(request, limit), query, _charset(request)
        ), None, None
    if mtype == "multipart/form-data" and model is schemas.RenderIn:
        # two files at most: curl -F request=@req.json sends the request part as a file too
        form = await request.form(max_files=3, max_fields=5, max_part_size=media_limit)
        try:
            raw = form.get("request")
            if raw is None:
                raise InvalidInput(
                    "the multipart body lacks its 'request' part",
                    [FieldError("request", "required: the JSON render request")],
                )
            text = raw if isinstance(raw, str) else (await raw.read()).decode("utf-8", "replace")
            if len(text) > limit:
                raise too_large("request", limit)
            obj = _merge_query(parse_json_model(model, text, "request"), query)
            parts: list[bytes | None] = []
            for name in ("audio", "avatar"):
                part = form.get(name)
                parts.append(None if part is None else
                             part.encode() if isinstance(part, str) else await part.read())
            return obj, parts[0], parts[1]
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
) -> TrajectoryRequest | BoundaryRequest:
    """The domain request of a trajectory or boundary call: a JSON body without query parameters
    through :func:`schemas.fast_request` (msgspec) when it has the usual form, else pydantic, as
    :func:`read_utterance` does for every other body."""
    if not request.scope.get("query_string") and _media_type(request) == "application/json":
        body = await read_body(request, limit)
        if len(body) > INLINE_PARSE_BYTES:  # megabytes of phones: decoded off the event loop
            return await context(request).limited(_decode_json, model, body)
        return _decode_json(model, body)
    obj, _, _ = await read_utterance(request, model, limit, own_query)
    return obj.to_domain()



#: JSON bodies larger than this (bytes; a sentence is 4 kB) are decoded in the lane of large requests,
#: so that a 29-MB body of 10^6 phones does not stall every other request for seconds (issue 19)
INLINE_PARSE_BYTES = 64 * 1024


def _decode_json(model: type[schemas.TrajectoryIn] | type[schemas.BoundaryIn], body: bytes
                 ) -> TrajectoryRequest | BoundaryRequest:
    fast = schemas.fast_request(model, body)
    return fast if fast is not None else parse_json_model(model, body).to_domain()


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
