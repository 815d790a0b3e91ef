"""The gRPC adapter (grpcio), API ``lipsync.v1``: the server in :mod:`.server`, handlers in
:mod:`.servicer` and :mod:`.stream`, messages <-> domain in :mod:`.convert`, errors -> status in
:mod:`.status`. Imports no FastAPI/Starlette (tests/test_imports.py checks)."""

from .server import BearerAuth, DecodeFaults, GrpcServer
from .servicer import FREE_THREADS, LipsyncServicer, live_stream_limit
from .status import DETAILS_BYTES, PROBLEM_BYTES, PROBLEM_KEY, SERVICE_NAME, abort, wire_details, wire_problem

__all__ = [
    "DETAILS_BYTES",
    "FREE_THREADS",
    "PROBLEM_BYTES",
    "PROBLEM_KEY",
    "SERVICE_NAME",
    "BearerAuth",
    "DecodeFaults",
    "GrpcServer",
    "LipsyncServicer",
    "abort",
    "live_stream_limit",
    "wire_details",
    "wire_problem",
]
