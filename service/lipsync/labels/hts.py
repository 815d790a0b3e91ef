"""HTS full-context labels: HTK lines whose label is ``x^a-b+c=...``; the centre phone is kept."""

from __future__ import annotations

from .common import LabelLine
from .htk import parse_timed
from .registry import LabelFormat, register


def parse_lines(text: str) -> list[LabelLine]:
    """HTS full-context labels, by their centre phones."""
    return parse_timed(text, True)


FORMAT = register(LabelFormat(
    name="hts", media_types=("text/x-hts-label",), default_phone_set="arpabet", parse_lines=parse_lines,
    suffixes=(".hts",), description="hts (full-context)",
    example="0 2200000 x^x-pau+dh=ah@x_x/A:...\n2200000 2570000 x^pau-dh+ah=pau@x_x/A:...\n",
))
