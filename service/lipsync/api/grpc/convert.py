"""gRPC messages <-> domain objects (:mod:`lipsync.core`): the utterance of a request, a speaker, a
server-side avatar, viseme events."""

from __future__ import annotations

import json
from collections.abc import Iterable
from typing import Any

from ...core import LabelText, PhoneSpec, SpeakerInfo, TimedPhones
from ...errors import FieldError, InvalidInput
from ..proto.lipsync.v1 import lipsync_pb2 as pb
from ..wire import speaker_fields


def utterance_fields(u: pb.Utterance) -> dict[str, Any]:
    which = u.WhichOneof("input")
    phones: TimedPhones | list[PhoneSpec] | None = None
    labels = None
    if which == "phones" and not any(p.HasField("duration") for p in u.phones.phones):
        ps = u.phones.phones  # all timed: three lists, no object per phone (lipsync.core.TimedPhones)
        phones = TimedPhones([p.phone for p in ps], [p.start for p in ps], [p.end for p in ps])
    elif which == "phones":
        specs: list[PhoneSpec] = []
        phones = specs
        both = [
            FieldError(f"phones/{i}/duration", "give start and end, or duration, not both")
            for i, p in enumerate(u.phones.phones)
            if p.HasField("duration") and (p.start or p.end)  # proto3: 0 is "unset"
        ]
        if both:
            raise InvalidInput(f"{len(both)} phone(s) with both a duration and times", both)
        for p in u.phones.phones:
            if p.HasField("duration"):
                specs.append(PhoneSpec(p.phone, duration=p.duration))
            else:
                specs.append(PhoneSpec(p.phone, start=p.start, end=p.end))
    elif which == "labels":
        labels = LabelText(u.labels.format, u.labels.text)
    return {
        "phones": phones,
        "labels": labels,
        "speaker": u.speaker or None,
        "system": u.system or None,
        "phone_set": u.phone_set or None,
        # unset: the clone's rate; a value (0 included) is checked by the core, as over REST
        "frame_rate": u.frame_rate if u.HasField("frame_rate") else None,
        "language": u.language or None,
        "approximate": u.approximate if u.HasField("approximate") else True,
    }


def warnings_pb(warnings: Iterable[Any]) -> list[Any]:
    """Approximated symbols (:class:`lipsync.phones.Approximation`) as ``lipsync.v1.PhoneWarning``."""
    return [pb.PhoneWarning(field=w.field, line=w.line or 0, symbol=w.symbol, phones=list(w.phones),
                            ipa=w.ipa, distance=w.distance, reason=w.reason) for w in warnings]


def events_pb(events: Iterable[Any]) -> list[Any]:
    """Viseme events (:class:`lipsync.rigs.VisemeEvent`) as ``lipsync.v1.VisemeEvent`` messages."""
    return [pb.VisemeEvent(viseme_id=e.viseme_id, offset=e.offset, audio_offset_ticks=e.audio_offset_ticks)
            for e in events]


def speaker_pb(s: SpeakerInfo) -> pb.Speaker:
    fields = speaker_fields(s)
    report = fields.pop("report")
    return pb.Speaker(**fields, report_json=json.dumps(report))


def avatar_pb(a: dict[str, Any]) -> pb.Avatar:
    """One entry of ``LipsyncService.avatars()`` (the fields of REST's ``AvatarOut``); an absent
    value stays unset."""
    return pb.Avatar(**{k: v for k, v in a.items() if v is not None})

