"""The OpenAPI documentation of what the handlers parse themselves (request bodies in every media
type, query parameters, the live stream's JSON lines) and of the problem+json errors; ``openapi.yaml``
is generated from it (``python -m lipsync.api.gen_openapi``)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

from fastapi import FastAPI
from pydantic import BaseModel

from ...control import systems as control_systems
from ...labels import registry as label_formats
from ...rigs import registry as targets
from .. import schemas
from ..wire import PROBLEM
from .requests import QUERY_FIELDS, RENDER_QUERY_FIELDS, TRAJECTORY_QUERY_FIELDS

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


def error_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    return {
        c: {
            "description": _ERRORS[c],
            "model": schemas.Problem,
            "content": {PROBLEM: {"schema": {"$ref": "#/components/schemas/Problem"}}},
        }
        for c in codes
    }


#: a JSON label body (``application/x-espeak-events+json``): espeak-ng's phoneme events, seconds
#: (:func:`lipsync.labels.espeak.parse_lines`)
LABEL_EVENTS_SCHEMA: dict[str, Any] = {
    "type": "array",
    "items": {
        "type": "object",
        "required": ["phone", "start", "end"],
        "properties": {
            "phone": {"type": "string", "description": "espeak-ng phoneme mnemonic"},
            "start": {"type": "number", "minimum": 0, "description": "seconds"},
            "end": {"type": "number", "minimum": 0, "description": "seconds"},
        },
    },
}


def _raw_label_examples() -> dict[str, str]:
    """Canonical media type -> sample body of every registered label format (lipsync.labels.registry)."""
    return {f.media_types[0]: f.example for f in label_formats.formats()}


def _choices(names: Sequence[str]) -> str:
    """``a, b, c or d``."""
    return " or ".join([", ".join(names[:-1]), names[-1]]) if len(names) > 1 else "".join(names)


def _query_docs() -> dict[str, tuple[dict[str, Any], str]]:
    """Schema and description of each query parameter (the registries read when an app is made)."""
    return {
        "speaker": ({"type": "string"}, "speaker id"),
        "system": ({"type": "string", "enum": list(control_systems.names())}, "trajectory formation system"),
        "phone_set": ({"type": "string"}, "phone set of the symbols, or auto"),
        "frame_rate": ({"type": "number"}, "output frame rate (Hz)"),
        "language": ({"type": "string"}, "BCP-47 tag the symbols are read in (default English)"),
        "approximate": ({"type": "boolean"}, "map symbols outside the phone table by articulatory features "
                        "(default true); false refuses them"),
        "target": ({"type": "string", "enum": list(targets.names())}, "output: " + _choices(
            [f"{n} (default)" if n == targets.DEFAULT else n for n in targets.names()])),
        "size": ({"type": "integer"}, "frame side in pixels, 256-1080"),
        "fps": ({"type": "number"}, "video frame rate: 25, 30, 50 or 60"),
        "avatar": ({"type": "string"}, "id of a server-side avatar (GET /v1/avatars)"),
        "idle": ({"type": "boolean"}, "idle behaviour: blinks, gaze, head motion (default true)"),
        "seed": ({"type": "integer"}, "seed of the idle behaviour (default 0)"),
    }


def _query_doc(names: tuple[str, ...]) -> list[dict[str, Any]]:
    docs = _query_docs()
    return [
        {
            "name": n,
            "in": "query",
            "required": False,
            "schema": docs[n][0],
            "description": f"{docs[n][1]} (raw label bodies; fills an unset JSON field)",
        }
        for n in names
    ]


def request_body(schema_name: str, multipart: bool = False, target: bool = False) -> dict[str, Any]:
    content: dict[str, Any] = {
        "application/json": {"schema": {"$ref": f"#/components/schemas/{schema_name}"}}
    }
    for ct, ex in _raw_label_examples().items():
        if ct.endswith("+json"):  # a JSON body (espeak's events): its schema, not a string to encode
            content[ct] = {"schema": LABEL_EVENTS_SCHEMA, "example": json.loads(ex)}
        else:
            content[ct] = {"schema": {"type": "string"}, "example": ex}
    if multipart:
        content["multipart/form-data"] = {
            "schema": {
                "type": "object",
                "required": ["request"],
                "properties": {
                    "request": {"type": "string", "description": "the RenderRequest as JSON"},
                    "audio": {"type": "string", "format": "binary", "description": "PCM WAV to mux"},
                    "avatar": {"type": "string", "format": "binary",
                               "description": "your avatar (model/gltf-binary, a GLB with ARKit or "
                                              "viseme_* morph targets), rendered instead of the face"},
                },
            }
        }
    names = RENDER_QUERY_FIELDS if multipart else TRAJECTORY_QUERY_FIELDS if target else QUERY_FIELDS
    return {"parameters": _query_doc(names), "requestBody": {"required": True, "content": content}}


STREAM_MEDIA_TYPES = ("application/x-ndjson", "text/event-stream")

NDJSON_EXAMPLE = (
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

def stream_body_schema() -> dict[str, Any]:
    """The options line (or the whole body as one JSON object), with the registries' names as they
    are when the app is made."""
    return {
        "type": "object",
        "properties": {
            "speaker": {"type": "string"},
            "system": {"type": "string", "enum": list(control_systems.streaming_names())},
            "phone_set": {"type": "string"},
            "frame_rate": {"type": "number"},
            "target": {"type": "string", "enum": list(targets.streaming_names())},
            "lookahead_s": {"type": "number"},
            "language": {"type": "string"},
            "approximate": {"type": "boolean"},
            "idle": {"type": "boolean", "description": "target arkit: idle blinks, gaze and a head rotation "
                     "(each frames message's head; default true)"},
            "seed": {"type": "integer", "minimum": 0, "maximum": 2**31 - 1,
                     "description": "seed of the idle behaviour (default 0), as offline"},
            "phones": {"type": "array", "items": _PHONE_SCHEMA},
            "end": {"type": "boolean"},
        },
    }

STREAM_BODY_EXAMPLE = {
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


def export_doc(body_doc: dict[str, Any]) -> dict[str, Any]:
    """The trajectory request's OpenAPI body and query parameters, plus ``format``."""
    return {**body_doc, "parameters": [*body_doc.get("parameters", []), _FORMAT_PARAM]}


def install_openapi(app: FastAPI) -> None:
    """``app.openapi`` with the request models that only ``openapi_extra`` references as
    components, and problem+json as the only error body."""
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


def _add_component(comps: dict[str, Any], model: type[BaseModel]) -> None:
    js = model.model_json_schema(ref_template="#/components/schemas/{model}", mode="validation")
    for name, sub in js.pop("$defs", {}).items():
        comps.setdefault(name, sub)
    comps.setdefault(model.__name__, js)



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

