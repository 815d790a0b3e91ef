"""Timed phone labels: parsers of every registered format, the HTK writer and reader.

Each parser returns :class:`~lipsync.segments.Segment` objects holding the RAW symbols of the source
(normalise them with :func:`lipsync.phones.normalize_segments`) and times in seconds. Every bad line is
reported, as a :class:`~lipsync.errors.LabelParseError` whose ``FieldError(field="labels", line=N)``
entries give the 1-based line number. Formats are described for users in ``docs/formats.md``.

Formats live in :mod:`lipsync.labels.registry`; each is one module of this package that registers its
:class:`LabelFormat` when imported. The imports below are the list of built-in formats: adding a format
is one new module plus one import line here (no entry points, no scanning of the package, so that the
order of :data:`FORMATS` is the order written here).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from ..errors import FieldError, InvalidInput, LabelParseError
from ..segments import Segment

# isort: off
# The built-in formats, registered in this order (the order of FORMATS and of the error messages).
from . import htk, hts, mbrola, textgrid, festival, espeak  # noqa: F401
from . import ctm, gentle, polly, azure, marytts  # noqa: F401  (front ends of issue 17)
# isort: on
from . import registry
from .common import FIELD, HTK_PER_SECOND, LabelLine, check_timing
from .htk import htk_lines, write_htk
from .registry import LabelFormat, by_media_type, get, names, register

#: Names accepted by :func:`parse_labels` (the built-in formats; :func:`registry.names` also lists the
#: ones registered later).
FORMATS: tuple[str, ...] = names()


def parse_htk_lines(text: str, *, field: str = FIELD) -> tuple[list[LabelLine], list[FieldError]]:
    """HTK mono label lines with their line numbers, and the syntax faults (no timing checks)."""
    return htk_lines(text, full_context=False, field=field)


def parse_labels(text: str, fmt: str) -> list[Segment]:
    """Segments with raw symbols and times in seconds from a label text of format ``fmt`` (one of
    :func:`registry.names`). Raises :class:`LabelParseError` listing every bad line."""
    return [ll.segment for ll in parse_label_lines(text, fmt)]


def parse_label_lines(text: str, fmt: str) -> list[LabelLine]:
    """:func:`parse_labels` with each segment's source: its 1-based line, the item index for
    ``item``-addressed formats (``espeak``: JSON), 0 where the source has none (``textgrid``)."""
    try:
        parser = registry.get(fmt, "format").parse_lines
    except InvalidInput as exc:
        raise LabelParseError(f"unknown label format {fmt!r}", exc.errors) from None
    return parser(text)


def locate(errors: Sequence[FieldError], lines: Sequence[LabelLine], fmt: str,
           field: str = FIELD) -> list[FieldError]:
    """Faults addressed by segment index (``labels/3``, as :func:`lipsync.phones.normalize_segments`
    names them) re-addressed to their source: the line (``labels`` with ``line``), or the JSON item
    index for ``item``-addressed formats (``labels/<item>``, zero-length items counted); unchanged where
    the source is unknown (``textgrid``)."""
    known = dict(zip(registry.names(), registry.formats(), strict=True)).get(fmt)
    by_item = known is not None and known.addressing == "item"
    out: list[FieldError] = []
    prefix = f"{field}/"
    for e in errors:
        tail = e.field[len(prefix):] if e.field.startswith(prefix) else ""
        if not tail.isdigit() or int(tail) >= len(lines) or (not by_item and lines[int(tail)].line < 1):
            out.append(e)
        elif by_item:
            out.append(FieldError(f"{prefix}{lines[int(tail)].line}", e.reason))
        else:
            out.append(FieldError(field, e.reason, lines[int(tail)].line))
    return out


def read_htk_file(path: str | os.PathLike[str]) -> list[Segment]:
    """Parse an HTK label file; errors name the file."""
    p = Path(path)
    lines, errors = htk_lines(p.read_text(encoding="utf-8"), full_context=False, field=p.name)
    errors += check_timing(lines, field=p.name)
    if errors:
        raise LabelParseError(f"{len(errors)} bad line(s) in {p.name}", errors)
    return [ll.segment for ll in lines]


__all__ = [
    "FORMATS", "HTK_PER_SECOND", "LabelFormat", "LabelLine", "by_media_type", "check_timing", "get",
    "locate", "names", "parse_htk_lines", "parse_label_lines", "parse_labels", "read_htk_file", "register",
    "registry", "write_htk",
]
