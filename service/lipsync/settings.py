"""Service settings: one pydantic-settings object, read from ``LIPSYNC_*`` environment variables
(``LIPSYNC_MODELS``, ``LIPSYNC_PORT``, ``LIPSYNC_API_KEYS=k1,k2`` ...) and overridden by the
``lipsync serve`` options. Every limit a request is checked against lives here, and every value is
checked when the settings are made, so that a bad one stops the start (:func:`load_settings`: one
:class:`~lipsync.errors.InvalidInput` naming each bad ``LIPSYNC_<NAME>`` or option) rather than
failing each request later.

Lists (``LIPSYNC_API_KEYS``, ``LIPSYNC_CORS_ORIGINS``) and ``LIPSYNC_BACKGROUND`` are written either
comma-separated (``k1,k2``; ``40,44,52``) or as JSON (``'["k1","k2"]'``).
"""

from __future__ import annotations

import json
from collections.abc import Collection, Mapping
from pathlib import Path
from typing import Annotated, Any

from pydantic import Field, ValidationError, ValidationInfo, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

import lipsync

from .errors import FieldError, InvalidInput

#: The committed default clones: ``models/`` at the repository root.
DEFAULT_MODELS = Path(lipsync.__file__).resolve().parents[2] / "models"
ENV_PREFIX = "LIPSYNC_"
#: The ``lipsync serve`` option of each setting that has one.
OPTIONS: dict[str, str] = {
    "models": "--models", "speaker": "--speaker", "host": "--host", "port": "--port",
    "grpc_port": "--grpc-port", "workers": "--workers",
}
#: Render settings checked against the renderer (:func:`lipsync.render.validate_options`).
_RENDER_FIELDS = ("min_size", "max_size", "default_size", "default_fps", "framing", "background")


def _split(value: Any) -> Any:
    """An environment string as a list: JSON when it starts with ``[``, else comma-separated items
    (stripped; ``""`` is the empty list). Anything else is left to pydantic."""
    if not isinstance(value, str):
        return value
    text = value.strip()
    if text.startswith("["):
        try:
            return json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"not a JSON list ({exc.msg}); or write the items comma-separated") from None
    return [item.strip() for item in text.split(",")] if text else []


def _render_module() -> Any:
    """:mod:`lipsync.render.options`, imported only when a render setting is not its default: the
    import brings scipy.signal (0.7 s) into a server that would otherwise load it at its first render."""
    from .render import options

    return options


def _render_fault(**option: Any) -> str | None:
    """Why :func:`lipsync.render.validate_options` refuses one option (None when it takes it)."""
    try:
        _render_module().validate_options(**option)
    except InvalidInput as exc:
        return "; ".join(e.reason for e in exc.errors)
    return None


