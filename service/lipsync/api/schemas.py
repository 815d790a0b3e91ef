"""REST wire models (pydantic). They carry the examples that the generated OpenAPI schema (and so
``openapi.yaml``) shows, and convert to and from the domain dataclasses of :mod:`lipsync.core`."""

from __future__ import annotations

from typing import Annotated, Any

import msgspec
from pydantic import BaseModel, ConfigDict, Field, Strict, StrictBool, with_config
from typing_extensions import NotRequired, TypedDict

from .. import core
from ..errors import FieldError, InvalidInput
from ..labels import registry as label_formats
from ..rigs import registry as targets
from .wire import speaker_fields


def _examples(examples: list[Any]) -> dict[str, Any]:
    return {"examples": examples}


#: phmm | hmm | conc | tda (the paper's systems), or another system the speaker lists
#: (``GET /v1/speakers/{id}``: ``systems``, e.g. ``phmm_iter1``); the core checks it against the clone.
System = str
#: A label format and an output target: strings that the core checks against their registries
#: (lipsync.labels.registry, lipsync.rigs.registry) at request time, so that a format or target
#: registered at run time is accepted; the schema's enum lists the ones registered when the schema is
#: made (not at import: a test's toy format registered before the first import must not stay).
LabelFormat = str
Target = str


def _label_format_schema(s: dict[str, Any]) -> None:
    s["enum"] = list(label_formats.names())
    s["description"] = ", ".join(f.description for f in label_formats.formats())


def _target_schema(s: dict[str, Any]) -> None:
    s["enum"] = list(targets.names())
    s["description"] = " | ".join(targets.get(n).description for n in targets.names()) + "; docs/avatars.md"

_PHONES_EXAMPLE = [
    {"phone": "pau", "start": 0.0, "end": 0.22},
    {"phone": "dh", "start": 0.22, "end": 0.257},
    {"phone": "ah", "start": 0.257, "end": 0.33},
    {"phone": "pau", "start": 0.33, "end": 0.5},
]
_HTK_EXAMPLE = "0 2200000 pau\n2200000 2570000 dh\n2570000 3300000 ah\n3300000 5000000 pau\n"


# A TypedDict rather than a model: pydantic then makes no object per phone (half the parse time).
@with_config(
    ConfigDict(
        extra="forbid",
        json_schema_extra=_examples(
            [{"phone": "dh", "start": 0.22, "end": 0.257}, {"phone": "dh", "duration": 0.037}]
        ),
    )
)
class PhoneIn(TypedDict):
    """One phone: timed (``start`` and ``end``, seconds from the start of the audio) or by
    ``duration`` (phones given so follow each other from 0). All phones of a request use one form."""

    phone: Annotated[str, Field(description="symbol in the request's phone set")]
    start: NotRequired[Annotated[float | None, Strict(), Field(description="onset (s)")]]
    end: NotRequired[Annotated[float | None, Strict(), Field(description="offset (s)")]]
    duration: NotRequired[
        Annotated[float | None, Strict(), Field(description="duration (s), instead of start and end")]
    ]


def domain_phones(phones: list[PhoneIn]) -> core.TimedPhones | list[core.PhoneSpec]:
    """Timed phones as :class:`core.TimedPhones` (three lists, no object per phone); any other form
    as :class:`core.PhoneSpec` objects, which the core checks one by one."""
    start = [p.get("start") for p in phones]
    end = [p.get("end") for p in phones]
    if None in start or None in end or any("duration" in p for p in phones):
        return [core.PhoneSpec(p["phone"], p.get("start"), p.get("end"), p.get("duration")) for p in phones]
    return core.TimedPhones([p["phone"] for p in phones], start, end)  # type: ignore[arg-type]


class Labels(BaseModel):
    model_config = ConfigDict(
        extra="forbid", json_schema_extra=_examples([{"format": "htk", "text": _HTK_EXAMPLE}])
    )
    format: LabelFormat = Field(json_schema_extra=_label_format_schema)
    text: str


class UtteranceIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    speaker: str | None = Field(
        None, min_length=1, description="speaker id; default: the server's default speaker"
    )
    system: System | None = Field(
        None,
        max_length=64,
        description="trajectory formation system: phmm, hmm, conc or tda, or another one the speaker "
        "lists (GET /v1/speakers/{id}: systems, e.g. phmm_iter1 after one phasing iteration); default: "
        "the speaker's default system (chosen by cross-validation when the clone was built; else phmm)",
    )
    phone_set: str | None = Field(
        None,
        min_length=1,
        description="phone set of the symbols (internal, arpabet, festival, "
        "xsampa, espeak, ipa, or auto: detected where unambiguous); default depends on the input",
    )
    language: str | None = Field(
        None,
        min_length=1,
        max_length=64,
        description="BCP-47 tag of the language the symbols are read in (espeak-ng mnemonics per "
        "voice; English readings of IPA and X-SAMPA only for en); default English",
    )
    approximate: StrictBool = Field(
        True,
        description="map IPA, X-SAMPA and espeak-ng symbols outside the phone table to the nearest "
        "phone by articulatory features, each listed in the response's warnings; false refuses them",
    )
    # strict numbers here and below: JSON true or "512" is a fault, not 1 Hz or 512 px
    frame_rate: Annotated[float | None, Strict()] = Field(
        None, description="output frame rate (Hz); default: the clone's"
    )
    phones: list[PhoneIn] | None = Field(None, description="timed phones, or phones with durations, in order")
    labels: Labels | None = Field(None, description="instead of phones: a TTS front end's label text")

    def utterance_fields(self) -> dict[str, Any]:
        phones = domain_phones(self.phones) if self.phones is not None else None
        labels = core.LabelText(self.labels.format, self.labels.text) if self.labels is not None else None
        return {
            "phones": phones,
            "labels": labels,
            "speaker": self.speaker,
            "system": self.system,
            "phone_set": self.phone_set,
            "frame_rate": self.frame_rate,
            "language": self.language,
            "approximate": self.approximate,
        }


class TrajectoryIn(UtteranceIn):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra=_examples(
            [
                {"speaker": "jd3", "system": "phmm", "phones": _PHONES_EXAMPLE},
                {"labels": {"format": "htk", "text": _HTK_EXAMPLE}, "frame_rate": 100.0},
            ]
        ),
    )

    target: Target = Field(targets.DEFAULT, json_schema_extra=_target_schema)

    idle: Annotated[bool | None, Strict()] = Field(
        None, description="target arkit: idle blinks and gaze in the eye shapes and a `head` rotation "
                          "(default true)")
    seed: Annotated[int | None, Strict()] = Field(
        None, ge=0, lt=2**31, description="seed of the idle behaviour (default 0)")

    def to_domain(self) -> core.TrajectoryRequest:
        return core.TrajectoryRequest(**self.utterance_fields(), target=self.target, idle=self.idle,
                                      seed=self.seed)


class BoundaryIn(UtteranceIn):
    model_config = ConfigDict(
        extra="forbid", json_schema_extra=_examples([{"speaker": "jd3", "phones": _PHONES_EXAMPLE}])
    )

    def to_domain(self) -> core.BoundaryRequest:
        return core.BoundaryRequest(**self.utterance_fields())


class RenderIn(UtteranceIn):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra=_examples([{"speaker": "jd3", "phones": _PHONES_EXAMPLE, "size": 512, "fps": 25}]),
    )
    size: Annotated[int | None, Strict()] = Field(
        None, description="frame width and height in pixels (256-1080, default 512)"
    )
    fps: Annotated[float | None, Strict()] = Field(
        None, description="video frame rate: 25, 30, 50 or 60 (default 25)"
    )
    audio: str | None = Field(None, description="base64 of a PCM WAV file to mux")
    avatar: str | None = Field(
        None, description="id of a server-side avatar (GET /v1/avatars) to render instead of the "
                          "face; upload your own as the multipart part `avatar`")
    idle: Annotated[bool | None, Strict()] = Field(
        None, description="idle behaviour: blinks, gaze shifts, head motion (default true)")
    seed: Annotated[int | None, Strict()] = Field(
        None, ge=0, lt=2**31, description="seed of the idle behaviour (default 0): same seed, same video")

    def to_domain(self, audio: bytes | None = None, avatar: bytes | None = None) -> core.RenderRequest:
        if audio is not None and self.audio is not None:
            raise InvalidInput(
                "the audio is given twice: as a multipart part and as base64 in the request",
                [FieldError("audio", "give the audio once: the multipart part or the JSON field")],
            )
        if audio is None and self.audio is not None:
            audio = core.decode_base64_audio(self.audio)
        return core.RenderRequest(**self.utterance_fields(), size=self.size, fps=self.fps, audio=audio,
                                  avatar=avatar, avatar_id=self.avatar, idle=self.idle, seed=self.seed)


class VisemeEventOut(BaseModel):
    viseme_id: int = Field(description="Azure viseme id, 0-21")
    offset: float = Field(description="audio offset (s)")
    audio_offset_ticks: int = Field(description="audio offset in 100-ns ticks (Azure's unit)")


