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
