"""The avatar of a render, as every transport sends it, and the server-side avatars as listed.

``render(..., avatar=...)`` takes the caller's own GLB (bytes, or a path to the file) or the id of a
server-side avatar (``GET /v1/avatars``). :func:`avatar_input` turns that argument into an
:class:`AvatarInput` once for all four clients: the REST clients send its ``glb`` as the multipart
part ``avatar`` (``model/gltf-binary``) or its ``id`` as the JSON field ``avatar``; the gRPC clients
fill ``RenderRequest.avatar_glb`` or ``avatar_id``. A local file that is missing, unreadable or not a
GLB is refused here, before anything is sent, with an :class:`InputError` naming the field
``avatar``; what only the server can judge (morph targets, textures, size limit) comes back as its
:class:`~lipsync_client.models.ProblemError`.

Standard library only, like :mod:`lipsync_client.models`.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .models import FieldProblem, LipsyncClientError

#: What ``avatar=`` accepts: GLB bytes, a path (``str`` or path-like) to a ``.glb``, or a server-side id.
AvatarLike = bytes | str | os.PathLike[str] | None

#: The first four bytes of every GLB (glTF 2.0 specification, section 4.4.3: the 12-byte header is
#: magic, version, length).
GLB_MAGIC = b"glTF"
GLB_MEDIA_TYPE = "model/gltf-binary"


class InputError(LipsyncClientError, ValueError):
    """The caller's own input was refused before any call: ``errors`` name the field and the reason,
    as a :class:`~lipsync_client.models.ProblemError` from the server would."""

    def __init__(self, detail: str, errors: Sequence[FieldProblem]) -> None:
        self.detail = detail
        self.errors: tuple[FieldProblem, ...] = tuple(errors)
        super().__init__(detail + "".join(f"\n  {e.field}: {e.reason}" for e in self.errors))


def _refused(reason: str) -> InputError:
    return InputError(f"bad avatar: {reason}", [FieldProblem("avatar", reason)])


@dataclass(frozen=True)
class AvatarInput:
    """Exactly one of ``glb`` (the caller's GLB bytes, checked to be one) and ``id`` (a server-side
    avatar's id)."""

    glb: bytes | None = None
    id: str | None = None


def check_glb(data: bytes, where: str = "the avatar") -> bytes:
    """``data`` if it starts as a GLB does (``glTF`` then version 2), else :class:`InputError`."""
    if len(data) < 12 or data[:4] != GLB_MAGIC:
        raise _refused(f"{where} is not a GLB (binary glTF 2.0): it starts with {data[:4]!r}, not "
                       f"{GLB_MAGIC!r}")
    (version,) = struct.unpack_from("<I", data, 4)
    if version != 2:
        raise _refused(f"{where} is glTF version {version}; the service reads version 2")
    return data


def _looks_like_path(text: str) -> bool:
    """Whether a ``str`` argument names a file rather than a server-side id. Ids are the stems of
    the server's ``.glb`` files, so they hold no path separator and no ``.glb`` suffix."""
    return (os.sep in text or "/" in text or text.lower().endswith((".glb", ".gltf"))
            or Path(text).is_file())


def avatar_input(avatar: AvatarLike) -> AvatarInput | None:
    """The avatar to send (module docstring), or ``None`` for the speaker's own face. ``bytes`` are
    a GLB; a path-like, or a ``str`` that looks like a path (``/`` in it, ``.glb`` at its end, or an
    existing file), is read; any other ``str`` is a server-side id."""
    if avatar is None:
        return None
    if isinstance(avatar, (bytes, bytearray, memoryview)):
        return AvatarInput(glb=check_glb(bytes(avatar)))
    if isinstance(avatar, str) and not _looks_like_path(avatar):
        if not avatar.strip():
            raise _refused("an avatar id is a non-empty string")
        return AvatarInput(id=avatar)
    if not isinstance(avatar, (str, os.PathLike)):
        raise TypeError(f"avatar: GLB bytes, a path or a server-side id, got {type(avatar).__name__}")
    path = Path(avatar)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise _refused(f"{path}: {exc.strerror or exc}") from exc
    return AvatarInput(glb=check_glb(data, str(path)))


@dataclass(frozen=True)
class Avatar:
    """A server-side avatar (``GET /v1/avatars``): its id and summary, or the ``error`` that makes
    its file unusable. ``drives``: which morph targets move its mouth (``arkit`` or ``oculus``)."""

    id: str
    name: str | None = None
    triangles: int | None = None
    targets: int | None = None
    arkit: list[str] = field(default_factory=list)
    oculus: list[str] = field(default_factory=list)
    drives: str | None = None
    error: str | None = None

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Avatar:
        def opt_int(key: str) -> int | None:
            value = data.get(key)
            return None if value is None else int(value)

        def opt_str(key: str) -> str | None:
            value = data.get(key)
            return None if value is None else str(value)

        return cls(str(data["id"]), opt_str("name"), opt_int("triangles"), opt_int("targets"),
                   [str(n) for n in data.get("arkit") or []], [str(n) for n in data.get("oculus") or []],
                   opt_str("drives"), opt_str("error"))

    @property
    def usable(self) -> bool:
        return self.error is None


def avatars_from_json(data: Mapping[str, Any]) -> list[Avatar]:
    """The body of ``GET /v1/avatars`` as :class:`Avatar` values."""
    return [Avatar.from_json(a) for a in data.get("avatars") or []]