class PhoneWarningOut(BaseModel):
    field: str = Field(description="where the symbol is: phones/<i>, labels (with line) or labels/<item>")
    line: int | None = Field(None, description="1-based line of a label text")
    symbol: str = Field(description="the input symbol")
    phones: list[str] = Field(description="the internal phones it became")
    ipa: str = Field(description="the symbol as IPA")
    distance: float = Field(description="weighted articulatory-feature distance (docs/formats.md)")
    reason: str = Field(description="per segment: the phone chosen and the features that differ")


class TrajectoryOut(BaseModel):
    model_config = ConfigDict(
        json_schema_extra=_examples(
            [
                {
                    "speaker": "jd3",
                    "system": "phmm",
                    "frame_rate": 50.0,
                    "parameters": ["jaw", "lips1", "lips2"],
                    "start": 0.0,
                    "frames": [[0.1, -0.2, 0.0], [0.12, -0.18, 0.01]],
                }
            ]
        )
    )
    speaker: str
    system: str
    frame_rate: float
    parameters: list[str]
    start: float = Field(description="time (s) of the first frame; frame t is at start + t / frame_rate")
    frames: list[list[float]] = Field(description="one row per frame, one column per parameter")
    target: str = Field("parameters", description="the request's target; `parameters` names the columns")
    head: list[list[float]] | None = Field(
        None, description="arkit with idle behaviour: the head rotation per frame, [yaw, pitch, roll] in "
                          "radians (yaw towards the image right, pitch up, roll counter-clockwise)")
    events: list[VisemeEventOut] = Field(
        default_factory=list, description="Azure viseme events (target azure)"
    )
    warnings: list[PhoneWarningOut] = Field(
        default_factory=list, description="input symbols approximated by articulatory features"
    )


class PhoneBoundaryOut(BaseModel):
    phone: str
    start: float = Field(description="acoustic onset (s)")
    end: float = Field(description="acoustic offset (s)")
    gesture_start: float = Field(description="predicted gestural onset (s)")
    gesture_end: float = Field(description="predicted gestural offset (s)")
    lag: float = Field(description="gesture_start - start (s)")


class BoundariesOut(BaseModel):
    model_config = ConfigDict(
        json_schema_extra=_examples(
            [
                {
                    "speaker": "jd3",
                    "system": "phmm",
                    "phones": [
                        {
                            "phone": "dh",
                            "start": 0.22,
                            "end": 0.257,
                            "gesture_start": 0.24,
                            "gesture_end": 0.28,
                            "lag": 0.02,
                        }
                    ],
                }
            ]
        )
    )
    speaker: str
    system: str
    phones: list[PhoneBoundaryOut]
    warnings: list[PhoneWarningOut] = Field(
        default_factory=list, description="input symbols approximated by articulatory features"
    )


_SPEAKER_EXAMPLE = {
    "id": "jd3",
    "name": "jd3",
    "frame_rate": 50.0,
    "parameters": ["jaw", "lips1"],
    "units": ["mm", "mm"],
    "phone_set": "arpabet",
    "systems": ["phmm", "hmm", "conc", "tda"],
    "can_render": True,
    "report": {"rmse": 0.8, "correlation": 0.87},
}


class SpeakerOut(BaseModel):
    model_config = ConfigDict(
        json_schema_extra=_examples(
            [
                {
                    "id": "jd3",
                    "name": "jd3",
                    "frame_rate": 50.0,
                    "parameters": ["jaw", "lips1"],
                    "units": ["mm", "mm"],
                    "phone_set": "arpabet",
                    "systems": ["phmm", "hmm", "conc", "tda"],
                    "can_render": True,
                    "report": {"rmse": 0.8, "correlation": 0.87},
                }
            ]
        )
    )
    id: str
    name: str
    frame_rate: float
    parameters: list[str]
    units: list[str]
    phone_set: str
    systems: list[str]
    can_render: bool
    report: dict[str, Any] = Field(description="summary of the clone's evaluation report")

    @classmethod
    def from_domain(cls, s: core.SpeakerInfo) -> SpeakerOut:
        return cls(**speaker_fields(s))


class SpeakersOut(BaseModel):
    model_config = ConfigDict(
        json_schema_extra=_examples([{"default": "jd3", "speakers": [_SPEAKER_EXAMPLE]}])
    )  # type: ignore[index]
    default: str
    speakers: list[SpeakerOut]


class AvatarOut(BaseModel):
    id: str
    name: str | None = None
    triangles: int | None = None
    targets: int | None = None
    arkit: list[str] = Field(default_factory=list, description="ARKit morph targets it has")
    oculus: list[str] = Field(default_factory=list, description="Oculus visemes it has")
    drives: str | None = Field(None, description="what moves its mouth: arkit or oculus")
    error: str | None = Field(None, description="why the file cannot be used, if it cannot")


