"""Typed results and inputs of the lipsync client, shared by the REST and gRPC transports.

Inputs: :class:`Phone` (timed) or :class:`PhoneDuration` (in order, by duration), or :class:`Labels`
(a label text in one of the formats the service parses: htk, hts, mbrola, textgrid, festival, espeak).
Results: :class:`Trajectories` (frames ``(T, D)``), :class:`Boundaries`, :class:`Speaker`,
:class:`Video`. Faults: :class:`ProblemError` (RFC 7807 problem details, from either protocol).

This module needs only the standard library; ``Trajectories.as_array`` imports numpy when called.

One file (just over 500 lines) because every transport's results and inputs are these types; a
split would make each transport import several modules for one call.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Union

if TYPE_CHECKING:
    import numpy as np

#: Trajectory formation systems (``lipsync.control.systems.names()``; a speaker may offer more, e.g.
#: ``phmm_iter1``: ``GET /v1/speakers/{id}``). This package imports no ``lipsync``: tests/test_registries.py
#: checks this list, :data:`TARGETS`, :data:`LABEL_FORMATS` and :data:`SUFFIX_FORMATS` against the registries.
System = Literal["phmm", "hmm", "conc", "tda", "baseline", "baseline_cd"]
SYSTEMS: tuple[str, ...] = ("phmm", "hmm", "conc", "tda", "baseline", "baseline_cd")

#: Output targets of a trajectory request (docs/avatars.md): the clone's own parameters, the 52 ARKit
#: blendshape weights, the 15 Oculus viseme weights, Azure viseme events (no columns), the mouth's four
#: distances in mm (``mouth``) or 3D feature points in mm (``landmarks``: ``<name>.x/.y/.z`` columns).
Target = Literal["parameters", "arkit", "oculus", "azure", "mouth", "landmarks"]
TARGETS: tuple[str, ...] = ("parameters", "arkit", "oculus", "azure", "mouth", "landmarks")

#: Label formats the service accepts (``lipsync.labels.FORMATS``).
LABEL_FORMATS: tuple[str, ...] = ("htk", "hts", "mbrola", "textgrid", "festival", "espeak", "ctm", "gentle",
                                  "polly", "azure", "marytts")

#: File suffix (lower case) -> label format. ``.lab`` is HTK unless its labels are full-context (HTS).
SUFFIX_FORMATS: dict[str, str] = {
    ".lab": "htk",
    ".htk": "htk",
    ".rec": "htk",
    ".mlf": "htk",
    ".hts": "hts",
    ".pho": "mbrola",
    ".textgrid": "textgrid",
    ".segs": "festival",
    ".festival": "festival",
    ".json": "espeak",
    ".espeak": "espeak",
    ".ctm": "ctm",
    ".gentle": "gentle",
    ".marks": "polly",
    ".visemes": "azure",
    ".realised_durations": "marytts",
    ".durations": "marytts",
}

_HTS_CONTEXT = re.compile(r"\S+\^\S+-\S+\+\S+=|\S+-\S+\+\S+")


# --- inputs ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Phone:
    """A timed phone: ``start`` and ``end`` in seconds from the start of the audio."""

    phone: str
    start: float
    end: float

    def wire(self) -> dict[str, Any]:
        return {"phone": self.phone, "start": float(self.start), "end": float(self.end)}


@dataclass(frozen=True)
class PhoneDuration:
    """A phone given by its duration (s); such phones follow each other from time 0."""

    phone: str
    duration: float

    def wire(self) -> dict[str, Any]:
        return {"phone": self.phone, "duration": float(self.duration)}


#: What the clients accept as one phone (see :func:`to_phone`).
PhoneLike = Union[Phone, PhoneDuration, Mapping[str, Any], Sequence[Any], Any]  # noqa: UP007 (a runtime alias)


def to_phone(p: PhoneLike) -> Phone | PhoneDuration:
    """One phone from a :class:`Phone`, a :class:`PhoneDuration`, a ``lipsync.segments.Segment`` (any
    object with ``phone``, ``start``, ``end``), a dict, or a tuple ``(phone, start, end)`` /
    ``(phone, duration)``."""
    if isinstance(p, (Phone, PhoneDuration)):
        return p
    if isinstance(p, Mapping):
        if "duration" in p:
            return PhoneDuration(str(p["phone"]), float(p["duration"]))
        return Phone(str(p["phone"]), float(p["start"]), float(p["end"]))
    if isinstance(p, (tuple, list)):
        if len(p) == 3:
            return Phone(str(p[0]), float(p[1]), float(p[2]))
        if len(p) == 2:
            return PhoneDuration(str(p[0]), float(p[1]))
        raise ValueError(f"a phone tuple is (phone, start, end) or (phone, duration), got {p!r}")
    seg: Any = p
    if all(hasattr(seg, a) for a in ("phone", "start", "end")):
        return Phone(str(seg.phone), float(seg.start), float(seg.end))
    raise TypeError(f"cannot make a phone of {p!r}")


@dataclass(frozen=True)
class Labels:
    """A label text for the service to parse (``"labels": {"format", "text"}`` on the wire)."""

    format: str
    text: str

    def __post_init__(self) -> None:
        if self.format not in LABEL_FORMATS:
            raise ValueError(f"unknown label format {self.format!r}; one of {', '.join(LABEL_FORMATS)}")

    @classmethod
    def from_file(cls, path: str | os.PathLike[str], fmt: str | None = None) -> Labels:
        """Read a label file; ``fmt`` defaults to :func:`guess_format` of its name and text."""
        p = Path(path)
        text = p.read_text(encoding="utf-8-sig")
        return cls(fmt or guess_format(p.name, text), text)

    @classmethod
    def from_segments(cls, segments: Iterable[Any]) -> Labels:
        """Labels in the ``espeak`` JSON format (``[{"phone", "start", "end"}]``) from segments,
        e.g. a TTS front end's raw symbols."""
        items = [to_phone(s) for s in segments]
        if any(isinstance(s, PhoneDuration) for s in items):
            raise ValueError("from_segments needs timed phones")
        return cls("espeak", json.dumps([s.wire() for s in items]))

    def parse(self) -> list[Phone]:
        """Parse here, with the service's own parsers (``lipsync.labels``), to find faults before
        sending. Symbols stay raw (the label's phone set). Raises ``lipsync.errors.LabelParseError``."""
        from lipsync.labels import parse_labels

        return [Phone(s.phone, s.start, s.end) for s in parse_labels(self.text, self.format)]

    def wire(self) -> dict[str, Any]:
        return {"format": self.format, "text": self.text}


