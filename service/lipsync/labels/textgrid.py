"""Praat TextGrids (the ``phones`` tier, as the Montreal Forced Aligner writes them)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from ..errors import FieldError, LabelParseError
from ..segments import Segment
from .common import FIELD as _FIELD
from .common import LabelLine, check_timing
from .registry import LabelFormat, register


def parse_lines(text: str) -> list[LabelLine]:
    """Praat TextGrid (long or short text format, as the Montreal Forced Aligner writes it): the
    ``phones`` interval tier (or the only interval tier). Empty intervals are pauses (``""``)."""
    from praatio import textgrid  # lazily: praatio is only needed for this format

    first = next(((i, ln) for i, ln in enumerate(text.lstrip("\ufeff").splitlines(), 1) if ln.strip()),
                 (1, ""))
    if "ooTextFile" not in first[1]:  # praatio's own message for this is an IndexError or worse
        raise LabelParseError(
            "the text is not a Praat TextGrid",
            [FieldError(_FIELD, 'expected a first line File type = "ooTextFile" (Praat text format), '
                                f"got {first[1][:60]!r}", first[0])],
        )
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "labels.TextGrid")
        Path(path).write_text(text, encoding="utf-8")
        try:
            tg = textgrid.openTextgrid(path, includeEmptyIntervals=True)
        except Exception as e:  # praatio raises plain exceptions of several kinds on bad input
            # its IndexError means the text stopped before a tier or interval was complete
            reason = ("the text ends before the TextGrid is complete (a missing line or field)"
                      if isinstance(e, IndexError) else str(e) or "malformed TextGrid")
            raise LabelParseError("the TextGrid cannot be parsed", [FieldError(_FIELD, reason)]) from None
    names = list(tg.tierNames)
    interval_tiers = [n for n in names if isinstance(tg.getTier(n), textgrid.IntervalTier)]
    chosen = next((n for n in interval_tiers if n.lower() == "phones"), None)
    if chosen is None:
        chosen = next((n for n in interval_tiers if n.lower().endswith("phones")), None)
    if chosen is None and len(interval_tiers) == 1:
        chosen = interval_tiers[0]
    if chosen is None:
        raise LabelParseError(
            "no phones tier in the TextGrid",
            [FieldError(_FIELD, f"expected an interval tier named 'phones'; tiers are {names}")],
        )
    tier = tg.getTier(chosen)
    segs = [Segment(str(e.label).strip(), float(e.start), float(e.end)) for e in tier.entries]
    # numbered by interval (1-based) for the timing checks; praatio reports no source lines
    errors = check_timing([LabelLine(k, s) for k, s in enumerate(segs, 1)], tolerance=1e-9)
    if errors:
        raise LabelParseError(
            f"bad intervals in tier {chosen!r}",
            [FieldError(_FIELD, f"interval {e.line}: {e.reason}") for e in errors],
        )
    return [LabelLine(0, s) for s in segs]


FORMAT = register(LabelFormat(
    name="textgrid", media_types=("text/x-textgrid",), default_phone_set="arpabet",
    parse_lines=parse_lines, suffixes=(".textgrid",), description="textgrid (MFA phones tier)",
    example='File type = "ooTextFile"\nObject class = "TextGrid"\n...',
    addressing="none",
))
