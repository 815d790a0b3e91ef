"""``StreamUtterance`` (bidirectional): the live trajectory stream over gRPC (docs/avatars.md). The
first request carries ``options`` (and maybe phones), later ones phones only (``options`` again is
refused), ``end`` (or the end of the request stream) finishes; the service's normaliser checks the
phones (:class:`lipsync.core.prepare.StreamPhones`)."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Any

from ...core import LipsyncService, PhoneSpec
from ...errors import FieldError, InvalidInput
from ...streaming import StreamOptions
from ..proto.lipsync.v1 import lipsync_pb2 as pb
from ..wire import stream_header
from .convert import events_pb, warnings_pb


def stream_options(o: pb.StreamOptions) -> StreamOptions:
    return StreamOptions(
        speaker=o.speaker or None,
        system=o.system or None,
        phone_set=o.phone_set or None,
        # unset: the clone's rate; a value (0 included) is checked by the core, as over REST
        frame_rate=o.frame_rate if o.HasField("frame_rate") else None,
        target=o.target or "parameters",
        lookahead_s=o.lookahead_s if o.HasField("lookahead_s") else None,
        language=o.language or None,
        approximate=o.approximate if o.HasField("approximate") else True,
        idle=o.idle if o.HasField("idle") else True,
        seed=o.seed if o.HasField("seed") else None,
    )


def phone_specs(phones: Iterable[Any]) -> list[PhoneSpec]:
    # proto3 cannot tell an unset start/end from 0: with a duration, a nonzero one is "given",
    # which the live stream refuses as the unary calls do
    return [
        PhoneSpec(p.phone, start=p.start or None, end=p.end or None, duration=p.duration)
        if p.HasField("duration")
        else PhoneSpec(p.phone, start=p.start, end=p.end)
        for p in phones
    ]


def stream_utterance(service: LipsyncService, requests: Iterable[Any]) -> Iterator[pb.TrajectoryChunk]:
    """The ``TrajectoryChunk`` answers to ``requests``, the first with the header fields."""
    it = iter(requests)
    first = next(it, None)
    if first is None or not first.HasField("options"):
        raise InvalidInput(
            "the first message must carry the options", [FieldError("options", "required first")]
        )
    live = service.open_stream(stream_options(first.options))
    sent_header = False

    def message(chunk: Any) -> pb.TrajectoryChunk:
        nonlocal sent_header
        out = chunk.output
        msg = pb.TrajectoryChunk(
            first_frame=chunk.first_frame,
            num_frames=out.frames.shape[0],
            values=out.frames.ravel().tolist(),
            last=chunk.final,
            times=out.times.tolist(),
            target=out.target,
            visemes=events_pb(out.events),
            warnings=warnings_pb(chunk.warnings),
            head=[] if chunk.head is None else chunk.head.ravel().tolist(),
        )
        if not sent_header:
            h = stream_header(live)
            msg.speaker, msg.system = h["speaker"], h["system"]
            msg.frame_rate, msg.start = h["frame_rate"], h["start"]
            msg.parameters.extend(h["names"])
            sent_header = True
        return msg

    req = first
    while True:
        if len(req.phones):
            chunk = live.feed(phone_specs(req.phones))
            if len(chunk) or chunk.output.events or chunk.warnings or not sent_header:
                yield message(chunk)
        if req.end:
            break
        req = next(it, None)
        if req is None:
            break
        if req.HasField("options"):
            raise InvalidInput(
                "options go in the first message only",
                [FieldError("options", "allowed in the first message only")],
            )
    yield message(live.finish())
