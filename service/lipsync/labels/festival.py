"""Festival ``utt.save.segs`` segment files (``end_time colour phone`` after a ``#`` header)."""

from __future__ import annotations

from ..errors import FieldError
from ..segments import Segment
from .common import FIELD as _FIELD
from .common import LabelLine, number, raise_errors
from .registry import LabelFormat, register


def parse_lines(text: str) -> list[LabelLine]:
    """Festival ``utt.save.segs``: a header ending in a ``#`` line, then ``end_time 125 phone`` lines
    (the middle column is an xwaves colour, ignored); each segment starts where the previous ends.
    Zero-length segments are dropped; an end time that goes back is an error."""
    lines = text.splitlines()
    body_start = 0
    for i, raw in enumerate(lines):
        if raw.strip() == "#":
            body_start = i + 1
            break
    out: list[LabelLine] = []
    errors: list[FieldError] = []
    t = 0.0
    for lineno, raw in enumerate(lines[body_start:], body_start + 1):
        line = raw.strip()
        if not line:
            continue
        toks = line.split()
        if len(toks) < 3:
            errors.append(FieldError(_FIELD, f"expected 'end_time colour phone', got {line!r}", lineno))
            continue
        end = number(toks[0])
        if end is None:
            errors.append(FieldError(_FIELD, f"end time must be a number, got {toks[0]!r}", lineno))
            continue
        if end == t:
            # Festival emits zero-length segments (a phone its duration model squeezed out): they
            # carry no time, so they are dropped rather than rejected.
            continue
        if end <= t:
            errors.append(
                FieldError(_FIELD, f"end time {end:g} s is not after the previous end {t:g} s", lineno)
            )
            continue
        out.append(LabelLine(lineno, Segment(toks[2], t, end)))
        t = end
    raise_errors(errors, "Festival")
    return out


FORMAT = register(LabelFormat(
    name="festival", media_types=("text/x-festival-segs",), default_phone_set="festival",
    parse_lines=parse_lines, suffixes=(".segs", ".festival"), description="festival (utt.save.segs)",
    example="#\n0.2200 100 pau\n0.2570 100 dh\n0.3300 100 ah\n0.5000 100 pau\n",
))