def guess_format(name: str, text: str = "") -> str:
    """Label format from a file name, looking at the text where the suffix is ambiguous: a ``.lab``
    file of full-context labels is ``hts``; a text starting ``File type = "ooTextFile"`` is a TextGrid."""
    suffix = Path(name).suffix.lower()
    head = text.lstrip()[:200]
    if head.startswith("File type") and "TextGrid" in head:
        return "textgrid"
    fmt = SUFFIX_FORMATS.get(suffix)
    if fmt == "htk" and _HTS_CONTEXT.search(text.split("\n", 1)[0]):
        return "hts"
    if fmt is None:
        if head.startswith("["):
            return "espeak"
        raise ValueError(f"cannot tell the label format of {name!r}: "
                         f"name it (one of {', '.join(LABEL_FORMATS)})")
    return fmt


def read_labels(path: str | os.PathLike[str], fmt: str | None = None) -> Labels:
    """Shorthand for :meth:`Labels.from_file`."""
    return Labels.from_file(path, fmt)


def utterance_body(
    phones: Sequence[PhoneLike] | None = None,
    labels: Labels | None = None,
    *,
    speaker: str | None = None,
    system: str = "phmm",
    phone_set: str | None = None,
    frame_rate: float | None = None,
    target: str = "parameters",
    language: str | None = None,
    approximate: bool | None = None,
) -> dict[str, Any]:
    """The request body every operation shares (``UtteranceIn`` in openapi.yaml); ``None`` fields are
    left out so that the server's defaults apply, and so is the default ``target`` (a server without
    targets, whose bodies forbid unknown fields, still answers)."""
    if (phones is None) == (labels is None):
        raise ValueError("give exactly one of phones and labels")
    body: dict[str, Any] = {"system": system}
    if phones is not None:
        body["phones"] = [to_phone(p).wire() for p in phones]
    if labels is not None:
        body["labels"] = labels.wire()
    for key, value in (("speaker", speaker), ("phone_set", phone_set), ("frame_rate", frame_rate),
                       ("language", language), ("approximate", approximate)):
        if value is not None:
            body[key] = value
    if target != "parameters":
        body["target"] = target
    return body


def check_timeout(name: str, value: float) -> float:
    """``value`` as a time limit: a finite number of seconds above 0 (``ValueError`` otherwise; a 0
    deadline would fail every call with a confusing transport error)."""
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number of seconds above 0, got {value!r}")
    return value


def check_speaker_id(value: str) -> str:
    """A speaker id to look up; ``ValueError`` for ``""`` (no speaker has it, and over REST it would
    name the list ``/v1/speakers/``)."""
    if not isinstance(value, str) or not value:
        raise ValueError(f"a speaker id is a non-empty string, got {value!r}")
    return value


