"""Amazon Polly speech marks: JSON lines ``{"time": ms, "type": "viseme", "value": "p"}`` (also
``sentence``, ``word`` and ``ssml`` marks), as ``SpeechMarkTypes=["viseme", "ssml"]`` returns them.

A viseme stands for a class of phones and becomes one representative internal phone
(:data:`VISEMES`); each mark lasts until the next one, the last for :data:`LAST_MARK_S`. An SSML
``<mark name="phone:SYMBOL"/>`` carries a phone: when the marks hold any, they are the segments
(symbols of the request's ``phone_set``) and the visemes are ignored. ``sentence`` and ``word`` marks
carry no phone. Faults are addressed by line."""

from __future__ import annotations

import json
import math

from ..errors import FieldError
from .common import FIELD as _FIELD
from .common import LabelLine, check_timing, marks_to_lines, raise_errors
from .registry import LabelFormat, register

#: Polly's viseme -> the internal phone that stands for its class (AWS's en-US phoneme/viseme table:
#: p = b m p, t = d n t, S = ʃ ʒ t͡ʃ d͡ʒ, T = θ ð, f = f v, k = k g ŋ h, i = i ɪ j, l = l, r = ɹ,
#: s = s z, u = u ʊ w, @ = ə ɚ, a = æ ɑ aɪ aʊ, e = eɪ, E = ɛ ɝ, o = oʊ, O = ɔ ɔɪ).
VISEMES: dict[str, str] = {
    "sil": "pau", "p": "p", "t": "t", "S": "sh", "T": "th", "f": "f", "k": "k", "i": "iy", "l": "l",
    "r": "r", "s": "s", "u": "uw", "@": "ah", "a": "aa", "e": "ey", "E": "eh", "o": "ow", "O": "ao"}
#: How long the last mark lasts (Polly gives marks a start only), seconds.
LAST_MARK_S = 0.1
_PHONE_MARK = "phone:"


def parse_lines(text: str) -> list[LabelLine]:
    visemes: list[tuple[int, float, str]] = []
    phone_marks: list[tuple[int, float, str]] = []
    errors: list[FieldError] = []
    for lineno, raw in enumerate(text.splitlines(), 1):
        if not raw.strip():
            continue
        try:
            mark = json.loads(raw)
        except json.JSONDecodeError as e:
            errors.append(FieldError(_FIELD, f"not a JSON speech mark: {e.msg}", lineno))
            continue
        t = mark.get("time") if isinstance(mark, dict) else None
        if not isinstance(t, (int, float)) or isinstance(t, bool) or not math.isfinite(t) or t < 0:
            errors.append(FieldError(_FIELD, 'a speech mark needs "time" (ms, a number >= 0) and "type"',
                                     lineno))
            continue
        assert isinstance(mark, dict)
        kind, value = mark.get("type"), mark.get("value")
        if kind == "viseme":
            if value not in VISEMES:
                errors.append(FieldError(_FIELD, f"unknown Polly viseme {value!r} (one of "
                                                 f"{' '.join(VISEMES)})", lineno))
                continue
            visemes.append((lineno, t / 1000.0, VISEMES[str(value)]))
        elif kind == "ssml" and isinstance(value, str) and value.startswith(_PHONE_MARK):
            phone_marks.append((lineno, t / 1000.0, value[len(_PHONE_MARK):]))
        elif kind not in ("sentence", "word", "ssml"):
            errors.append(FieldError(_FIELD, f"unknown speech mark type {kind!r}", lineno))
    raise_errors(errors, "Polly speech-mark")
    marks = phone_marks or visemes
    out = marks_to_lines(marks, LAST_MARK_S)
    raise_errors(check_timing(out, tolerance=1e-9), "Polly speech-mark")
    return out


FORMAT = register(LabelFormat(
    name="polly", media_types=("application/x-polly-speechmarks+jsonl",), default_phone_set="internal",
    parse_lines=parse_lines, suffixes=(".marks",), description="polly (Amazon Polly speech marks)",
    example=('{"time":0,"type":"viseme","value":"sil"}\n{"time":220,"type":"viseme","value":"T"}\n'
             '{"time":257,"type":"viseme","value":"@"}\n{"time":330,"type":"viseme","value":"sil"}\n'),
))
