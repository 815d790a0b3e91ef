"""espeak-ng phoneme events as JSON (``[{"phone", "start", "end"}, ...]``, seconds)."""

from __future__ import annotations

import math

from .. import boundedjson
from ..errors import FieldError, LabelParseError
from ..segments import Segment
from .common import FIELD as _FIELD
from .common import LabelLine, check_timing, raise_errors
from .registry import LabelFormat, register


def parse_lines(text: str) -> list[LabelLine]:
    """JSON list of ``{"phone", "start", "end"}`` (seconds) as espeak-ng's phoneme events give them.
    Zero-length events (espeak-ng reports a final pause with start == end) are dropped."""
    try:
        data = boundedjson.loads(text)
    except boundedjson.JsonFault as e:
        raise LabelParseError(
            "the espeak labels are not JSON", [FieldError(_FIELD, e.reason, e.line)]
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
    raise_errors(errors, "espeak")
    return out


FORMAT = register(LabelFormat(
    name="espeak", media_types=("application/x-espeak-events+json",), default_phone_set="espeak",
    parse_lines=parse_lines, suffixes=(".json", ".espeak"), description="espeak (JSON events)",
    example=('[{"phone":"D","start":0.22,"end":0.257},'
             '{"phone":"_:","start":0.5,"end":0.5}]'),
    addressing="item",
))
