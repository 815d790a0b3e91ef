"""MBROLA ``.pho`` phone lines (``phone duration_ms [position% pitch_hz]...``)."""

from __future__ import annotations

from ..errors import FieldError
from ..segments import Segment
from .common import FIELD as _FIELD
from .common import LabelLine, number, raise_errors
from .registry import LabelFormat, register


def parse_lines(text: str) -> list[LabelLine]:
    """MBROLA ``.pho``: ``phone duration_ms [position% pitch_hz]...``; ``;`` starts a comment."""
    out: list[LabelLine] = []
    errors: list[FieldError] = []
    t = 0.0
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.split(";", 1)[0].strip()
        if not line:
            continue
        toks = line.split()
        if len(toks) < 2:
            errors.append(
                FieldError(_FIELD, f"expected 'phone duration_ms [pitch pairs]', got {line!r}", lineno)
            )
            continue
        dur = number(toks[1])
        if dur is None or dur <= 0:
            errors.append(
                FieldError(_FIELD, f"duration must be a positive number of ms, got {toks[1]!r}", lineno)
            )
            continue
        pitch = toks[2:]
        if len(pitch) % 2 or any(number(p) is None for p in pitch):
            errors.append(FieldError(_FIELD, "pitch targets must be (position %, Hz) number pairs", lineno))
            continue
        out.append(LabelLine(lineno, Segment(toks[0], t, t + dur / 1000.0)))
        t += dur / 1000.0
    raise_errors(errors, "MBROLA")
    return out


FORMAT = register(LabelFormat(
    name="mbrola", media_types=("application/x-mbrola-pho",), default_phone_set="xsampa",
    parse_lines=parse_lines, suffixes=(".pho",), description="mbrola (.pho)",
    example="_ 220\nD 37\n@ 73\n_ 170\n",
))
