"""The domain types every protocol speaks: request dataclasses (:class:`Utterance` and its
subclasses), the validated :class:`Prepared` request, and the results (:class:`Trajectory`,
:class:`Boundaries`, :class:`RenderResult`, :class:`SpeakerInfo`).

Request dataclasses are plain dataclasses with defaults, so a new option is a new field with a
default; wire adapters build them, :mod:`lipsync.core.prepare` checks them.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from ..clone import Clone
from ..segments import Segment

# The names a request may use come from their registries: label formats (lipsync.labels.registry),
# rig targets (lipsync.rigs.registry), control systems (lipsync.control.systems).


@dataclass(frozen=True)
class PhoneSpec:
    """One input phone: timed (``start``, ``end`` in seconds) or, in order, by ``duration``."""

    phone: str
    start: float | None = None
    end: float | None = None
    duration: float | None = None


class PhoneLike(Protocol):
    """What the core reads of an input phone (:class:`PhoneSpec`, or a wire model with the same
    attributes, which saves a copy per phone)."""

    @property
    def phone(self) -> str: ...
    @property
    def start(self) -> float | None: ...
    @property
    def end(self) -> float | None: ...
    @property
    def duration(self) -> float | None: ...


@dataclass(frozen=True)
class TimedPhones:
    """Phones that are all timed, as parallel sequences of symbols and ``start`` / ``end`` seconds:
    what a wire handler builds without an object per phone (the usual request; the checks run on
    whole arrays)."""

    phones: Sequence[str]
    start: Sequence[float]
    end: Sequence[float]

    def __len__(self) -> int:
        return len(self.phones)

    def specs(self) -> list[PhoneSpec]:
        """The same phones as :class:`PhoneSpec` objects."""
        return [PhoneSpec(p, a, b) for p, a, b in zip(self.phones, self.start, self.end, strict=True)]


@dataclass(frozen=True)
class LabelText:
    format: str
    text: str


@dataclass
class Utterance:
    """What every operation takes: exactly one of ``phones`` and ``labels``."""

    phones: Sequence[PhoneLike] | TimedPhones | None = None
    labels: LabelText | None = None
    speaker: str | None = None
    #: ``None``: the clone's default system (its manifest's ``default_system``, else ``phmm``)
    system: str | None = None
    phone_set: str | None = None
    frame_rate: float | None = None
    #: BCP-47 tag deciding how symbols are read (espeak-ng mnemonics, IPA): None is English
    language: str | None = None
    #: map symbols outside the phone table by articulatory features (each reported in ``warnings``);
    #: False refuses them
    approximate: bool = True


@dataclass
class TrajectoryRequest(Utterance):
    """Room for output options (``target``: parameters|arkit|oculus|azure) as defaulted fields."""

    #: parameters (the clone's own) | arkit | oculus | azure (docs/avatars.md)
    target: str = "parameters"
    #: arkit: idle blinks and gaze in the eye shapes and a ``head`` rotation (on unless False), seeded
    idle: bool | None = None
    seed: int | None = None


@dataclass
class BoundaryRequest(Utterance):
    pass


@dataclass
class RenderRequest(Utterance):
    #: the caller's GLB bytes (``avatar``) or a server-side avatar's id (``avatar_id``), or neither
    avatar: bytes | None = None
    avatar_id: str | None = None
    #: idle behaviour (blinks, gaze, head motion; on unless False) and its seed
    idle: bool | None = None
    seed: int | None = None
    size: int | None = None
    fps: float | None = None
    #: WAV bytes to mux, or ``None`` for a silent video.
    audio: bytes | None = None


@dataclass(frozen=True)
class Prepared:
    """A request after validation: internal phones with their ``starts`` / ``ends`` (N,) seconds,
    ordered and non-overlapping, a served speaker, a system it offers."""

    speaker: str
    clone: Clone
    system: str
    phones: tuple[str, ...]
    starts: np.ndarray
    ends: np.ndarray
    frame_rate: float
    #: the request it came from (output options such as a future ``target`` are read from it)
    request: Utterance | None = None
    #: input symbols mapped by articulatory features (:class:`lipsync.phones.Approximation`)
    warnings: tuple[Any, ...] = ()

    @classmethod
    def of_segments(cls, speaker: str, clone: Clone, system: str, segments: Sequence[Segment],
                    frame_rate: float, request: Utterance | None = None,
                    warnings: Sequence[Any] = ()) -> Prepared:
        n = len(segments)
        return cls(speaker, clone, system, tuple(g.phone for g in segments),
                   np.fromiter((g.start for g in segments), np.float64, n),
                   np.fromiter((g.end for g in segments), np.float64, n), frame_rate, request,
                   tuple(warnings))

    @functools.cached_property
    def segments(self) -> tuple[Segment, ...]:
        """The phones as :class:`Segment` objects (made on first use: trajectories never need them)."""
        return tuple(Segment(p, a, b) for p, a, b in
                     zip(self.phones, self.starts.tolist(), self.ends.tolist(), strict=True))

    @property
    def duration(self) -> float:
        return float(self.ends[-1])


@dataclass(frozen=True)
class Trajectory:
    """``frames`` (T, D): row t is the parameter vector at ``start + t / frame_rate`` seconds."""

    speaker: str
    system: str
    frame_rate: float
    parameters: list[str]
    start: float
    frames: np.ndarray
    #: wire encodings of ``frames`` kept with a cached synthesis (e.g. REST's JSON), so a repeated
    #: utterance is encoded once; shared by every Trajectory of that cache entry.
    memo: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)
    #: the request's target; ``parameters`` then names the columns (ARKit shapes, Oculus visemes)
    target: str = "parameters"
    #: Azure viseme events (``lipsync.rigs.VisemeEvent``) of the ``azure`` target
    events: list[Any] = field(default_factory=list)
    #: arkit with idle behaviour: head rotation (T, 3) (yaw, pitch, roll) in radians, per frame
    head: np.ndarray | None = None
    #: input symbols approximated by articulatory features (:class:`lipsync.phones.Approximation`)
    warnings: tuple[Any, ...] = ()


@dataclass(frozen=True)
class TrajectoryHeader:
    speaker: str
    system: str
    frame_rate: float
    parameters: list[str]
    start: float
    target: str = "parameters"
    warnings: tuple[Any, ...] = ()


@dataclass(frozen=True)
class TrajectoryChunk:
    """Frames ``first_frame .. first_frame + len(frames) - 1`` of a trajectory; ``frames`` (n, D);
    ``events``: the Azure viseme events this chunk makes known (target ``azure``: all of them with
    the first chunk, since the whole utterance is synthesised before the first chunk)."""

    header: TrajectoryHeader
    first_frame: int
    frames: np.ndarray
    last: bool
    events: list[Any] = field(default_factory=list)


@dataclass(frozen=True)
class PhoneBoundary:
    phone: str
    start: float
    end: float
    gesture_start: float
    gesture_end: float

    @property
    def lag(self) -> float:
        """Gestural minus acoustic onset (s); positive = the gesture starts after the sound."""
        return self.gesture_start - self.start


@dataclass(frozen=True)
class Boundaries:
    speaker: str
    system: str
    phones: list[PhoneBoundary]
    warnings: tuple[Any, ...] = ()


@dataclass(frozen=True)
class RenderResult:
    mp4: bytes
    frames: int


@dataclass(frozen=True)
class SpeakerInfo:
    id: str
    name: str
    frame_rate: float
    parameters: list[str]
    units: list[str]
    phone_set: str
    systems: list[str]
    can_render: bool
    report: dict[str, Any] = field(default_factory=dict)

