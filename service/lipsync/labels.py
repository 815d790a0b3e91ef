"""Parsers for timed phone labels, and the HTK label writer.

Each parser returns :class:`~lipsync.segments.Segment` objects holding the RAW symbols of the source
(normalise them with :func:`lipsync.phones.normalize_segments`) and times in seconds. Every bad line is
reported, as a :class:`~lipsync.errors.LabelParseError` whose ``FieldError(field="labels", line=N)``
entries give the 1-based line number. Formats are described for users in ``docs/formats.md``.
"""

from __future__ import annotations

import json
import math
import os
import re
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from .errors import FieldError, LabelParseError
from .segments import Segment

#: Names accepted by :func:`parse_labels`.
FORMATS: tuple[str, ...] = ("htk", "hts", "mbrola", "textgrid", "festival", "espeak")

#: HTK time units per second (one unit is 100 ns). Divide by it, not multiply by 1e-7: 2200000 / 1e7
#: is exactly 0.22, 2200000 * 1e-7 is not.
HTK_PER_SECOND = 10_000_000

_FIELD = "labels"


@dataclass(frozen=True)
class LabelLine:
    """One parsed line: its 1-based number in the source and the segment it gives."""

    line: int
    segment: Segment


def _number(tok: str) -> float | None:
    try:
        v = float(tok)
    except ValueError:
        return None
    return v if math.isfinite(v) else None


def _raise(errors: list[FieldError], what: str) -> None:
    if errors:
        raise LabelParseError(f"{len(errors)} bad line(s) in the {what} labels", errors)


def _htk_lines(
    text: str, *, full_context: bool, field: str = _FIELD
) -> tuple[list[LabelLine], list[FieldError]]:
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
        start, end = _number(toks[0]), _number(toks[1])
        if start is None or end is None:
            errors.append(
                FieldError(field, f"start and end must be numbers (100 ns units), got {line!r}", lineno)
            )
            continue
        label = toks[2]
        if full_context:
            centre = _hts_centre(label)
            if centre is None:
                errors.append(FieldError(field, f"no centre phone ('-phone+') in {label!r}", lineno))
                continue
            label = centre
        # Extra columns (HVite scores, word labels) are tolerated and ignored.
        out.append(LabelLine(lineno, Segment(label, start / HTK_PER_SECOND, end / HTK_PER_SECOND)))
    return out, errors


_HTS_CENTRE = re.compile(r"-([^-+]+)\+")


def _hts_centre(label: str) -> str | None:
    m = _HTS_CENTRE.search(label)
    return m.group(1) if m else None


