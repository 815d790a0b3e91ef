"""Typed Python client of the lipsync service, over REST (httpx) and gRPC, sync and async.

    from lipsync_client import LipsyncClient, read_labels
    with LipsyncClient("http://localhost:8000") as c:
        video = c.render(labels=read_labels("hello.lab"), audio="hello.wav")
        video.save("hello.mp4")
        c.render(labels=read_labels("hello.lab"), audio="hello.wav", avatar="me.glb").save("me.mp4")

``GrpcClient`` / ``AsyncGrpcClient`` (``lipsync_client.grpc``) have the same methods. The gRPC
modules are imported on first use, so the REST client costs no grpc import.
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"

from .avatars import Avatar, AvatarLike, InputError  # noqa: E402
from .models import (  # noqa: E402
    LABEL_FORMATS,
    SYSTEMS,
    TARGETS,
    Boundaries,
    FieldProblem,
    Labels,
    LipsyncClientError,
    Phone,
    PhoneBoundary,
    PhoneDuration,
    PhoneWarning,
    ProblemError,
    Speaker,
    Speakers,
    Trajectories,
    TrajectoryChunk,
    TransportError,
    Video,
    VisemeEvent,
    guess_format,
    read_labels,
)
from .rest import AsyncLipsyncClient, LipsyncClient  # noqa: E402
from .retry import NO_RETRY, RetryPolicy, parse_retry_after  # noqa: E402

_GRPC = ("GrpcClient", "AsyncGrpcClient")


def __getattr__(name: str) -> Any:
    if name in _GRPC:
        from . import grpc as _grpc

        return getattr(_grpc, name)
    raise AttributeError(f"module 'lipsync_client' has no attribute {name!r}")


__all__ = [
    "LABEL_FORMATS", "NO_RETRY", "SYSTEMS", "TARGETS", "AsyncGrpcClient", "AsyncLipsyncClient", "Avatar",
    "AvatarLike", "Boundaries", "FieldProblem", "GrpcClient", "InputError", "Labels", "LipsyncClient",
    "LipsyncClientError", "Phone", "PhoneBoundary", "PhoneDuration", "PhoneWarning",
    "ProblemError", "RetryPolicy", "Speaker", "Speakers", "Trajectories", "TrajectoryChunk", "TransportError",
    "Video", "VisemeEvent",
    "guess_format", "parse_retry_after", "read_labels",
]
