"""The one cap on error bodies, for both protocols (issue 19, attack 6): a problem document of at
most ``PROBLEM_BYTES`` of JSON (:func:`wire_problem`: long texts cut, ending in ``...``, as many
``errors`` as fit, then one entry ``{"field": "errors", "reason": "N more fault(s) left out"}``) and
a gRPC status detail of at most ``DETAILS_BYTES`` as sent (:func:`wire_details`). REST answers
``wire_problem`` as its problem+json body, gRPC sends it in the trailers (whose default limit is
8 KiB); a label of 10^6 bad lines gets the same 3-KiB answer on both. Protocol-free.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Callable

from ..errors import FieldError, LipsyncError, Overloaded


def retry_after(exc: LipsyncError) -> str:
    """The ``Retry-After`` value (whole seconds, at least 1) of an overloaded or unavailable fault."""
    return str(max(1, round(exc.retry_after))) if isinstance(exc, Overloaded) else "1"


#: Bytes of the problem JSON and of the status details in the trailers: 4 KiB together (about 5 KiB as
#: sent, the problem base64-encoded), well inside gRPC's default metadata limit of 8 KiB.
PROBLEM_BYTES = 3072
DETAILS_BYTES = 1024
_DETAIL_BYTES = 600  # the detail sentence, within either bound
_FIELD_BYTES = 200
_REASON_BYTES = 300
_LEFT_OUT_BYTES = 80  # room kept for the entry that counts the faults left out


def _json_len(obj: object) -> int:
    return len(json.dumps(obj))


def _wire_len(text: str) -> int:
    """Length of ``text`` as gRPC sends a status message (UTF-8, percent-encoding bytes outside
    0x20-0x7E and ``%``; gRPC over HTTP/2 spec, "Responses": Status-Message)."""
    return sum(1 if 0x20 <= b <= 0x7E and b != 0x25 else 3 for b in text.encode())


def _fit(text: str, limit: int, size: Callable[[str], int]) -> str:
    """``text``, or its longest prefix + ``...`` whose ``size`` is at most ``limit``."""
    if size(text) <= limit:
        return text
    text = text[:limit]  # every character costs at least one byte
    lo, hi = 0, len(text)
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if size(text[:mid] + "...") <= limit:
            lo = mid
        else:
            hi = mid - 1
    return text[:lo] + "..."


def _left_out(n: int) -> FieldError:
    return FieldError("errors", f"{n} more fault(s) left out")


#: the most ``errors`` entries a capped problem can hold (each is at least this many bytes of JSON):
#: only these are converted, so 20,000 faults cost as little as 100 (issue 19, attack 6: converting
#: all of them held the event loop for 0.1 s)
_MIN_ENTRY_BYTES = 24
_MAX_ENTRIES = PROBLEM_BYTES // _MIN_ENTRY_BYTES + 1


def wire_problem(exc: LipsyncError) -> dict[str, object]:
    """``exc.problem()`` within ``PROBLEM_BYTES`` of JSON: long texts cut (ending in ``...``), as
    many ``errors`` entries as fit, then one entry (field ``errors``) counting those left out."""
    total = len(exc.errors)
    if total > _MAX_ENTRIES:  # the subclass's problem() of the faults that could fit, not of all
        short = copy.copy(exc)
        short.errors = exc.errors[:_MAX_ENTRIES]
        p = short.problem()
    else:
        p = exc.problem()
    p["detail"] = _fit(str(p.get("detail", "")), _DETAIL_BYTES, _json_len)
    kept: list[dict[str, object]] = []
    p["errors"] = kept
    used = _json_len(p)
    for i, e in enumerate(exc.errors[:_MAX_ENTRIES]):
        entry = FieldError(
            _fit(e.field, _FIELD_BYTES, _json_len), _fit(e.reason, _REASON_BYTES, _json_len), e.line
        ).as_dict()
        n = _json_len(entry) + 2  # and the ", " before it
        if used + n + (_LEFT_OUT_BYTES if i < total - 1 else 0) > PROBLEM_BYTES:
            kept.append(_left_out(total - i).as_dict())
            break
        kept.append(entry)
        used += n
    if _json_len(p) > PROBLEM_BYTES:  # a subclass's own long member: keep the standard ones only
        p = {k: p[k] for k in ("type", "title", "status", "detail") if k in p}
        p["errors"] = [_left_out(total).as_dict()] if total else []
    return p


def wire_details(exc: LipsyncError) -> str:
    """``str(exc)`` (the detail sentence, then one line per fault) within ``DETAILS_BYTES`` as sent."""
    lines = [_fit(exc.detail, _DETAIL_BYTES, _wire_len)]
    used = _wire_len(lines[0])
    for i, e in enumerate(exc.errors):
        where = f"{e.field}:{e.line}" if e.line is not None else e.field
        line = "  " + _fit(f"{_fit(where, _FIELD_BYTES, _wire_len)}: {e.reason}", 240, _wire_len)
        n = _wire_len(line) + 3  # the newline, sent as %0A
        if used + n + (_LEFT_OUT_BYTES if i < len(exc.errors) - 1 else 0) > DETAILS_BYTES:
            lines.append(f"  ... {len(exc.errors) - i} more fault(s) left out")
            break
        lines.append(line)
        used += n
    return "\n".join(lines)
