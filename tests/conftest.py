"""Shared fixtures. Keep sections per area; add yours below, don't rewrite others'."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

# --- service (test_service_*, test_rest*, test_grpc*) -----------------------------------------------


@pytest.fixture(scope="session")
def service_models(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A models directory with one tiny real clone (``tiny``) trained on a synthetic corpus."""
    from service_support import build_tiny_clone

    root = tmp_path_factory.mktemp("models")
    build_tiny_clone(root / "tiny")
    return root


@pytest.fixture(scope="session")
def service(service_models: Path) -> Iterator[object]:
    """A :class:`lipsync.core.LipsyncService` over ``service_models`` (renderer not started)."""
    from lipsync.core import LipsyncService
    from lipsync.settings import Settings

    svc = LipsyncService(Settings(models=service_models, workers=0), start_renderer=False)
    yield svc
    svc.close()


# --- avatar outputs (test_avatars_service, test_stream_head) ----------------------------------------


@pytest.fixture(scope="session")
def face_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[object]:
    """A service over one clone with control + shape + rig maps (``avatar_support.build_face_clone``),
    renderer not started."""
    from avatar_support import build_face_clone
    from lipsync.core import LipsyncService
    from lipsync.settings import Settings

    root = tmp_path_factory.mktemp("face-models")
    build_face_clone(root / "face")
    svc = LipsyncService(Settings(models=root, workers=0), start_renderer=False)
    yield svc
    svc.close()


@pytest.fixture(scope="session")
def face_client(face_service: object) -> Iterator[object]:
    """FastAPI's TestClient on ``face_service``."""
    from fastapi.testclient import TestClient
    from lipsync.api.http import create_app

    with TestClient(create_app(face_service)) as c:  # type: ignore[arg-type]
        yield c
