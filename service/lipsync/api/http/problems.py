"""Errors -> HTTP, the one mapping: a :class:`lipsync.errors.LipsyncError` becomes its status and
problem+json body here (:func:`problem_response`), as do FastAPI's validation errors and Starlette's
own HTTP errors (:func:`install_handlers`); nothing else is ever answered as a 500 body of its own.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from ...errors import FieldError, InvalidInput, LipsyncError, Overloaded, Unauthenticated, Unavailable
from ..caps import retry_after, wire_problem
from ..wire import PROBLEM, problem_document

log = logging.getLogger("lipsync.api.http")


def problem_response(exc: LipsyncError) -> JSONResponse:
    """``exc`` as its status and problem+json body, capped as gRPC's trailers are
    (:func:`lipsync.api.caps.wire_problem`: a 10^6-line label fault is a 3-KiB answer)."""
    headers: dict[str, str] = {}
    if isinstance(exc, (Overloaded, Unavailable)):
        headers["Retry-After"] = retry_after(exc)
    if isinstance(exc, Unauthenticated):
        headers["WWW-Authenticate"] = "Bearer"
    return JSONResponse(wire_problem(exc), status_code=exc.status, media_type=PROBLEM, headers=headers)



def http_problem(status: int, title: str, detail: str,
                 errors: list[FieldError] | None = None) -> JSONResponse:
    return JSONResponse(problem_document(status, title, detail, errors or []), status_code=status,
                        media_type=PROBLEM)


def validation_error(errors: Sequence[Any], prefix: str = "") -> InvalidInput:
    """Pydantic/FastAPI validation errors as :class:`InvalidInput` (one FieldError per fault)."""
    out = []
    for e in errors:
        loc = [str(x) for x in e.get("loc", ())]
        if loc and loc[0] == "body":
            loc = loc[1:]
        elif loc and loc[0] in ("query", "path", "header"):
            loc = loc[1:]
        out.append(
            FieldError("/".join([prefix] + loc if prefix else loc) or "body", str(e.get("msg", "invalid")))
        )
    return InvalidInput(f"{len(out)} invalid field(s) in the request", out)



def install_handlers(app: FastAPI) -> None:
    """The exception handlers of ``app``: every fault is answered as problem+json."""

    @app.exception_handler(LipsyncError)
    async def _lipsync_error(request: Request, exc: LipsyncError) -> JSONResponse:
        return problem_response(exc)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        return problem_response(validation_error(list(exc.errors())))

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        titles = {404: "Not found", 405: "Method not allowed", 400: "Bad request", 413: "Payload too large"}
        # the part of the request at fault: the path, the method, or (multipart parser) the body
        where = {404: "path", 405: "method"}.get(exc.status_code, "body")
        resp = http_problem(exc.status_code, titles.get(exc.status_code, "HTTP error"), str(exc.detail),
                            [FieldError(where, str(exc.detail))])
        if exc.headers:
            resp.headers.update(exc.headers)
        return resp

    @app.exception_handler(Exception)
    async def _internal(request: Request, exc: Exception) -> JSONResponse:
        log.exception("internal error on %s %s", request.method, request.url.path)
        return http_problem(500, "Internal error", "the server failed to answer; the fault is logged")
