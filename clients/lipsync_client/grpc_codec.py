"""The protobuf side of the gRPC clients, free of I/O: typed arguments to ``lipsync.v1`` messages,
messages to the result dataclasses of :mod:`lipsync_client.models`, and a failed call's status and
trailing metadata to the :class:`~lipsync_client.models.ProblemError` it stands for. Shared by the
sync and async clients of :mod:`lipsync_client.grpc`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import grpc
from lipsync.api.proto.lipsync.v1 import lipsync_pb2 as pb

from .avatars import Avatar, AvatarLike, avatar_input
from .models import (
    Boundaries,
    Labels,
    PhoneBoundary,
    PhoneDuration,
    PhoneLike,
    PhoneWarning,
    ProblemError,
    Speaker,
    Trajectories,
    TrajectoryChunk,
    VisemeEvent,
    to_phone,
)
from .retry import parse_retry_after

AudioLike = bytes | str | os.PathLike[str] | None

PROBLEM_KEY = "lipsync-problem-bin"
SERVICE = "lipsync.v1.Lipsync"

#: HTTP status that a gRPC code stands for when the server sent no problem details.
HTTP_STATUS: dict[str, int] = {
    "INVALID_ARGUMENT": 400,
    "UNAUTHENTICATED": 401,
    "PERMISSION_DENIED": 403,
    "NOT_FOUND": 404,
    "RESOURCE_EXHAUSTED": 503,
    "UNAVAILABLE": 503,
    "DEADLINE_EXCEEDED": 504,
    "UNIMPLEMENTED": 501,
    "INTERNAL": 500,
    "UNKNOWN": 500,
    "CANCELLED": 499,
    "FAILED_PRECONDITION": 400,
    "OUT_OF_RANGE": 400,
}

def _utterance(
    phones: Sequence[PhoneLike] | None,
    labels: Labels | None,
    speaker: str | None,
    system: str,
    phone_set: str | None,
    frame_rate: float | None,
    language: str | None = None,
    approximate: bool | None = None,
) -> pb.Utterance:
    """The ``Utterance`` message; ``phone_set`` may be ``auto`` (the server guesses it), an unset
    ``language`` or ``approximate`` leaves the server's default (English; approximate)."""
    if (phones is None) == (labels is None):
        raise ValueError("give exactly one of phones and labels")
    u = pb.Utterance(speaker=speaker or "", system=system, phone_set=phone_set or "", language=language or "")
    if approximate is not None:  # unset: the server's default (true)
        u.approximate = bool(approximate)
    if frame_rate is not None:  # None: the clone's rate; an explicit 0 goes to the server to be refused
        u.frame_rate = float(frame_rate)
    if phones is not None:
        u.phones.CopyFrom(pb.PhoneList(phones=[_pb_phone(p) for p in phones]))
    else:
        assert labels is not None
        u.labels.CopyFrom(pb.Labels(format=labels.format, text=labels.text))
    return u


def _pb_phone(phone: PhoneLike) -> pb.Phone:
    p = to_phone(phone)
    if isinstance(p, PhoneDuration):
        return pb.Phone(phone=p.phone, duration=p.duration)
    return pb.Phone(phone=p.phone, start=p.start, end=p.end)


def _warnings(ws: Iterable[pb.PhoneWarning]) -> list[PhoneWarning]:
    """The approximated input symbols of an answer (``line`` 0 on the wire: none)."""
    return [PhoneWarning(w.field, w.symbol, list(w.phones), w.ipa, w.distance, w.reason, w.line or None)
            for w in ws]


def _events(visemes: Iterable[pb.VisemeEvent]) -> list[VisemeEvent]:
    return [VisemeEvent(v.viseme_id, v.offset, v.audio_offset_ticks) for v in visemes]


def _trajectories(t: pb.Trajectory) -> Trajectories:
    d = len(t.parameters)
    return Trajectories(
        t.speaker,
        t.system,
        t.frame_rate,
        list(t.parameters),
        t.start,
        _rows(t.values, t.num_frames, d),
        t.target or "parameters",  # what a server without targets answers, whatever was asked
        _events(t.visemes),
        _warnings(t.warnings),
    )


def _stream_options(
    speaker: str | None,
    system: str,
    phone_set: str | None,
    frame_rate: float | None,
    target: str,
    lookahead_s: float | None,
    language: str | None = None,
    approximate: bool | None = None,
) -> pb.StreamUtteranceRequest:
    opts = pb.StreamOptions(speaker=speaker or "", system=system, phone_set=phone_set or "", target=target,
                            language=language or "")
    if approximate is not None:  # unset: the server's default (true)
        opts.approximate = bool(approximate)
    if frame_rate is not None:
        opts.frame_rate = float(frame_rate)
    if lookahead_s is not None:
        opts.lookahead_s = float(lookahead_s)
    return pb.StreamUtteranceRequest(options=opts)


