"""The live trajectory stream over HTTP (docs/avatars.md): server-sent events or JSON lines, full
duplex. The handler converts JSON lines <-> :class:`lipsync.streaming.LiveStream` calls only; the
service's normaliser checks the phones (:class:`lipsync.core.prepare.StreamPhones`).

HTTP stream protocol (``POST /v1/trajectories/stream``). The request body is JSON lines
(``application/x-ndjson``), sent as the TTS front end produces phones: the first line holds the
options (``speaker system phone_set frame_rate target lookahead_s language approximate idle seed``,
and optionally ``phones``),
each further line either ``{"phones": [...]}`` or one phone object, and ``{"end": true}`` (or the end
of the body) ends the utterance. An ``application/json`` body (one object with options and every
phone) is accepted too. The response (``text/event-stream`` when the ``Accept`` header asks for it,
else ``application/x-ndjson``) starts with a ``header`` message, then one ``frames`` message per
batch of fixed frames (``first_frame``, ``times`` s on the audio clock, ``frames``, Azure ``events``,
``final``; target ``arkit`` with idle behaviour: ``head``, the frames' (yaw, pitch, roll) in radians
as the offline response's), or an ``error`` message (``problem``: RFC 7807) after which the stream ends.
"""

from __future__ import annotations

import asyncio
import json
import logging
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any, TypeVar

from fastapi import Request
from fastapi.responses import Response, StreamingResponse
from starlette.requests import ClientDisconnect

from ...core import PhoneSpec
from ...errors import (
    DeadlineExceeded,
    FieldError,
    InvalidInput,
    LipsyncError,
    Unavailable,
    UnsupportedMediaType,
)
from ...streaming import StreamOptions
from ..caps import wire_problem
from ..wire import events_json, json_lines, parse_line, problem_document, stream_header, warnings_json
from .context import context
from .requests import read_body

log = logging.getLogger("lipsync.api.http")
T = TypeVar("T")


def header_json(live: Any) -> dict[str, Any]:
    return {"type": "header", **stream_header(live)}


def chunk_json(chunk: Any) -> dict[str, Any]:
    out = chunk.output
    doc = {
        "type": "frames",
        "first_frame": chunk.first_frame,
        "times": out.times.round(6).tolist(),
        "frames": out.frames.round(5).tolist(),
        "events": events_json(out.events),
        "final": chunk.final,
    }
    if chunk.head is not None:  # the offline response's "head" rows for these frames, as it writes them
        doc["head"] = chunk.head.round(5).tolist()
    if chunk.warnings:  # the approximated symbols of the phones just sent
        doc["warnings"] = warnings_json(chunk.warnings)
    return doc


def phone_specs(items: Any, offset: int = 0) -> list[Any]:
    """``core.PhoneSpec`` list of JSON phone objects (``phone`` + ``start``/``end`` or ``duration``)."""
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


_OPTION_KEYS = ("speaker", "system", "phone_set", "frame_rate", "target", "lookahead_s", "language",
                "approximate", "idle", "seed")


def stream_options(obj: Any) -> Any:
    """:class:`lipsync.streaming.StreamOptions` of the first message (a JSON object)."""
    if not isinstance(obj, dict):
        raise InvalidInput(
            "the first line must be a JSON object of options", [FieldError("body", "not an object")]
        )
    extra = set(obj) - set(_OPTION_KEYS) - {"phones", "end"}
    if extra:
        raise InvalidInput("unknown option(s)", [FieldError(k, "unknown field") for k in sorted(extra)])
    for k in ("speaker", "system", "phone_set", "target", "language"):
        if obj.get(k) is not None and not isinstance(obj[k], str):
            raise InvalidInput(f"{k} must be a string", [FieldError(k, "must be a string")])
        if obj.get(k) == "" and k in ("speaker", "phone_set", "language"):  # as offline: "" is no default
            raise InvalidInput(f"{k} is empty", [FieldError(k, "a non-empty string, or leave it out")])
    for k in ("approximate", "idle"):
        if k in obj and not isinstance(obj[k], bool):
            raise InvalidInput(f"{k} must be true or false", [FieldError(k, "must be a boolean")])
    for k in ("frame_rate", "lookahead_s"):
        v = obj.get(k)
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))):
            raise InvalidInput(f"{k} must be a number", [FieldError(k, "must be a number")])
    return StreamOptions(
        speaker=obj.get("speaker"),
        system=obj.get("system") or None,
        phone_set=obj.get("phone_set"),
        frame_rate=obj.get("frame_rate"),
        target=obj.get("target") or "parameters",
        lookahead_s=obj.get("lookahead_s"),
        language=obj.get("language"),
        approximate=obj.get("approximate", True),
        idle=obj.get("idle", True),
        seed=obj.get("seed"),  # checked by the service, as an offline request's
    )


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


