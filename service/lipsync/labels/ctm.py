"""Kaldi / Montreal Forced Aligner CTM phone alignments: ``utt channel start duration phone [conf]``
per line, times in seconds (Kaldi's ``ali-to-phones --ctm-output``, MFA's ``--output_format ctm``).

Kaldi's word-position suffixes (``AH0_B``, ``sil_S``) are dropped; a gap between two phones (CTM lists
no silences) becomes a pause; ``;;`` lines are comments. One utterance per request: a second utterance
id is named by line."""

from __future__ import annotations

from ..errors import FieldError
from ..segments import Segment
from .common import FIELD as _FIELD
from .common import LabelLine, check_timing, number, raise_errors
from .registry import LabelFormat, register

#: Kaldi's word-position-dependent phone suffixes: Begin, Inside, End, Singleton.
POSITION_SUFFIXES = ("_B", "_I", "_E", "_S")


def strip_position(phone: str) -> str:
    """``AH0_B`` -> ``AH0``: the phone without its Kaldi word-position suffix."""
    return phone[:-2] if phone.upper().endswith(POSITION_SUFFIXES) and len(phone) > 2 else phone


def with_pauses(lines: list[LabelLine], pause: str = "sil", tolerance: float = 1e-6) -> list[LabelLine]:
    """``lines`` with a pause segment in every gap (and before a first segment that starts after 0);
    the pause carries the line of the segment after it."""
    out: list[LabelLine] = []
    t = 0.0
    for ll in lines:
        if ll.segment.start > t + tolerance:
            out.append(LabelLine(ll.line, Segment(pause, t, ll.segment.start)))
        out.append(ll)
        t = max(t, ll.segment.end)
    return out


def parse_lines(text: str) -> list[LabelLine]:
    out: list[LabelLine] = []
    errors: list[FieldError] = []
    utt: str | None = None
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith(";;"):
            continue
        toks = line.split()
        if len(toks) < 5:
            errors.append(FieldError(
                _FIELD, f"expected 'utterance channel start duration phone', got {line!r}", lineno))
            continue
        start, dur = number(toks[2]), number(toks[3])
        if start is None or dur is None or dur <= 0:
            errors.append(FieldError(_FIELD, "start and duration must be numbers of seconds, the duration "
                                             f"positive, got {toks[2]!r} {toks[3]!r}", lineno))
            continue
        if utt is None:
            utt = toks[0]
        elif toks[0] != utt:
            errors.append(FieldError(_FIELD, f"a second utterance {toks[0]!r} (the first is {utt!r}); "
                                             "send one utterance per request", lineno))
            continue
        out.append(LabelLine(lineno, Segment(strip_position(toks[4]), start, start + dur)))
    out.sort(key=lambda ll: ll.segment.start)
    errors += check_timing(out, tolerance=1e-6)
    raise_errors(errors, "CTM")
    return with_pauses(out)


FORMAT = register(LabelFormat(
    name="ctm", media_types=("text/x-ctm",), default_phone_set="arpabet", parse_lines=parse_lines,
    suffixes=(".ctm",), description="ctm (Kaldi / MFA phone CTM)",
    example="utt1 1 0.22 0.037 DH\nutt1 1 0.257 0.073 AH0\n",
))
