"""The HTTP adapter (FastAPI): routes in :mod:`.app`, handlers in :mod:`.handlers` and
:mod:`.stream`, request parsing in :mod:`.requests`, errors in :mod:`.problems`, the OpenAPI
documentation in :mod:`.docs`. Handlers only convert wire <-> :mod:`lipsync.core` objects."""

from .app import ROUTES, create_app, openapi_document

__all__ = ["ROUTES", "create_app", "openapi_document"]
