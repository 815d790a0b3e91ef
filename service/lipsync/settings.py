"""Service settings: one pydantic-settings object, read from ``LIPSYNC_*`` environment variables
(``LIPSYNC_MODELS``, ``LIPSYNC_PORT``, ``LIPSYNC_API_KEYS='["k1","k2"]'`` ...) and overridden by the
``lipsync serve`` options. Every limit a request is checked against lives here."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

import lipsync

#: The committed default clones: ``models/`` at the repository root.
DEFAULT_MODELS = Path(lipsync.__file__).resolve().parents[2] / "models"


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="LIPSYNC_", extra="ignore")

    models: Path = Field(default=DEFAULT_MODELS, description="a clone directory, or a directory of clones")
    speaker: str | None = Field(
        default=None, description="default speaker (default: jd3 if served, else the first)"
    )
    host: str = "127.0.0.1"
    port: int = 8000
    grpc_port: int = Field(default=50051, description="0 picks a free port; -1 disables gRPC")
    workers: int = Field(default=1, ge=0, description="render worker processes (0 disables rendering)")

    # request limits
    max_duration: float = Field(default=120.0, gt=0, description="longest utterance (s)")
    max_phones: int = Field(default=5000, gt=0)
    max_body_bytes: int = Field(default=32 * 1024 * 1024, gt=0)
    min_frame_rate: float = 1.0
    max_frame_rate: float = 1000.0
    min_size: int = 256
    max_size: int = 1080
    default_size: int = 512
    default_fps: float = 25.0

    # time limits and load
    inline_max_duration: float = Field(
        default=20.0, ge=0, description="utterances up to this long (s) are synthesized on the event loop"
    )
    synthesis_cache: int = Field(
        default=256, ge=0, description="syntheses kept (LRU) for repeated utterances"
    )
    request_timeout: float = Field(
        default=10.0, gt=0, description="time limit of trajectory/boundary requests (s)"
    )
    render_timeout: float = Field(default=300.0, gt=0, description="time limit of a render request (s)")
    render_queue: int = Field(default=4, ge=0, description="renders allowed to wait beyond those running")
    retry_after: float = Field(default=2.0, gt=0, description="Retry-After (s) sent with 503")
    drain_timeout: float = Field(
        default=30.0, ge=0, description="SIGTERM: time given to requests in flight (s)"
    )
    grpc_threads: int = Field(default=16, gt=0)

    # security
    api_keys: list[str] = Field(default_factory=list, description="bearer tokens; empty = no authentication")
    cors_origins: list[str] = Field(default_factory=list, description="allowed CORS origins; empty = off")

    # rendering defaults passed to lipsync.render (None = the renderer's default)
    framing: str | None = None
    background: tuple[int, int, int] | None = None
