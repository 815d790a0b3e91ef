"""Azure Speech viseme events: a JSON list (or JSON lines) of ``{"visemeId": 0-21, "audioOffset":
ticks}`` as the SDK's ``VisemeReceived`` event gives them (``VisemeId``/``AudioOffset`` spellings
too); one tick is 100 ns.

Each viseme id becomes the first internal phone of ``phones.tsv`` with that Azure id (id 0 is the
pause); each event lasts until the next, the last for :data:`LAST_EVENT_S`. Faults are addressed
``labels/<event index>``."""

from __future__ import annotations

import json
from functools import lru_cache
from typing import Any

from ..errors import FieldError, LabelParseError
from .common import FIELD as _FIELD
from .common import HTK_PER_SECOND, LabelLine, check_timing, marks_to_lines, raise_errors
from .registry import LabelFormat, register

#: How long the last event lasts (events give a start only), seconds.
LAST_EVENT_S = 0.1


@lru_cache(maxsize=1)
def viseme_phones() -> dict[int, str]:
    """Azure viseme id -> the internal phone standing for it (the first with that id in the table)."""
    from ..phones import info, inventory

    out: dict[int, str] = {}
    for p in inventory():
        out.setdefault(info(p).azure, p)
    return out


def _get(ev: dict[str, Any], *names: str) -> Any:
    return next((ev[n] for n in names if n in ev), None)


def parse_lines(text: str) -> list[LabelLine]:
    stripped = text.strip()
    try:
        events = json.loads(stripped) if stripped.startswith("[") else [
            json.loads(ln) for ln in stripped.splitlines() if ln.strip()]
    except json.JSONDecodeError as e:
        raise LabelParseError("the Azure viseme events are not JSON",
                              [FieldError(_FIELD, e.msg, e.lineno)]) from None
    table = viseme_phones()
    marks: list[tuple[int, float, str]] = []
    errors: list[FieldError] = []
    for i, ev in enumerate(events):
        where = f"{_FIELD}/{i}"
        vid = _get(ev, "visemeId", "VisemeId", "viseme_id") if isinstance(ev, dict) else None
        off = _get(ev, "audioOffset", "AudioOffset", "audio_offset") if isinstance(ev, dict) else None
        if not isinstance(vid, int) or isinstance(vid, bool) or vid not in table:
            errors.append(FieldError(where, f'"visemeId" must be an Azure viseme id 0-21, got {vid!r}'))
            continue
        if not isinstance(off, int) or isinstance(off, bool) or off < 0:
            errors.append(FieldError(where, f'"audioOffset" must be ticks of 100 ns (an integer >= 0), '
                                            f"got {off!r}"))
            continue
        marks.append((i, off / HTK_PER_SECOND, table[vid]))
    raise_errors(errors, "Azure viseme")
    out = marks_to_lines(marks, LAST_EVENT_S)
    faults = check_timing(out, tolerance=1e-9)
    raise_errors([FieldError(f"{_FIELD}/{f.line}", f.reason) for f in faults], "Azure viseme")
    return out


FORMAT = register(LabelFormat(
    name="azure", media_types=("application/x-azure-visemes+json",), default_phone_set="internal",
    parse_lines=parse_lines, suffixes=(".visemes",), description="azure (Azure viseme events)",
    example=('[{"visemeId":0,"audioOffset":0},{"visemeId":17,"audioOffset":2200000},'
             '{"visemeId":1,"audioOffset":2570000},{"visemeId":0,"audioOffset":3300000}]'),
    addressing="item",
))