# --- results -----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class VisemeEvent:
    """An Azure viseme event (target ``azure``): ``viseme_id`` 0-21 (the Azure/SAPI table, 0 silence)
    from ``offset`` seconds on the audio clock; ``audio_offset_ticks`` is the same offset in 100-ns
    ticks, Azure's ``VisemeReceived.audio_offset`` unit."""

    viseme_id: int
    offset: float
    audio_offset_ticks: int

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> VisemeEvent:
        return cls(int(data["viseme_id"]), float(data["offset"]), int(data["audio_offset_ticks"]))


@dataclass(frozen=True)
class PhoneWarning:
    """An input symbol the server mapped to the nearest phone by articulatory features: where it is
    (``field``: ``phones/3``, ``labels`` with ``line``, ``labels/<item>``), what it became and why."""

    field: str
    symbol: str
    phones: list[str]
    ipa: str
    distance: float
    reason: str
    line: int | None = None

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> PhoneWarning:
        line = data.get("line")
        return cls(str(data["field"]), str(data["symbol"]), [str(p) for p in data.get("phones") or []],
                   str(data.get("ipa", "")), float(data.get("distance", 0.0)), str(data.get("reason", "")),
                   int(line) if line else None)


def warnings_of(data: Mapping[str, Any]) -> list[PhoneWarning]:
    return [PhoneWarning.from_json(w) for w in data.get("warnings") or []]


@dataclass(frozen=True)
class Trajectories:
    """Trajectories of one ``target``: ``frames`` (T, D), row t at ``start + t / frame_rate`` s, one
    column per name in ``parameters`` (the clone's parameters, the 52 ARKit blendshape names or the
    15 Oculus visemes; none for ``azure``, whose result is ``events``, :class:`VisemeEvent` in time
    order)."""

    speaker: str
    system: str
    frame_rate: float
    parameters: list[str]
    start: float
    frames: list[list[float]]
    target: str = "parameters"
    events: list[VisemeEvent] = field(default_factory=list)
    #: input symbols approximated by articulatory features
    warnings: list[PhoneWarning] = field(default_factory=list)

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Trajectories:
        return cls(str(data["speaker"]), str(data["system"]), float(data["frame_rate"]),
                   [str(p) for p in data["parameters"]], float(data.get("start", 0.0)),
                   [[float(v) for v in row] for row in data["frames"]],
                   str(data.get("target") or "parameters"),
                   [VisemeEvent.from_json(e) for e in data.get("events") or []], warnings_of(data))

    @property
    def names(self) -> list[str]:
        """The column names (``parameters``, whatever the target)."""
        return self.parameters

    @property
    def times(self) -> list[float]:
        """(T,) time of each frame (s)."""
        return [self.start + t / self.frame_rate for t in range(len(self.frames))]

    @property
    def duration(self) -> float:
        return len(self.frames) / self.frame_rate

    def as_array(self) -> np.ndarray:
        """``frames`` as a float64 array (T, D)."""
        import numpy as np

        return np.asarray(self.frames, dtype=np.float64).reshape(len(self.frames), len(self.parameters))

    def to_json(self) -> str:
        return json.dumps(asdict(self))

    def to_csv(self) -> str:
        """Header ``time,<parameters...>``, one row per frame; for ``azure`` (no columns) the events
        instead: header ``viseme_id,offset,audio_offset_ticks``, one row per event."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        if self.target == "azure":
            w.writerow(["viseme_id", "offset", "audio_offset_ticks"])
            for e in self.events:
                w.writerow([e.viseme_id, f"{e.offset:.6f}", e.audio_offset_ticks])
            return buf.getvalue()
        w.writerow(["time", *self.parameters])
        for t, row in zip(self.times, self.frames, strict=True):
            w.writerow([f"{t:.6f}", *(repr(v) for v in row)])
        return buf.getvalue()

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write CSV (``.csv``) or JSON (anything else)."""
        p = Path(path)
        p.write_text(self.to_csv() if p.suffix.lower() == ".csv" else self.to_json() + "\n", encoding="utf-8")
        return p


@dataclass(frozen=True)
class TrajectoryChunk:
    """Frames ``first_frame .. first_frame + len(frames) - 1`` of a streamed trajectory, ``frames``
    (n, D); the header (``speaker`` ... ``start``, ``target``) is the stream's, repeated on every
    chunk. ``events``: the Azure viseme events this chunk made known (``stream_utterance`` with
    target ``azure``; empty otherwise)."""

    first_frame: int
    frames: list[list[float]]
    last: bool
    speaker: str
    system: str
    frame_rate: float
    parameters: list[str]
    start: float
    target: str = "parameters"
    events: list[VisemeEvent] = field(default_factory=list)
    #: input symbols approximated by articulatory features (those of the phones just streamed)
    warnings: list[PhoneWarning] = field(default_factory=list)

    @property
    def times(self) -> list[float]:
        """(n,) time of each frame of this chunk (s)."""
        return [self.start + (self.first_frame + i) / self.frame_rate for i in range(len(self.frames))]


