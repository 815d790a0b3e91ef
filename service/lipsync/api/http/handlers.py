"""The HTTP handlers: each converts a request to the domain (:mod:`.requests`), calls the service
and encodes its answer (:mod:`lipsync.api.wire`); nothing else. Routes and their documentation are
declared in :mod:`.app`; the live stream's handler is :mod:`.stream`. No docstrings on handlers:
FastAPI would publish them as the operations' descriptions."""

from __future__ import annotations

from fastapi import Request
from fastapi.responses import Response

from ...errors import FieldError, InvalidInput, NotAcceptable
from .. import schemas
from ..wire import boundary_fields, trajectory_csv, trajectory_json, warnings_json
from .context import context, json_response
from .requests import read_request, read_utterance, wants_csv

#: trajectory values encoded on the event loop (about 1 ms of formatting); larger answers in a thread
INLINE_VALUES = 100_000


async def trajectories(request: Request) -> Response:
    ctx = context(request)
    ctx.auth(request)
    service = ctx.service()
    csv = wants_csv(request)
    req = await read_request(request, schemas.TrajectoryIn, ctx.settings.text_limit)
    t = await ctx.run(service.trajectories, req)
    encode = trajectory_csv if csv else trajectory_json
    # a long utterance at a high rate (up to tens of MB) is encoded off the event loop, which
    # keeps answering the other requests meanwhile
    body = encode(t) if t.frames.size <= INLINE_VALUES else await ctx.limited(encode, t)
    return Response(body, media_type="text/csv" if csv else "application/json")


async def boundaries(request: Request) -> Response:
    ctx = context(request)
    ctx.auth(request)
    service = ctx.service()
    req = await read_request(request, schemas.BoundaryIn, ctx.settings.text_limit)
    b = await ctx.run(service.boundaries, req)
    return json_response(
        {
            "speaker": b.speaker,
            "system": b.system,
            "phones": [boundary_fields(p) for p in b.phones],
            **({"warnings": warnings_json(b.warnings)} if b.warnings else {}),
        }
    )


async def render(request: Request) -> Response:
    ctx = context(request)
    ctx.auth(request)
    service = ctx.service()
    body, audio, avatar = await read_utterance(request, schemas.RenderIn, ctx.settings.max_body_bytes,
                                               text_limit=ctx.settings.text_limit)
    result = await service.render_async(body.to_domain(audio, avatar), ctx.executor)
    return Response(
        result.mp4,
        media_type="video/mp4",
        headers={"Content-Disposition": 'inline; filename="lipsync.mp4"'},
    )


async def export(request: Request) -> Response:
    ctx = context(request)
    ctx.auth(request)
    service = ctx.service()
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
    req = await read_request(request, schemas.TrajectoryIn, ctx.settings.text_limit, ("format",))
    if getattr(req, "target", "parameters") != "parameters":
        # the glTF animates the clone's own morph targets; a rig's weights have no mesh here
        raise InvalidInput("the export animates the clone's own parameters",
                           [FieldError("target", "must be parameters (the default) for /v1/export")])
    data = await ctx.limited(service.export_gltf, req)
    return Response(
        data,
        media_type="model/gltf-binary",
        headers={"Content-Disposition": 'attachment; filename="lipsync.glb"'},
    )


async def speakers(request: Request) -> schemas.SpeakersOut:
    ctx = context(request)
    ctx.auth(request)
    service = ctx.service()
    return schemas.SpeakersOut(
        default=service.default_speaker,
        speakers=[schemas.SpeakerOut.from_domain(s) for s in service.speakers()],
    )


async def speaker(request: Request, speaker_id: str) -> schemas.SpeakerOut:
    ctx = context(request)
    ctx.auth(request)
    return schemas.SpeakerOut.from_domain(ctx.service().speaker(speaker_id))


async def avatars(request: Request) -> schemas.AvatarsOut:
    ctx = context(request)
    ctx.auth(request)
    listed = await ctx.limited(ctx.service().avatars)
    return schemas.AvatarsOut(avatars=[schemas.AvatarOut(**a) for a in listed])


async def noop(request: Request) -> Response:
    context(request).auth(request)
    return json_response({"status": "ok"})


async def healthz() -> Response:
    return json_response({"status": "ok"})


async def readyz(request: Request) -> Response:
    s = context(request).service_ref()
    if s is None:
        return json_response({"ready": False, "speakers": [], "renderer": "disabled"}, 503)
    require = request.query_params.get("require")
    r = s.readiness(tuple(x.strip() for x in require.split(",") if x.strip()) if require else ("clones",))
    return json_response(r, 200 if r["ready"] else 503)


async def metrics(request: Request) -> Response:
    from prometheus_client import CollectorRegistry
    from prometheus_client.exposition import choose_encoder

    s = context(request).service_ref()
    # the text format, or OpenMetrics where Accept asks for it (prometheus_client's negotiation)
    encode, content_type = choose_encoder(request.headers.get("accept", ""))
    data = encode(s.metrics.registry if s is not None else CollectorRegistry())
    return Response(data, headers={"Content-Type": content_type})