#: Bytes of request text per phone that ``max_text_bytes`` allows by default: about 3x the most
#: verbose label format (a TextGrid with phone and word tiers, ~150 B a phone) and 5x phones as JSON.
TEXT_BYTES_PER_PHONE = 512


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix=ENV_PREFIX, extra="ignore", allow_inf_nan=False)

    models: Path = Field(default=DEFAULT_MODELS, description="a clone directory, or a directory of clones")
    speaker: str | None = Field(
        default=None, description="default speaker (default: jd3 if served, else the first)"
    )
    host: str = Field(default="127.0.0.1", min_length=1)
    port: int = Field(default=8000, ge=1, le=65535, description="REST port")
    grpc_port: int = Field(
        default=50051, ge=-1, le=65535, description="gRPC port; 0 picks a free port; -1 disables gRPC"
    )
    workers: int = Field(default=1, ge=0, description="render worker processes (0 disables rendering)")

    # request limits
    max_duration: float = Field(default=120.0, gt=0, description="longest utterance (s)")
    max_phones: int = Field(default=5000, gt=0)
    max_body_bytes: int = Field(default=32 * 1024 * 1024, gt=0, description="largest body (a render's "
                                "multipart with its WAV and avatar)")
    max_text_bytes: int | None = Field(
        default=None, gt=0,
        description="largest request without media (JSON, labels; the JSON part of a render); default "
                    "TEXT_BYTES_PER_PHONE x max_phones + 64 KiB",
    )
    min_frame_rate: float = Field(default=1.0, gt=0)
    max_frame_rate: float = Field(default=1000.0, gt=0)
    min_size: int = 256
    max_size: int = 1080
    default_size: int = 512
    default_fps: float = 25.0

    # time limits and load
    gzip_min_bytes: int = Field(
        default=4096, ge=0,
        description="responses at least this large are gzip-compressed for clients that accept it",
    )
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
    stream_idle_timeout: float = Field(
        default=30.0, gt=0, description="a live stream with no new line for this long (s) is ended"
    )
    stream_timeout: float = Field(
        default=300.0, gt=0, description="time limit of a whole live stream (s)"
    )
    render_queue: int = Field(default=4, ge=0, description="renders allowed to wait beyond those running")
    retry_after: float = Field(default=2.0, gt=0, description="Retry-After (s) sent with 503")
    drain_timeout: float = Field(
        default=30.0, ge=0, description="SIGTERM: time given to requests in flight (s)"
    )
    grpc_threads: int = Field(default=16, gt=0)

    # hostile clients (docs/service.md, "Limits against hostile clients"; lipsync.core.budget)
    max_request_cost: int = Field(
        default=2_000_000, gt=0, description="most output values + phones of a request, checked before work",
    )
    heavy_threads: int = Field(
        default=2, gt=0, description="threads for requests too large for the event loop (REST)"
    )
    heavy_nice: int = Field(
        default=10, ge=0, le=19,
        description="CPU priority (nice) of the large-request threads: below the event loop's (Linux)",
    )
    heavy_queue: int = Field(
        default=8, ge=0, description="large requests waiting beyond those running; one more is a 503"
    )
    max_live_streams: int = Field(
        default=64, gt=0, description="live streams open at once over HTTP; one more is a 503"
    )
    stream_max_lines: int = Field(default=100_000, gt=0, description="most lines of one live stream")
    send_timeout: float = Field(
        default=30.0, gt=0, description="an answer the client does not take for this long (s) is dropped"
    )
    header_timeout: float = Field(
        default=10.0, gt=0, description="a connection without its full request headers after (s) is closed"
    )
    body_timeout: float = Field(
        default=30.0, gt=0, description="a request body with no new bytes for this long (s) is a 408"
    )
    keep_alive_timeout: float = Field(default=5.0, gt=0, description="idle keep-alive closed after (s)")
    max_connections: int = Field(
        default=4096, ge=0, description="HTTP connections + requests at once, beyond: 503 (0 = no limit)"
    )
    grpc_keepalive_time: float = Field(default=60.0, gt=0, description="gRPC: ping after this long idle (s)")
    grpc_keepalive_timeout: float = Field(default=20.0, gt=0, description="gRPC: no ping answer -> close (s)")
    grpc_max_connection_idle: float = Field(default=300.0, gt=0, description="gRPC: idle closed after (s)")
    grpc_max_connection_age: float = Field(default=3600.0, gt=0, description="gRPC: GOAWAY after (s)")

    # security
    api_keys: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="bearer tokens; empty = no authentication"
    )
    cors_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="allowed CORS origins; empty = off"
    )

    # rendering defaults passed to lipsync.render (None = the renderer's default)
    framing: str | None = None
    background: Annotated[tuple[int, int, int] | None, NoDecode] = None
    # the callers' avatars (docs/avatars.md): a directory of .glb files served by id, and the size limit
    avatars: Path | None = Field(
        default=None, description="directory of server-side .glb avatars (id = file stem)")
    max_avatar_bytes: int = Field(
        default=16 * 1024 * 1024, gt=0, description="largest avatar accepted (bytes)")

    @field_validator("api_keys", mode="before")
    @classmethod
    def _key_list(cls, value: Any) -> Any:
        # A blank variable is most likely an empty secret substituted into the environment: refused
        # rather than read as "no keys", which would turn authentication off.
        if isinstance(value, str) and not value.strip():
            raise ValueError("is set but blank; unset it (or write []) to serve without authentication")
        return _split(value)

    @field_validator("cors_origins", mode="before")
    @classmethod
    def _origin_list(cls, value: Any) -> Any:
        return _split(value)

    @field_validator("background", mode="before")
    @classmethod
    def _rgb(cls, value: Any) -> Any:
        if isinstance(value, str) and not value.strip():
            return None
        value = _split(value)
        if isinstance(value, (list, tuple)) and len(value) != 3:
            raise ValueError(f"must be three integers 0..255 (r, g, b), got {len(value)} item(s)")
        return value

    @field_validator("api_keys")
    @classmethod
    def _keys(cls, keys: list[str]) -> list[str]:
        # An empty key would admit the empty token ("Authorization: Bearer "); a key with blanks
        # cannot arrive intact in a header.
        bad = [i for i, k in enumerate(keys) if not k.strip() or any(c.isspace() for c in k)]
        if bad:
            raise ValueError(f"key(s) {', '.join(str(i + 1) for i in bad)} of {len(keys)} are empty or "
                             "contain whitespace; a key must be a non-blank token")
        return keys

    @field_validator("cors_origins")
    @classmethod
    def _origins(cls, origins: list[str]) -> list[str]:
        if any(not o.strip() for o in origins):
            raise ValueError("an origin is empty (a stray comma?)")
        return origins

    @field_validator("max_frame_rate")
    @classmethod
    def _rate_range(cls, value: float, info: ValidationInfo) -> float:
        low = info.data.get("min_frame_rate")
        if low is not None and value < low:
            raise ValueError(f"{value:g} is below LIPSYNC_MIN_FRAME_RATE {low:g}")
        return value

    @field_validator("min_size", "max_size")
    @classmethod
    def _size_bound(cls, value: int, info: ValidationInfo) -> int:
        assert info.field_name is not None
        if value != cls.model_fields[info.field_name].default:
            r = _render_module()
            if not r.MIN_SIZE <= value <= r.MAX_SIZE:
                raise ValueError(f"{value} is outside the renderer's {r.MIN_SIZE}..{r.MAX_SIZE} px")
        low = info.data.get("min_size")
        if info.field_name == "max_size" and low is not None and value < low:
            raise ValueError(f"{value} is below LIPSYNC_MIN_SIZE {low}")
        return value

    @field_validator("default_size")
    @classmethod
    def _size(cls, value: int, info: ValidationInfo) -> int:
        if value != cls.model_fields["default_size"].default and (why := _render_fault(size=value)):
            raise ValueError(why)
        low, high = info.data.get("min_size"), info.data.get("max_size")
        if low is not None and high is not None and not low <= value <= high:
            raise ValueError(f"{value} is outside LIPSYNC_MIN_SIZE..LIPSYNC_MAX_SIZE ({low}..{high} px)")
        return value

    @field_validator("default_fps")
    @classmethod
    def _fps(cls, value: float) -> float:
        if value != cls.model_fields["default_fps"].default and (why := _render_fault(fps=value)):
            raise ValueError(why)
        return value

    @field_validator("framing")
    @classmethod
    def _framing(cls, value: str | None) -> str | None:
        if value is not None and (why := _render_fault(framing=value)):
            raise ValueError(why)
        return value

    @field_validator("background")
    @classmethod
    def _background(cls, value: tuple[int, int, int] | None) -> tuple[int, int, int] | None:
        if value is not None and (why := _render_fault(background=value)):
            raise ValueError(why)
        return value

    @property
    def text_limit(self) -> int:
        """Bytes a request without media may have (``max_text_bytes``, else derived from
        ``max_phones``): anything larger is a 413 before it is read to the end or decoded, so that
        no body costs the decoder more than the largest valid request does."""
        if self.max_text_bytes is not None:
            return min(self.max_text_bytes, self.max_body_bytes)
        return min(TEXT_BYTES_PER_PHONE * self.max_phones + 64 * 1024, self.max_body_bytes)


