"""openapi.yaml is the REST contract: it equals the app's generated schema, carries examples, and
property-based fuzzing from it (schemathesis) finds no 5xx."""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import schemathesis
import yaml
from hypothesis import HealthCheck, settings
from lipsync.api.gen_openapi import OPENAPI_YAML, document
from lipsync.core import LipsyncService
from lipsync.labels import by_media_type
from lipsync.settings import Settings

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
from schemathesis.checks import content_type_conformance, not_a_server_error, response_schema_conformance
from service_support import running_uvicorn


def test_openapi_yaml_is_the_generated_schema() -> None:
    committed = yaml.safe_load(OPENAPI_YAML.read_text())
    assert committed == document(), "openapi.yaml is stale: run `python -m lipsync.api.gen_openapi`"


def test_every_body_has_an_example() -> None:
    doc = document()
    comps = doc["components"]["schemas"]
    for name in (
        "TrajectoryIn",
        "BoundaryIn",
        "RenderIn",
        "TrajectoryOut",
        "BoundariesOut",
        "SpeakerOut",
        "SpeakersOut",
        "Problem",
        "Health",
        "Ready",
    ):
        assert comps[name].get("examples"), name
    for path in ("/v1/trajectories", "/v1/boundaries", "/v1/render"):
        content = doc["paths"][path]["post"]["requestBody"]["content"]
        assert {
            "application/json",
            "text/x-htk-label",
            "text/x-textgrid",
            "application/x-mbrola-pho",
            "text/x-festival-segs",
            "application/x-espeak-events+json",
            "text/x-hts-label",
        } <= set(content)
        for ct, media in content.items():
            if ct not in ("application/json", "multipart/form-data"):
                assert media.get("example"), (path, ct)


@schemathesis.serializer(*by_media_type())
def _raw_labels(ctx: object, value: object) -> bytes:
    # label bodies are plain text: send strings as they are, anything else as its text form
    return value.encode() if isinstance(value, str) else str(value).encode()


schema = schemathesis.openapi.from_path(OPENAPI_YAML)


@pytest.fixture(scope="module")
def base_url(service_models: Path) -> Iterator[str]:
    """A real server with a real render worker (a render that parses must render, not 503)."""
    import httpx

    svc = LipsyncService(Settings(models=service_models, workers=1, render_queue=64))
    try:
        with running_uvicorn(svc) as url:
            deadline = time.monotonic() + 120
            while httpx.get(url + "/readyz").status_code != 200 and time.monotonic() < deadline:
                time.sleep(0.2)
            yield url
    finally:
        svc.close()


@schema.parametrize()
@settings(max_examples=12, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
def test_fuzz_no_server_errors(case: schemathesis.Case, base_url: str) -> None:
    case.call_and_validate(
        base_url=base_url, checks=[not_a_server_error, content_type_conformance, response_schema_conformance]
    )
