"""MaryTTS ``REALISED_DURATIONS`` (``OUTPUT_TYPE=REALISED_DURATIONS``): a ``#`` line, then
``end_time 125 phone`` per line (seconds, an xwaves colour column), MaryTTS's SAMPA phones with ``_``
for pauses. The layout is Festival's, so the Festival parser reads it."""

from __future__ import annotations

from ..errors import LabelParseError
from . import festival
from .common import LabelLine
from .registry import LabelFormat, register


def parse_lines(text: str) -> list[LabelLine]:
    try:
        return festival.parse_lines(text)
    except LabelParseError as exc:
        raise LabelParseError(exc.detail.replace("Festival", "MaryTTS"), exc.errors) from None


FORMAT = register(LabelFormat(
    name="marytts", media_types=("text/x-marytts-durations",), default_phone_set="xsampa",
    parse_lines=parse_lines, suffixes=(".realised_durations", ".durations"),
    description="marytts (MaryTTS REALISED_DURATIONS)",
    example="#\n0.22 125 _\n0.257 125 D\n0.33 125 @\n0.5 125 _\n",
))