def setting_name(field: str, options: Collection[str] = ()) -> str:
    """How the operator wrote setting ``field``: its option when it is in ``options`` (the fields
    given on the command line), else its environment variable."""
    return OPTIONS[field] if field in options and field in OPTIONS else f"{ENV_PREFIX}{field.upper()}"


def settings_error(exc: ValidationError, options: Collection[str] = ()) -> InvalidInput:
    """One :class:`InvalidInput` for a pydantic ``ValidationError`` of :class:`Settings`: one
    :class:`FieldError` per bad setting, named as :func:`setting_name` does, with its value."""
    reasons: dict[str, list[str]] = {}
    for err in exc.errors():
        field = str(err["loc"][0]) if err["loc"] else "settings"
        msg = str(err["msg"]).removeprefix("Value error, ")
        value = err.get("input")
        # pydantic's own messages do not quote the value, ours do
        # (never a key's value: it would print a secret into the log)
        quiet = err["type"] == "value_error" or field == "api_keys" or isinstance(value, Mapping)
        shown = "" if quiet else f" (got {value!r})"
        reasons.setdefault(field, []).append(msg[:1].lower() + msg[1:] + shown)
    errors = [
        FieldError(setting_name(f, options) if f in Settings.model_fields else f, "; ".join(r))
        for f, r in reasons.items()
    ]
    return InvalidInput(f"{len(errors)} invalid setting(s)", errors)


def load_settings(**given: Any) -> Settings:
    """:class:`Settings` from the environment with ``given`` (the command-line options) on top; every
    bad value raises one :class:`InvalidInput` naming each (``--port`` where given as an option,
    else ``LIPSYNC_PORT``)."""
    try:
        return Settings(**given)
    except ValidationError as exc:
        raise settings_error(exc, given) from None
