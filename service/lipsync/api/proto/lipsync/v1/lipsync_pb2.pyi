from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Phone(_message.Message):
    __slots__ = ("phone", "start", "end", "duration")
    PHONE_FIELD_NUMBER: _ClassVar[int]
    START_FIELD_NUMBER: _ClassVar[int]
    END_FIELD_NUMBER: _ClassVar[int]
    DURATION_FIELD_NUMBER: _ClassVar[int]
    phone: str
    start: float
    end: float
    duration: float
    def __init__(self, phone: _Optional[str] = ..., start: _Optional[float] = ..., end: _Optional[float] = ..., duration: _Optional[float] = ...) -> None: ...

class Labels(_message.Message):
    __slots__ = ("format", "text")
    FORMAT_FIELD_NUMBER: _ClassVar[int]
    TEXT_FIELD_NUMBER: _ClassVar[int]
    format: str
    text: str
    def __init__(self, format: _Optional[str] = ..., text: _Optional[str] = ...) -> None: ...

class PhoneList(_message.Message):
    __slots__ = ("phones",)
    PHONES_FIELD_NUMBER: _ClassVar[int]
    phones: _containers.RepeatedCompositeFieldContainer[Phone]
    def __init__(self, phones: _Optional[_Iterable[_Union[Phone, _Mapping]]] = ...) -> None: ...

class Utterance(_message.Message):
    __slots__ = ("speaker", "system", "phone_set", "frame_rate", "phones", "labels", "language", "approximate")
    SPEAKER_FIELD_NUMBER: _ClassVar[int]
    SYSTEM_FIELD_NUMBER: _ClassVar[int]
    PHONE_SET_FIELD_NUMBER: _ClassVar[int]
    FRAME_RATE_FIELD_NUMBER: _ClassVar[int]
    PHONES_FIELD_NUMBER: _ClassVar[int]
    LABELS_FIELD_NUMBER: _ClassVar[int]
    LANGUAGE_FIELD_NUMBER: _ClassVar[int]
    APPROXIMATE_FIELD_NUMBER: _ClassVar[int]
    speaker: str
    system: str
    phone_set: str
    frame_rate: float
    phones: PhoneList
    labels: Labels
    language: str
    approximate: bool
    def __init__(self, speaker: _Optional[str] = ..., system: _Optional[str] = ..., phone_set: _Optional[str] = ..., frame_rate: _Optional[float] = ..., phones: _Optional[_Union[PhoneList, _Mapping]] = ..., labels: _Optional[_Union[Labels, _Mapping]] = ..., language: _Optional[str] = ..., approximate: _Optional[bool] = ...) -> None: ...

class PhoneWarning(_message.Message):
    __slots__ = ("field", "line", "symbol", "phones", "ipa", "distance", "reason")
    FIELD_FIELD_NUMBER: _ClassVar[int]
    LINE_FIELD_NUMBER: _ClassVar[int]
    SYMBOL_FIELD_NUMBER: _ClassVar[int]
    PHONES_FIELD_NUMBER: _ClassVar[int]
    IPA_FIELD_NUMBER: _ClassVar[int]
    DISTANCE_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    field: str
    line: int
    symbol: str
    phones: _containers.RepeatedScalarFieldContainer[str]
    ipa: str
    distance: float
    reason: str
    def __init__(self, field: _Optional[str] = ..., line: _Optional[int] = ..., symbol: _Optional[str] = ..., phones: _Optional[_Iterable[str]] = ..., ipa: _Optional[str] = ..., distance: _Optional[float] = ..., reason: _Optional[str] = ...) -> None: ...

class TrajectoryRequest(_message.Message):
    __slots__ = ("utterance", "chunk_frames", "target", "idle", "seed")
    UTTERANCE_FIELD_NUMBER: _ClassVar[int]
    CHUNK_FRAMES_FIELD_NUMBER: _ClassVar[int]
    TARGET_FIELD_NUMBER: _ClassVar[int]
    IDLE_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    utterance: Utterance
    chunk_frames: int
    target: str
    idle: bool
    seed: int
    def __init__(self, utterance: _Optional[_Union[Utterance, _Mapping]] = ..., chunk_frames: _Optional[int] = ..., target: _Optional[str] = ..., idle: _Optional[bool] = ..., seed: _Optional[int] = ...) -> None: ...

