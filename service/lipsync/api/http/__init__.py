"""The HTTP adapter (FastAPI): routes in :mod:`.app`, handlers in :mod:`.handlers` and
:mod:`.stream`, request parsing in :mod:`.requests`, errors in :mod:`.problems`, the OpenAPI
documentation in :mod:`.docs`. Handlers only convert wire <-> :mod:`lipsync.core` objects."""

from .app import create_app, openapi_document, routes

__all__ = ["routes", "create_app", "openapi_document"]