def _rows(values: Sequence[float], n: int, d: int) -> list[list[float]]:
    vals = list(values)
    return [vals[i * d : (i + 1) * d] for i in range(n)] if d else [[] for _ in range(n)]


class _ChunkReader:
    """Turns TrajectoryChunk messages into :class:`TrajectoryChunk`, carrying the first one's header
    (its ``target`` too: StreamTrajectories sets it on the first chunk only)."""

    def __init__(self) -> None:
        self.header: tuple[str, str, float, list[str], float, str] | None = None

    def __call__(self, m: pb.TrajectoryChunk) -> TrajectoryChunk:
        if self.header is None:
            self.header = (m.speaker, m.system, m.frame_rate, list(m.parameters), m.start,
                           m.target or "parameters")
        speaker, system, rate, params, start, target = self.header
        return TrajectoryChunk(
            m.first_frame,
            _rows(m.values, m.num_frames, len(params)),
            m.last,
            speaker,
            system,
            rate,
            params,
            start,
            m.target or target,
            _events(m.visemes),
            _warnings(m.warnings),
        )


def _boundaries(b: pb.BoundaryResponse) -> Boundaries:
    return Boundaries(
        b.speaker,
        b.system,
        [PhoneBoundary(p.phone, p.start, p.end, p.gesture_start, p.gesture_end) for p in b.phones],
        _warnings(b.warnings),
    )


def _speaker(s: pb.Speaker) -> Speaker:
    report = json.loads(s.report_json) if s.report_json else {}
    return Speaker(
        s.id,
        s.name,
        s.frame_rate,
        list(s.parameters),
        list(s.units),
        s.phone_set,
        list(s.systems),
        s.can_render,
        report if isinstance(report, dict) else {"summary": report},
    )


def _avatar(a: pb.Avatar) -> Avatar:
    """A ``ListAvatars`` entry; its unset optional fields are ``None``, as absent JSON keys are."""
    def opt(name: str) -> Any:
        return getattr(a, name) if a.HasField(name) else None

    return Avatar(a.id, opt("name"), opt("triangles"), opt("targets"), list(a.arkit), list(a.oculus),
                  opt("drives"), opt("error"))


def avatar_fields(avatar: AvatarLike) -> dict[str, Any]:
    """``RenderRequest``'s ``avatar_glb`` or ``avatar_id`` for ``render(avatar=...)``
    (:func:`~lipsync_client.avatars.avatar_input` checks it); none for the speaker's own face."""
    chosen = avatar_input(avatar)
    if chosen is None:
        return {}
    return {"avatar_glb": chosen.glb} if chosen.glb is not None else {"avatar_id": chosen.id}


def _audio(audio: AudioLike) -> bytes:
    if audio is None:
        return b""
    return audio if isinstance(audio, bytes) else Path(audio).read_bytes()


def _metadata_map(md: Any) -> dict[str, str | bytes]:
    return {k: v for k, v in (md or ())}


def status_code(exc: grpc.RpcError) -> str:
    """The name of a failed call's status code (``UNKNOWN`` when it has none)."""
    code = exc.code() if hasattr(exc, "code") else None
    return code.name if code is not None else "UNKNOWN"


def trailing(exc: grpc.RpcError) -> dict[str, str | bytes]:
    """A failed call's trailing metadata as a dict."""
    return _metadata_map(exc.trailing_metadata() if hasattr(exc, "trailing_metadata") else None)


def problem_from_rpc(exc: grpc.RpcError, attempts: int = 1) -> ProblemError:
    """The :class:`ProblemError` that a failed call stands for."""
    code = status_code(exc)
    meta = trailing(exc)
    retry_after = parse_retry_after(meta.get("retry-after"))
    raw = meta.get(PROBLEM_KEY)
    details = exc.details() if hasattr(exc, "details") else str(exc)
    err: ProblemError | None = None
    if raw is not None:
        try:
            data = json.loads(raw if isinstance(raw, (bytes, str)) else bytes(raw))
        except ValueError:
            data = None
        if isinstance(data, Mapping):
            err = ProblemError.from_problem(
                data, status=HTTP_STATUS.get(code, 500), code=code, retry_after=retry_after
            )
    if err is None:
        err = ProblemError(
            HTTP_STATUS.get(code, 500),
            code.replace("_", " ").capitalize(),
            details or code,
            code=code,
            retry_after=retry_after,
        )
    err.attempts = attempts
    return err