class Trajectory(_message.Message):
    __slots__ = ("speaker", "system", "frame_rate", "parameters", "start", "num_frames", "values", "target", "visemes", "head", "warnings")
    SPEAKER_FIELD_NUMBER: _ClassVar[int]
    SYSTEM_FIELD_NUMBER: _ClassVar[int]
    FRAME_RATE_FIELD_NUMBER: _ClassVar[int]
    PARAMETERS_FIELD_NUMBER: _ClassVar[int]
    START_FIELD_NUMBER: _ClassVar[int]
    NUM_FRAMES_FIELD_NUMBER: _ClassVar[int]
    VALUES_FIELD_NUMBER: _ClassVar[int]
    TARGET_FIELD_NUMBER: _ClassVar[int]
    VISEMES_FIELD_NUMBER: _ClassVar[int]
    HEAD_FIELD_NUMBER: _ClassVar[int]
    WARNINGS_FIELD_NUMBER: _ClassVar[int]
    speaker: str
    system: str
    frame_rate: float
    parameters: _containers.RepeatedScalarFieldContainer[str]
    start: float
    num_frames: int
    values: _containers.RepeatedScalarFieldContainer[float]
    target: str
    visemes: _containers.RepeatedCompositeFieldContainer[VisemeEvent]
    head: _containers.RepeatedScalarFieldContainer[float]
    warnings: _containers.RepeatedCompositeFieldContainer[PhoneWarning]
    def __init__(self, speaker: _Optional[str] = ..., system: _Optional[str] = ..., frame_rate: _Optional[float] = ..., parameters: _Optional[_Iterable[str]] = ..., start: _Optional[float] = ..., num_frames: _Optional[int] = ..., values: _Optional[_Iterable[float]] = ..., target: _Optional[str] = ..., visemes: _Optional[_Iterable[_Union[VisemeEvent, _Mapping]]] = ..., head: _Optional[_Iterable[float]] = ..., warnings: _Optional[_Iterable[_Union[PhoneWarning, _Mapping]]] = ...) -> None: ...

class TrajectoryChunk(_message.Message):
    __slots__ = ("speaker", "system", "frame_rate", "parameters", "start", "first_frame", "num_frames", "values", "last", "target", "visemes", "times", "warnings", "head")
    SPEAKER_FIELD_NUMBER: _ClassVar[int]
    SYSTEM_FIELD_NUMBER: _ClassVar[int]
    FRAME_RATE_FIELD_NUMBER: _ClassVar[int]
    PARAMETERS_FIELD_NUMBER: _ClassVar[int]
    START_FIELD_NUMBER: _ClassVar[int]
    FIRST_FRAME_FIELD_NUMBER: _ClassVar[int]
    NUM_FRAMES_FIELD_NUMBER: _ClassVar[int]
    VALUES_FIELD_NUMBER: _ClassVar[int]
    LAST_FIELD_NUMBER: _ClassVar[int]
    TARGET_FIELD_NUMBER: _ClassVar[int]
    VISEMES_FIELD_NUMBER: _ClassVar[int]
    TIMES_FIELD_NUMBER: _ClassVar[int]
    WARNINGS_FIELD_NUMBER: _ClassVar[int]
    HEAD_FIELD_NUMBER: _ClassVar[int]
    speaker: str
    system: str
    frame_rate: float
    parameters: _containers.RepeatedScalarFieldContainer[str]
    start: float
    first_frame: int
    num_frames: int
    values: _containers.RepeatedScalarFieldContainer[float]
    last: bool
    target: str
    visemes: _containers.RepeatedCompositeFieldContainer[VisemeEvent]
    times: _containers.RepeatedScalarFieldContainer[float]
    warnings: _containers.RepeatedCompositeFieldContainer[PhoneWarning]
    head: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, speaker: _Optional[str] = ..., system: _Optional[str] = ..., frame_rate: _Optional[float] = ..., parameters: _Optional[_Iterable[str]] = ..., start: _Optional[float] = ..., first_frame: _Optional[int] = ..., num_frames: _Optional[int] = ..., values: _Optional[_Iterable[float]] = ..., last: _Optional[bool] = ..., target: _Optional[str] = ..., visemes: _Optional[_Iterable[_Union[VisemeEvent, _Mapping]]] = ..., times: _Optional[_Iterable[float]] = ..., warnings: _Optional[_Iterable[_Union[PhoneWarning, _Mapping]]] = ..., head: _Optional[_Iterable[float]] = ...) -> None: ...

class VisemeEvent(_message.Message):
    __slots__ = ("viseme_id", "offset", "audio_offset_ticks")
    VISEME_ID_FIELD_NUMBER: _ClassVar[int]
    OFFSET_FIELD_NUMBER: _ClassVar[int]
    AUDIO_OFFSET_TICKS_FIELD_NUMBER: _ClassVar[int]
    viseme_id: int
    offset: float
    audio_offset_ticks: int
    def __init__(self, viseme_id: _Optional[int] = ..., offset: _Optional[float] = ..., audio_offset_ticks: _Optional[int] = ...) -> None: ...