class DuplexStreamingResponse(StreamingResponse):
    """A streaming response that does not consume the request while it streams (Starlette's
    disconnect listener would swallow the body chunks the handler is still reading); ``on_close``
    runs when it ends, however it ends (the live-stream slot is given back)."""

    def __init__(self, *args: Any, on_close: Callable[[], None] = lambda: None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.on_close = on_close

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        try:
            await self.stream_response(send)
        finally:
            self.on_close()


async def trajectories_stream(request: Request) -> Response:
    ctx = context(request)
    settings = ctx.settings
    ctx.auth(request)
    service = ctx.service()
    sse = wants_sse(request.headers.get("accept"))
    mtype = request.headers.get("content-type", "application/x-ndjson").split(";")[0].strip().lower()
    if mtype not in ("application/x-ndjson", "application/json", "application/jsonl", ""):
        raise UnsupportedMediaType(
            f"content type {mtype!r} is not accepted here",
            [FieldError("content-type", "application/x-ndjson or application/json")],
        )
    loop = asyncio.get_running_loop()
    idle, limit = settings.stream_idle_timeout, settings.stream_timeout
    deadline = loop.time() + limit
    slot = ctx.live_streams.take()  # LIPSYNC_MAX_LIVE_STREAMS: one more is a 503 at once
    released = False

    def release() -> None:
        nonlocal released
        if not released:
            released = True
            slot.release()

    async def within_limits(awaitable: Awaitable[T]) -> T:
        """``awaitable`` (the next piece of the request body) within the idle limit and the
        stream's time limit (a client that opens a stream and sends nothing holds no connection
        for ever), ended by :class:`Unavailable` when the server starts draining (SIGTERM); raised
        before the response starts, a fault is a plain 504/503 problem, after it the error line."""
        task = asyncio.ensure_future(awaitable)
        until = min(loop.time() + idle, deadline)
        try:
            while True:  # in slices, to notice the drain within half a second
                if service.draining:
                    raise Unavailable("the server is shutting down; reconnect to another replica",
                                      [FieldError("body", "the stream was ended by the server's drain")])
                wait = min(0.5, until - loop.time())
                if wait <= 0:
                    raise TimeoutError
                done, _ = await asyncio.wait({task}, timeout=wait)
                if done:
                    return task.result()
        except (TimeoutError, asyncio.TimeoutError):
            if loop.time() >= deadline:
                raise DeadlineExceeded(f"the stream took longer than {limit} s",
                                       [FieldError("body", f"a live stream lasts at most {limit} s")]
                                       ) from None
            raise DeadlineExceeded(f"no new line for {idle} s",
                                   [FieldError("body", f"send a line at least every {idle} s")]) from None
        finally:
            if not task.done():
                task.cancel()

    try:
        return await _start(ctx, request, service, sse, mtype, within_limits, release)
    except BaseException:
        release()
        raise


async def _start(ctx: Any, request: Request, service: Any, sse: bool, mtype: str,
                 within_limits: Callable[[Awaitable[Any]], Awaitable[Any]], release: Callable[[], None]
                 ) -> Response:
    """The stream's first line and its response (the handler holds its live-stream slot)."""
    settings, executor = ctx.settings, ctx.executor
    loop = asyncio.get_running_loop()

    async def next_line() -> Any:
        """The next line of the body, ``None`` at its end."""
        try:
            return await within_limits(lines.__anext__())
        except StopAsyncIteration:
            return None

    if mtype == "application/json":
        # one JSON object with options and every phone (pretty-printed too, so not split in lines)
        whole = await within_limits(read_body(request, settings.max_body_bytes))
        if not whole.strip():
            raise InvalidInput("the body is empty", [FieldError("body", "a JSON object of options")])
        lines = _no_lines()
        first = parse_line(whole, 1)
    else:
        lines = json_lines(request.stream(), settings.max_body_bytes, settings.stream_max_lines)
        first = await next_line()
        if first is None:
            raise InvalidInput("the stream is empty",
                               [FieldError("body", "the first line holds the options")])
    opts = stream_options(first)
    live = await ctx.limited(service.open_stream, opts)
    first_phones = phone_specs(first["phones"]) if first.get("phones") is not None else []
    pending = await ctx.limited(live.feed, first_phones) if first_phones else None
    ended = first.get("end") is True or mtype == "application/json"
    encode = _sse if sse else _ndjson

    async def body() -> AsyncIterator[bytes]:
        yield encode(header_json(live))
        try:
            if pending is not None and (len(pending) or pending.output.events or pending.warnings):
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
                    if len(chunk) or chunk.output.events or chunk.warnings:
                        yield encode(chunk_json(chunk))
                # {"end": true} closes; a phone's own "end" is its time
                if obj.get("end") is True and "phone" not in obj:
                    break
            yield encode(chunk_json(await loop.run_in_executor(executor, live.finish)))
        except LipsyncError as exc:
            yield encode({"type": "error", "problem": wire_problem(exc)})
        except ClientDisconnect:  # the client left while sending phones: nothing to answer
            log.info("live stream: the client disconnected")
        except Exception:  # a fault of ours: the stream still ends with its error line, never cut
            log.exception("live stream: internal error")
            yield encode({"type": "error", "problem": problem_document(
                500, "Internal error", "the server failed to answer; the fault is logged")})

    return DuplexStreamingResponse(
        body(),
        media_type="text/event-stream" if sse else "application/x-ndjson",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
        on_close=release,
    )
