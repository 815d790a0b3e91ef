"""Gentle's forced-alignment JSON: ``{"words": [{"case": "success", "start": s, "end": s, "word": w,
"phones": [{"phone": "dh_B", "duration": s}, ...]}, ...]}``.

Each aligned word's phones follow each other from the word's start; Kaldi's word-position suffixes
(``_B _I _E _S``) are dropped; words Gentle could not align (``case`` other than ``success``) and the
gaps between words become pauses. Faults are addressed ``labels/words/<index>``."""

from __future__ import annotations

import json
import math
from typing import Any

from ..errors import FieldError, LabelParseError
from ..segments import Segment
from .common import FIELD as _FIELD
from .common import LabelLine, check_timing, raise_errors
from .ctm import strip_position, with_pauses
from .registry import LabelFormat, register


def _num(v: Any) -> float | None:
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    return float(v) if ok else None


def parse_lines(text: str) -> list[LabelLine]:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise LabelParseError("the Gentle labels are not JSON",
                              [FieldError(_FIELD, e.msg, e.lineno)]) from None
    words = data.get("words") if isinstance(data, dict) else None
    if not isinstance(words, list):
        raise LabelParseError("the Gentle labels need a \"words\" list",
                              [FieldError(_FIELD, 'expected {"words": [...]} as Gentle writes it')])
    out: list[LabelLine] = []
    errors: list[FieldError] = []
    for i, w in enumerate(words):
        where = f"{_FIELD}/words/{i}"
        if not isinstance(w, dict):
            errors.append(FieldError(where, "each word must be an object"))
            continue
        if w.get("case", "success") != "success":
            continue  # not aligned: its time becomes part of a pause
        start, phones = _num(w.get("start")), w.get("phones")
        if start is None or not isinstance(phones, list) or not phones:
            errors.append(FieldError(where, 'an aligned word needs a number "start" and a "phones" list'))
            continue
        t = start
        for j, ph in enumerate(phones):
            dur = _num(ph.get("duration")) if isinstance(ph, dict) else None
            if dur is None or dur <= 0 or not isinstance(ph.get("phone"), str):
                errors.append(FieldError(f"{where}/phones/{j}",
                                         'needs a string "phone" and a positive "duration" (seconds)'))
                break
            out.append(LabelLine(i, Segment(strip_position(ph["phone"]), t, t + dur)))
            t += dur
    for fault in check_timing(out, tolerance=1e-6):
        errors.append(FieldError(f"{_FIELD}/words/{fault.line}", fault.reason))
    raise_errors(errors, "Gentle")
    return with_pauses(out)


FORMAT = register(LabelFormat(
    name="gentle", media_types=("application/x-gentle+json",), default_phone_set="arpabet",
    parse_lines=parse_lines, suffixes=(".gentle",), description="gentle (Gentle alignment JSON)",
    example=('{"words":[{"case":"success","start":0.22,"end":0.33,"word":"the","phones":'
             '[{"phone":"dh_B","duration":0.037},{"phone":"ah_E","duration":0.073}]}]}'),
    addressing="item",
))