class StreamOptions(_message.Message):
    __slots__ = ("speaker", "system", "phone_set", "frame_rate", "target", "lookahead_s", "language", "approximate", "idle", "seed")
    SPEAKER_FIELD_NUMBER: _ClassVar[int]
    SYSTEM_FIELD_NUMBER: _ClassVar[int]
    PHONE_SET_FIELD_NUMBER: _ClassVar[int]
    FRAME_RATE_FIELD_NUMBER: _ClassVar[int]
    TARGET_FIELD_NUMBER: _ClassVar[int]
    LOOKAHEAD_S_FIELD_NUMBER: _ClassVar[int]
    LANGUAGE_FIELD_NUMBER: _ClassVar[int]
    APPROXIMATE_FIELD_NUMBER: _ClassVar[int]
    IDLE_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    speaker: str
    system: str
    phone_set: str
    frame_rate: float
    target: str
    lookahead_s: float
    language: str
    approximate: bool
    idle: bool
    seed: int
    def __init__(self, speaker: _Optional[str] = ..., system: _Optional[str] = ..., phone_set: _Optional[str] = ..., frame_rate: _Optional[float] = ..., target: _Optional[str] = ..., lookahead_s: _Optional[float] = ..., language: _Optional[str] = ..., approximate: _Optional[bool] = ..., idle: _Optional[bool] = ..., seed: _Optional[int] = ...) -> None: ...

class StreamUtteranceRequest(_message.Message):
    __slots__ = ("options", "phones", "end")
    OPTIONS_FIELD_NUMBER: _ClassVar[int]
    PHONES_FIELD_NUMBER: _ClassVar[int]
    END_FIELD_NUMBER: _ClassVar[int]
    options: StreamOptions
    phones: _containers.RepeatedCompositeFieldContainer[Phone]
    end: bool
    def __init__(self, options: _Optional[_Union[StreamOptions, _Mapping]] = ..., phones: _Optional[_Iterable[_Union[Phone, _Mapping]]] = ..., end: _Optional[bool] = ...) -> None: ...

class BoundaryRequest(_message.Message):
    __slots__ = ("utterance",)
    UTTERANCE_FIELD_NUMBER: _ClassVar[int]
    utterance: Utterance
    def __init__(self, utterance: _Optional[_Union[Utterance, _Mapping]] = ...) -> None: ...

class PhoneBoundary(_message.Message):
    __slots__ = ("phone", "start", "end", "gesture_start", "gesture_end", "lag")
    PHONE_FIELD_NUMBER: _ClassVar[int]
    START_FIELD_NUMBER: _ClassVar[int]
    END_FIELD_NUMBER: _ClassVar[int]
    GESTURE_START_FIELD_NUMBER: _ClassVar[int]
    GESTURE_END_FIELD_NUMBER: _ClassVar[int]
    LAG_FIELD_NUMBER: _ClassVar[int]
    phone: str
    start: float
    end: float
    gesture_start: float
    gesture_end: float
    lag: float
    def __init__(self, phone: _Optional[str] = ..., start: _Optional[float] = ..., end: _Optional[float] = ..., gesture_start: _Optional[float] = ..., gesture_end: _Optional[float] = ..., lag: _Optional[float] = ...) -> None: ...

class BoundaryResponse(_message.Message):
    __slots__ = ("speaker", "system", "phones", "warnings")
    SPEAKER_FIELD_NUMBER: _ClassVar[int]
    SYSTEM_FIELD_NUMBER: _ClassVar[int]
    PHONES_FIELD_NUMBER: _ClassVar[int]
    WARNINGS_FIELD_NUMBER: _ClassVar[int]
    speaker: str
    system: str
    phones: _containers.RepeatedCompositeFieldContainer[PhoneBoundary]
    warnings: _containers.RepeatedCompositeFieldContainer[PhoneWarning]
    def __init__(self, speaker: _Optional[str] = ..., system: _Optional[str] = ..., phones: _Optional[_Iterable[_Union[PhoneBoundary, _Mapping]]] = ..., warnings: _Optional[_Iterable[_Union[PhoneWarning, _Mapping]]] = ...) -> None: ...

class RenderRequest(_message.Message):
    __slots__ = ("utterance", "size", "fps", "audio_wav", "chunk_bytes", "avatar_glb", "avatar_id", "idle", "seed")
    UTTERANCE_FIELD_NUMBER: _ClassVar[int]
    SIZE_FIELD_NUMBER: _ClassVar[int]
    FPS_FIELD_NUMBER: _ClassVar[int]
    AUDIO_WAV_FIELD_NUMBER: _ClassVar[int]
    CHUNK_BYTES_FIELD_NUMBER: _ClassVar[int]
    AVATAR_GLB_FIELD_NUMBER: _ClassVar[int]
    AVATAR_ID_FIELD_NUMBER: _ClassVar[int]
    IDLE_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    utterance: Utterance
    size: int
    fps: float
    audio_wav: bytes
    chunk_bytes: int
    avatar_glb: bytes
    avatar_id: str
    idle: bool
    seed: int
    def __init__(self, utterance: _Optional[_Union[Utterance, _Mapping]] = ..., size: _Optional[int] = ..., fps: _Optional[float] = ..., audio_wav: _Optional[bytes] = ..., chunk_bytes: _Optional[int] = ..., avatar_glb: _Optional[bytes] = ..., avatar_id: _Optional[str] = ..., idle: _Optional[bool] = ..., seed: _Optional[int] = ...) -> None: ...