class AvatarsOut(BaseModel):
    avatars: list[AvatarOut]


class FieldErrorOut(BaseModel):
    field: str
    reason: str
    line: int | None = None


class Problem(BaseModel):
    """RFC 7807 problem details."""

    model_config = ConfigDict(
        json_schema_extra=_examples(
            [
                {
                    "type": "https://lipsync.dev/problems/unknown-phone",
                    "title": "Unknown phone symbol",
                    "status": 422,
                    "detail": "2 unknown phone symbol(s)",
                    "errors": [{"field": "phones/1/phone", "reason": "unknown symbol 'xx'"}],
                }
            ]
        )
    )
    type: str
    title: str
    status: int
    detail: str
    errors: list[FieldErrorOut] = []


class Health(BaseModel):
    model_config = ConfigDict(json_schema_extra=_examples([{"status": "ok"}]))
    status: str


class Capability(BaseModel):
    model_config = ConfigDict(extra="allow")
    state: str = Field(description="clones: ready; renderer: starting | ready | failed | disabled")
    error: str | None = Field(None, description="why the capability failed (renderer)")


class Ready(BaseModel):
    model_config = ConfigDict(
        extra="allow",
        json_schema_extra=_examples([{
            "ready": True, "require": ["clones"],
            "capabilities": {"clones": {"state": "ready", "speakers": ["jd3"]},
                             "renderer": {"state": "starting"}},
            "speakers": ["jd3"], "renderer": "starting"}]),
    )
    ready: bool = Field(description="not draining, and every required capability ready")
    require: list[str] = Field(["clones"],
                               description="the capabilities asked for (?require=clones,renderer)")
    capabilities: dict[str, Capability] = Field(default_factory=dict)
    speakers: list[str]
    renderer: str = Field(description="the renderer's state (as capabilities.renderer.state)")


# ---------------------------------------------------------------------------------------------------
# fast decoding of the usual request body (msgspec), pydantic for everything else
#
# A trajectory or boundary request with timed phones only is decoded by msgspec straight from the
# JSON bytes (a third of pydantic's time, which was the largest cost of a request after synthesis).
# The Structs below accept a subset of what TrajectoryIn / BoundaryIn accept (strict types, every
# phone with numeric start and end, no labels, no unknown field): any body they refuse goes to
# pydantic, whose errors are the ones clients see. tests/api/test_rest_fast_decode.py checks that
# whatever they accept, pydantic accepts as the same request.


class _TimedPhone(msgspec.Struct, forbid_unknown_fields=True, gc=False):  # no cycles: not GC-tracked
    phone: str
    start: float
    end: float


_Name = Annotated[str, msgspec.Meta(min_length=1)]  # "" is a fault, as for pydantic's min_length=1


class _Fast(msgspec.Struct, forbid_unknown_fields=True, gc=False):
    phones: list[_TimedPhone]
    speaker: _Name | None = None
    system: System | None = None
    phone_set: _Name | None = None
    frame_rate: float | None = None
    language: Annotated[str, msgspec.Meta(min_length=1, max_length=64)] | None = None
    approximate: bool = True


class _FastTrajectory(_Fast, forbid_unknown_fields=True, gc=False):
    target: Target = "parameters"


_DECODERS: dict[type[BaseModel], msgspec.json.Decoder[Any]] = {
    TrajectoryIn: msgspec.json.Decoder(_FastTrajectory),
    BoundaryIn: msgspec.json.Decoder(_Fast),
}


def fast_request(model: type[BaseModel], body: bytes) -> core.TrajectoryRequest | core.BoundaryRequest | None:
    """The domain request of a JSON ``body`` for ``model`` (TrajectoryIn or BoundaryIn) when it is
    the usual form (see above), else ``None``: then parse it with pydantic."""
    dec = _DECODERS.get(model)
    if dec is None:
        return None
    try:
        r = dec.decode(body)
    except (msgspec.ValidationError, msgspec.DecodeError):
        return None
    ph = r.phones
    phones = core.TimedPhones([p.phone for p in ph], [p.start for p in ph], [p.end for p in ph])
    if isinstance(r, _FastTrajectory):
        return core.TrajectoryRequest(phones=phones, speaker=r.speaker, system=r.system,
                                      phone_set=r.phone_set, frame_rate=r.frame_rate, target=r.target,
                                      language=r.language, approximate=r.approximate)
    return core.BoundaryRequest(phones=phones, speaker=r.speaker, system=r.system, phone_set=r.phone_set,
                                frame_rate=r.frame_rate, language=r.language, approximate=r.approximate)