@dataclass(frozen=True)
class PhoneBoundary:
    """A phone's acoustic boundaries (``start``, ``end``) and its predicted gestural ones (s)."""

    phone: str
    start: float
    end: float
    gesture_start: float
    gesture_end: float

    @property
    def lag(self) -> float:
        """Gestural minus acoustic onset (s); positive: the gesture starts after the sound."""
        return self.gesture_start - self.start


@dataclass(frozen=True)
class Boundaries:
    speaker: str
    system: str
    phones: list[PhoneBoundary]
    #: input symbols approximated by articulatory features
    warnings: list[PhoneWarning] = field(default_factory=list)

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Boundaries:
        return cls(str(data["speaker"]), str(data.get("system", "")), [
            PhoneBoundary(str(p["phone"]), float(p["start"]), float(p["end"]), float(p["gesture_start"]),
                          float(p["gesture_end"])) for p in data["phones"]], warnings_of(data))

    def to_json(self) -> str:
        return json.dumps(asdict(self))


@dataclass(frozen=True)
class Speaker:
    id: str
    name: str
    frame_rate: float
    parameters: list[str]
    units: list[str]
    phone_set: str
    systems: list[str]
    can_render: bool
    report: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Speaker:
        return cls(str(data["id"]), str(data.get("name", data["id"])), float(data["frame_rate"]),
                   [str(p) for p in data["parameters"]], [str(u) for u in data.get("units", [])],
                   str(data.get("phone_set", "")), [str(s) for s in data.get("systems", [])],
                   bool(data.get("can_render", False)), dict(data.get("report") or {}))


@dataclass(frozen=True)
class Speakers:
    default: str
    speakers: list[Speaker]

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Speakers:
        return cls(str(data["default"]), [Speaker.from_json(s) for s in data["speakers"]])

    def __iter__(self):  # type: ignore[no-untyped-def]
        return iter(self.speakers)

    def __len__(self) -> int:
        return len(self.speakers)


@dataclass(frozen=True)
class Video:
    """An MP4 file (H.264, with AAC audio when audio was sent)."""

    data: bytes
    content_type: str = "video/mp4"

    def save(self, path: str | os.PathLike[str]) -> Path:
        p = Path(path)
        p.write_bytes(self.data)
        return p

    def __len__(self) -> int:
        return len(self.data)


# --- faults ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FieldProblem:
    """One offending field or line, as the service names it (``phones/3/end``, ``labels`` line 7)."""

    field: str
    reason: str
    line: int | None = None


class LipsyncClientError(Exception):
    """Base of every fault the client raises."""


class ProblemError(LipsyncClientError):
    """The service refused the request: RFC 7807 problem details (REST), or the same details carried
    by a gRPC status. ``status`` is the HTTP status (gRPC faults are mapped to one), ``code`` the gRPC
    status code name, ``retry_after`` the seconds the service asked to wait (503 / RESOURCE_EXHAUSTED)."""

    def __init__(self, status: int, title: str, detail: str, errors: Sequence[FieldProblem] = (), *,
                 type: str = "about:blank", code: str | None = None, retry_after: float | None = None,
                 attempts: int = 1) -> None:
        self.status = status
        self.title = title
        self.detail = detail
        self.errors: tuple[FieldProblem, ...] = tuple(errors)
        self.type = type
        self.code = code
        self.retry_after = retry_after
        self.attempts = attempts
        super().__init__(str(self))

    def __str__(self) -> str:
        head = f"{self.status} {self.title}: {self.detail}"
        if self.attempts > 1:
            head += f" (after {self.attempts} attempts)"
        lines = [head]
        for e in self.errors:
            where = f"{e.field}:{e.line}" if e.line is not None else e.field
            lines.append(f"  {where}: {e.reason}")
        return "\n".join(lines)

    @classmethod
    def from_problem(cls, data: Mapping[str, Any], *, status: int | None = None, code: str | None = None,
                     retry_after: float | None = None) -> ProblemError:
        errors = [FieldProblem(str(e.get("field", "")), str(e.get("reason", "")),
                               int(e["line"]) if e.get("line") is not None else None)
                  for e in data.get("errors") or [] if isinstance(e, Mapping)]
        return cls(int(data.get("status") or status or 500), str(data.get("title", "Error")),
                   str(data.get("detail", "")), errors, type=str(data.get("type", "about:blank")), code=code,
                   retry_after=retry_after)


class TransportError(LipsyncClientError):
    """The service could not be reached (connection refused, reset, timed out) after the retries."""