class Video(_message.Message):
    __slots__ = ("mp4", "frames")
    MP4_FIELD_NUMBER: _ClassVar[int]
    FRAMES_FIELD_NUMBER: _ClassVar[int]
    mp4: bytes
    frames: int
    def __init__(self, mp4: _Optional[bytes] = ..., frames: _Optional[int] = ...) -> None: ...

class VideoChunk(_message.Message):
    __slots__ = ("data",)
    DATA_FIELD_NUMBER: _ClassVar[int]
    data: bytes
    def __init__(self, data: _Optional[bytes] = ...) -> None: ...

class ListSpeakersRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ListSpeakersResponse(_message.Message):
    __slots__ = ("default_speaker", "speakers")
    DEFAULT_SPEAKER_FIELD_NUMBER: _ClassVar[int]
    SPEAKERS_FIELD_NUMBER: _ClassVar[int]
    default_speaker: str
    speakers: _containers.RepeatedCompositeFieldContainer[Speaker]
    def __init__(self, default_speaker: _Optional[str] = ..., speakers: _Optional[_Iterable[_Union[Speaker, _Mapping]]] = ...) -> None: ...

class ListAvatarsRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ListAvatarsResponse(_message.Message):
    __slots__ = ("avatars",)
    AVATARS_FIELD_NUMBER: _ClassVar[int]
    avatars: _containers.RepeatedCompositeFieldContainer[Avatar]
    def __init__(self, avatars: _Optional[_Iterable[_Union[Avatar, _Mapping]]] = ...) -> None: ...

class Avatar(_message.Message):
    __slots__ = ("id", "name", "triangles", "targets", "arkit", "oculus", "drives", "error")
    ID_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    TRIANGLES_FIELD_NUMBER: _ClassVar[int]
    TARGETS_FIELD_NUMBER: _ClassVar[int]
    ARKIT_FIELD_NUMBER: _ClassVar[int]
    OCULUS_FIELD_NUMBER: _ClassVar[int]
    DRIVES_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    id: str
    name: str
    triangles: int
    targets: int
    arkit: _containers.RepeatedScalarFieldContainer[str]
    oculus: _containers.RepeatedScalarFieldContainer[str]
    drives: str
    error: str
    def __init__(self, id: _Optional[str] = ..., name: _Optional[str] = ..., triangles: _Optional[int] = ..., targets: _Optional[int] = ..., arkit: _Optional[_Iterable[str]] = ..., oculus: _Optional[_Iterable[str]] = ..., drives: _Optional[str] = ..., error: _Optional[str] = ...) -> None: ...

class GetSpeakerRequest(_message.Message):
    __slots__ = ("id",)
    ID_FIELD_NUMBER: _ClassVar[int]
    id: str
    def __init__(self, id: _Optional[str] = ...) -> None: ...

class Speaker(_message.Message):
    __slots__ = ("id", "name", "frame_rate", "parameters", "units", "phone_set", "systems", "can_render", "report_json")
    ID_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    FRAME_RATE_FIELD_NUMBER: _ClassVar[int]
    PARAMETERS_FIELD_NUMBER: _ClassVar[int]
    UNITS_FIELD_NUMBER: _ClassVar[int]
    PHONE_SET_FIELD_NUMBER: _ClassVar[int]
    SYSTEMS_FIELD_NUMBER: _ClassVar[int]
    CAN_RENDER_FIELD_NUMBER: _ClassVar[int]
    REPORT_JSON_FIELD_NUMBER: _ClassVar[int]
    id: str
    name: str
    frame_rate: float
    parameters: _containers.RepeatedScalarFieldContainer[str]
    units: _containers.RepeatedScalarFieldContainer[str]
    phone_set: str
    systems: _containers.RepeatedScalarFieldContainer[str]
    can_render: bool
    report_json: str
    def __init__(self, id: _Optional[str] = ..., name: _Optional[str] = ..., frame_rate: _Optional[float] = ..., parameters: _Optional[_Iterable[str]] = ..., units: _Optional[_Iterable[str]] = ..., phone_set: _Optional[str] = ..., systems: _Optional[_Iterable[str]] = ..., can_render: _Optional[bool] = ..., report_json: _Optional[str] = ...) -> None: ...
