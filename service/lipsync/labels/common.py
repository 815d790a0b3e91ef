"""What every label parser shares: :class:`LabelLine`, number parsing, the timing checks and the error
collector. Each parser module (``htk``, ``mbrola``, ...) builds on these."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from ..errors import FieldError, LabelParseError
from ..segments import Segment

#: HTK time units per second (one unit is 100 ns). Divide by it, not multiply by 1e-7: 2200000 / 1e7
#: is exactly 0.22, 2200000 * 1e-7 is not.
HTK_PER_SECOND = 10_000_000

#: The request field every label fault is addressed to.
FIELD = "labels"


@dataclass(frozen=True)
class LabelLine:
    """One parsed line: its 1-based number in the source and the segment it gives."""

    line: int
    segment: Segment


def number(tok: str) -> float | None:
    """``tok`` as a finite float, else ``None``."""
    try:
        v = float(tok)
    except ValueError:
        return None
    return v if math.isfinite(v) else None


def raise_errors(errors: list[FieldError], what: str) -> None:
    """Raise :class:`LabelParseError` for the ``what`` labels when ``errors`` is not empty."""
    if errors:
        raise LabelParseError(f"{len(errors)} bad line(s) in the {what} labels", errors)


def check_timing(
    lines: Sequence[LabelLine], *, field: str = FIELD, contiguous: bool = False, tolerance: float = 0.5e-7
) -> list[FieldError]:
    """Faults of timed lines in order: negative start, end not after start, overlap with the previous
    line and (when ``contiguous``) a gap after it. Returns one :class:`FieldError` per fault."""
    errors: list[FieldError] = []
    prev: Segment | None = None
    for ll in lines:
        s = ll.segment
        if s.start < -tolerance:
            errors.append(FieldError(field, f"negative start time {s.start:g} s", ll.line))
        if s.end <= s.start + tolerance:
            errors.append(FieldError(field, f"end {s.end:g} s is not after start {s.start:g} s", ll.line))
        if prev is not None:
            if s.start < prev.end - tolerance:
                errors.append(
                    FieldError(
                        field,
                        f"start {s.start:g} s overlaps the previous segment (ends {prev.end:g} s)",
                        ll.line,
                    )
                )
            elif contiguous and s.start > prev.end + tolerance:
                errors.append(
                    FieldError(
                        field,
                        f"gap: start {s.start:g} s but the previous segment ends {prev.end:g} s",
                        ll.line,
                    )
                )
        prev = s
    return errors


def marks_to_lines(marks: Sequence[tuple[int, float, str]], last_s: float) -> list[LabelLine]:
    """Segments of time-stamped marks ``(line, start s, symbol)`` in order (viseme or phoneme events:
    Polly, Azure): each mark lasts until the next one, the last one ``last_s``; marks at one time
    keep the last; the time before the first mark is a pause (a leading pause mark is stretched)."""
    out = [LabelLine(line, Segment(sym, t, marks[k + 1][1] if k + 1 < len(marks) else t + last_s))
           for k, (line, t, sym) in enumerate(marks)]
    out = [ll for ll in out if ll.segment.end > ll.segment.start]
    if out and out[0].segment.start > 0:
        first = out[0]
        if first.segment.phone in ("pau", "sil"):
            out[0] = LabelLine(first.line, Segment(first.segment.phone, 0.0, first.segment.end))
        else:
            out.insert(0, LabelLine(first.line, Segment("pau", 0.0, first.segment.start)))
    return out
