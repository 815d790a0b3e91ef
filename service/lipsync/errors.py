"""One error hierarchy for the whole product.

Every fault a caller can cause is a :class:`LipsyncError` subclass. Each class carries its HTTP status
and its gRPC status code *name* (a string, so this module imports no gRPC); the REST and gRPC layers map
them once, from :data:`STATUS_TABLE`. Model code raises these and never knows about the wire.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar


@dataclass(frozen=True)
class FieldError:
    """One offending field or line: ``field`` is a JSON-pointer-like path (``phones/3/end``) or a
    file name; ``line`` is 1-based where the fault is in a text."""

    field: str
    reason: str
    line: int | None = None

    def as_dict(self) -> dict[str, object]:
        out: dict[str, object] = {"field": self.field, "reason": self.reason}
        if self.line is not None:
            out["line"] = self.line
        return out


class LipsyncError(Exception):
    """Base class. ``detail`` is a human sentence; ``errors`` lists each offending field or line."""

    status: ClassVar[int] = 400
    grpc_code: ClassVar[str] = "INVALID_ARGUMENT"
    title: ClassVar[str] = "Bad request"
    type_slug: ClassVar[str] = "bad-request"

    def __init__(self, detail: str, errors: Sequence[FieldError] = ()) -> None:
        super().__init__(detail)
        self.detail = detail
        self.errors: tuple[FieldError, ...] = tuple(errors)

    def __str__(self) -> str:
        if not self.errors:
            return self.detail
        lines = [self.detail]
        for e in self.errors:
            where = f"{e.field}:{e.line}" if e.line is not None else e.field
            lines.append(f"  {where}: {e.reason}")
        return "\n".join(lines)

    def problem(self) -> dict[str, object]:
        """RFC 7807 body (``application/problem+json``)."""
        return {
            "type": f"https://lipsync.dev/problems/{self.type_slug}",
            "title": self.title,
            "status": self.status,
            "detail": self.detail,
            "errors": [e.as_dict() for e in self.errors],
        }


class InvalidInput(LipsyncError):
    """A well-formed request whose values are wrong (segments out of order, size out of range...)."""

    status = 422
    title = "Invalid input"
    type_slug = "invalid-input"


class UnknownPhone(InvalidInput):
    """Phone symbols outside the declared phone set; ``errors`` lists every one of them."""

    title = "Unknown phone symbol"
    type_slug = "unknown-phone"


class LabelParseError(LipsyncError):
    """A label text (HTK, TextGrid, .pho, ...) that cannot be parsed."""

    status = 400
    title = "Unparsable labels"
    type_slug = "unparsable-labels"


class UnsupportedMediaType(LipsyncError):
    status = 415
    title = "Unsupported media type"
    type_slug = "unsupported-media-type"


class NotAcceptable(LipsyncError):
    status = 406
    title = "Not acceptable"
    type_slug = "not-acceptable"


class PayloadTooLarge(LipsyncError):
    status = 413
    grpc_code = "INVALID_ARGUMENT"
    title = "Payload too large"
    type_slug = "payload-too-large"


class BadAudio(InvalidInput):
    """Audio that is not a readable PCM WAV, is empty, or does not fit the labels."""

    title = "Bad audio"
    type_slug = "bad-audio"


class BadAvatar(InvalidInput):
    """An avatar (GLB) that is not a glTF 2.0 binary, has no mesh, no usable morph targets or an
    unreadable texture (:mod:`lipsync.avatar`); ``errors`` names the part."""

    title = "Bad avatar"
    type_slug = "bad-avatar"


class NotFound(LipsyncError):
    status = 404
    grpc_code = "NOT_FOUND"
    title = "Not found"
    type_slug = "not-found"


class Unauthenticated(LipsyncError):
    status = 401
    grpc_code = "UNAUTHENTICATED"
    title = "Unauthenticated"
    type_slug = "unauthenticated"


class Overloaded(LipsyncError):
    """The bounded render queue is full: retry after ``retry_after`` seconds."""

    status = 503
    grpc_code = "RESOURCE_EXHAUSTED"
    title = "Service overloaded"
    type_slug = "overloaded"

    def __init__(self, detail: str, retry_after: float = 1.0, errors: Sequence[FieldError] = ()) -> None:
        super().__init__(detail, errors)
        self.retry_after = retry_after


class DeadlineExceeded(LipsyncError):
    status = 504
    grpc_code = "DEADLINE_EXCEEDED"
    title = "Time limit exceeded"
    type_slug = "deadline-exceeded"


class RequestTimeout(LipsyncError):
    """The client did not send its request body in time (``LIPSYNC_BODY_TIMEOUT``)."""

    status = 408
    grpc_code = "DEADLINE_EXCEEDED"
    title = "Request timeout"
    type_slug = "request-timeout"


class InsufficientStorage(LipsyncError):
    """The server's temporary directory is full or unwritable: a render cannot be written."""

    status = 507
    grpc_code = "UNAVAILABLE"
    title = "Insufficient storage"
    type_slug = "insufficient-storage"


class Unavailable(LipsyncError):
    """Not ready (clone still loading, renderer not started) or shutting down."""

    status = 503
    grpc_code = "UNAVAILABLE"
    title = "Service unavailable"
    type_slug = "unavailable"


class Disabled(LipsyncError):
    """An operation this server is configured not to offer (rendering with ``workers = 0``): not
    transient, so clients must not retry it, unlike :class:`Unavailable`."""

    status = 501
    grpc_code = "UNIMPLEMENTED"
    title = "Not offered by this server"
    type_slug = "disabled"


class DataError(LipsyncError):
    """A corpus, clone or other file on disk that is malformed. Raised by loaders and the CLI; the
    service refuses to start on one. ``errors`` name the file and line."""

    status = 500
    grpc_code = "INTERNAL"
    title = "Malformed data"
    type_slug = "malformed-data"


class CorpusError(DataError):
    title = "Malformed corpus"
    type_slug = "malformed-corpus"


class CloneError(DataError):
    title = "Malformed clone"
    type_slug = "malformed-clone"


#: The one table from error class to (HTTP status, gRPC code name). Generated from the classes so that
#: it cannot drift; docs/service.md prints it.
STATUS_TABLE: dict[str, tuple[int, str]] = {
    cls.__name__: (cls.status, cls.grpc_code)
    for cls in (
        LipsyncError,
        InvalidInput,
        UnknownPhone,
        LabelParseError,
        UnsupportedMediaType,
        NotAcceptable,
        PayloadTooLarge,
        BadAudio,
        BadAvatar,
        NotFound,
        Unauthenticated,
        Overloaded,
        DeadlineExceeded,
        RequestTimeout,
        Unavailable,
        InsufficientStorage,
        Disabled,
        DataError,
        CorpusError,
        CloneError,
    )
}
