"""HTK mono labels (``start end phone`` in 100 ns units, as HVite and most aligners write them), the
line reader ``hts`` shares, and the HTK writer."""

from __future__ import annotations

import re
from collections.abc import Sequence

from ..errors import FieldError
from ..segments import Segment
from .common import FIELD, HTK_PER_SECOND, LabelLine, check_timing, number, raise_errors
from .registry import LabelFormat, register

_HTS_CENTRE = re.compile(r"-([^-+]+)\+")


def hts_centre(label: str) -> str | None:
    """The centre phone of an HTS full-context label (``x^a-b+c=...`` -> ``b``), else ``None``."""
    m = _HTS_CENTRE.search(label)
    return m.group(1) if m else None


def htk_lines(
    text: str, *, full_context: bool, field: str = FIELD
) -> tuple[list[LabelLine], list[FieldError]]:
    """Lines of an HTK (or, ``full_context``, HTS) label text and their syntax faults (no timing checks)."""
    out: list[LabelLine] = []
    errors: list[FieldError] = []
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line == ".":
            # HTK master label files separate utterances with "."; blank lines carry nothing.
            continue
        toks = line.split()
        if len(toks) < 3:
            errors.append(FieldError(field, f"expected 'start end label', got {line!r}", lineno))
            continue
        start, end = number(toks[0]), number(toks[1])
        if start is None or end is None:
            errors.append(
                FieldError(field, f"start and end must be numbers (100 ns units), got {line!r}", lineno)
            )
            continue
        label = toks[2]
        if full_context:
            centre = hts_centre(label)
            if centre is None:
                errors.append(FieldError(field, f"no centre phone ('-phone+') in {label!r}", lineno))
                continue
            label = centre
        # Extra columns (HVite scores, word labels) are tolerated and ignored.
        out.append(LabelLine(lineno, Segment(label, start / HTK_PER_SECOND, end / HTK_PER_SECOND)))
    return out, errors


def parse_timed(text: str, full_context: bool) -> list[LabelLine]:
    """:func:`htk_lines` with the timing checks, raising on any fault."""
    lines, errors = htk_lines(text, full_context=full_context)
    errors += check_timing(lines)
    raise_errors(errors, "HTS" if full_context else "HTK")
    return lines


def parse_lines(text: str) -> list[LabelLine]:
    """HTK mono labels."""
    return parse_timed(text, False)


def write_htk(segments: Sequence[Segment]) -> str:
    """HTK mono label text, ``start end phone`` per line, times rounded to 100 ns units."""
    return "".join(
        f"{round(s.start * HTK_PER_SECOND)} {round(s.end * HTK_PER_SECOND)} {s.phone}\n" for s in segments
    )


FORMAT = register(LabelFormat(
    name="htk", media_types=("text/x-htk-label",), default_phone_set="arpabet", parse_lines=parse_lines,
    suffixes=(".lab", ".htk", ".rec", ".mlf"), description="htk (100 ns units)",
    example="0 2200000 pau\n2200000 2570000 dh\n2570000 3300000 ah\n3300000 5000000 pau\n",
))