def check_timing(
    lines: Sequence[LabelLine], *, field: str = _FIELD, contiguous: bool = False, tolerance: float = 0.5e-7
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


def parse_htk_lines(text: str, *, field: str = _FIELD) -> tuple[list[LabelLine], list[FieldError]]:
    """HTK mono label lines with their line numbers, and the syntax faults (no timing checks)."""
    return _htk_lines(text, full_context=False, field=field)


def _parse_htk(text: str, full_context: bool) -> list[LabelLine]:
    lines, errors = _htk_lines(text, full_context=full_context)
    errors += check_timing(lines)
    _raise(errors, "HTS" if full_context else "HTK")
    return lines


def parse_labels(text: str, fmt: str) -> list[Segment]:
    """Segments with raw symbols and times in seconds from a label text of format ``fmt`` (one of
    :data:`FORMATS`). Raises :class:`LabelParseError` listing every bad line."""
    return [ll.segment for ll in parse_label_lines(text, fmt)]


def parse_label_lines(text: str, fmt: str) -> list[LabelLine]:
    """:func:`parse_labels` with each segment's source: its 1-based line, the item index for
    ``espeak`` (JSON), 0 for ``textgrid`` (praatio reports no lines)."""
    if fmt == "htk":
        return _parse_htk(text, False)
    if fmt == "hts":
        return _parse_htk(text, True)
    if fmt == "mbrola":
        return _parse_mbrola(text)
    if fmt == "festival":
        return _parse_festival(text)
    if fmt == "textgrid":
        return _parse_textgrid(text)
    if fmt == "espeak":
        return _parse_espeak(text)
    raise LabelParseError(
        f"unknown label format {fmt!r}", [FieldError("format", f"must be one of {', '.join(FORMATS)}")]
    )


def _parse_mbrola(text: str) -> list[LabelLine]:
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
        dur = _number(toks[1])
        if dur is None or dur <= 0:
            errors.append(
                FieldError(_FIELD, f"duration must be a positive number of ms, got {toks[1]!r}", lineno)
            )
            continue
        pitch = toks[2:]
        if len(pitch) % 2 or any(_number(p) is None for p in pitch):
            errors.append(FieldError(_FIELD, "pitch targets must be (position %, Hz) number pairs", lineno))
            continue
        out.append(LabelLine(lineno, Segment(toks[0], t, t + dur / 1000.0)))
        t += dur / 1000.0
    _raise(errors, "MBROLA")
    return out


def _parse_festival(text: str) -> list[LabelLine]:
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
        end = _number(toks[0])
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
    _raise(errors, "Festival")
    return out


def _parse_espeak(text: str) -> list[LabelLine]:
    """JSON list of ``{"phone", "start", "end"}`` (seconds) as espeak-ng's phoneme events give them.
    Zero-length events (espeak-ng reports a final pause with start == end) are dropped."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise LabelParseError(
            "the espeak labels are not JSON", [FieldError(_FIELD, e.msg, e.lineno)]
        ) from None
    if not isinstance(data, list):
        raise LabelParseError("the espeak labels must be a JSON list", [FieldError(_FIELD, "not a list")])
    out: list[LabelLine] = []
    errors: list[FieldError] = []
    for i, item in enumerate(data):
        where = f"{_FIELD}/{i}"
        if not isinstance(item, dict) or not isinstance(item.get("phone"), str):
            errors.append(
                FieldError(where, 'each item needs a string "phone", and "start", "end" in seconds')
            )
            continue
        start, end = item.get("start"), item.get("end")
        if not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in (start, end)
        ):
            errors.append(FieldError(where, '"start" and "end" must be finite numbers (seconds)'))
            continue
        assert isinstance(start, (int, float)) and isinstance(end, (int, float))
        if end == start:
            continue
        out.append(LabelLine(i, Segment(item["phone"], float(start), float(end))))
    for fault in check_timing(out, tolerance=1e-9):
        # check_timing reports item indices as "lines"; in JSON the index is the natural address.
        errors.append(FieldError(f"{_FIELD}/{fault.line}", fault.reason))
    _raise(errors, "espeak")
    return out


def _parse_textgrid(text: str) -> list[LabelLine]:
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


def locate(errors: Sequence[FieldError], lines: Sequence[LabelLine], fmt: str,
           field: str = _FIELD) -> list[FieldError]:
    """Faults addressed by segment index (``labels/3``, as :func:`lipsync.phones.normalize_segments`
    names them) re-addressed to their source: the line (``labels`` with ``line``), or the JSON item
    index for ``espeak`` (``labels/<item>``, zero-length items counted); unchanged where the source is
    unknown (``textgrid``)."""
    out: list[FieldError] = []
    prefix = f"{field}/"
    for e in errors:
        tail = e.field[len(prefix):] if e.field.startswith(prefix) else ""
        if not tail.isdigit() or int(tail) >= len(lines) or (fmt != "espeak" and lines[int(tail)].line < 1):
            out.append(e)
        elif fmt == "espeak":
            out.append(FieldError(f"{prefix}{lines[int(tail)].line}", e.reason))
        else:
            out.append(FieldError(field, e.reason, lines[int(tail)].line))
    return out


def write_htk(segments: Sequence[Segment]) -> str:
    """HTK mono label text, ``start end phone`` per line, times rounded to 100 ns units."""
    return "".join(
        f"{round(s.start * HTK_PER_SECOND)} {round(s.end * HTK_PER_SECOND)} {s.phone}\n" for s in segments
    )


def read_htk_file(path: str | os.PathLike[str]) -> list[Segment]:
    """Parse an HTK label file; errors name the file."""
    p = Path(path)
    lines, errors = _htk_lines(p.read_text(encoding="utf-8"), full_context=False, field=p.name)
    errors += check_timing(lines, field=p.name)
    if errors:
        raise LabelParseError(f"{len(errors)} bad line(s) in {p.name}", errors)
    return [ll.segment for ll in lines]
