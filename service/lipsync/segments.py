"""The domain object every module shares: a timed phone segment.

Times are seconds from the start of the audio. Phones are symbols of the internal inventory
(:mod:`lipsync.phones`) once normalised; parsers may hold raw symbols before that.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .errors import FieldError, InvalidInput


@dataclass(frozen=True, slots=True)
class Segment:
    phone: str
    start: float
    end: float

    @property
    def duration(self) -> float:
        return self.end - self.start


def validate_segments(
    segments: Sequence[Segment],
    *,
    field: str = "phones",
    max_duration: float | None = None,
    max_phones: int | None = None,
    contiguous: bool = False,
    tolerance: float = 1e-6,
) -> None:
    """Raise :class:`InvalidInput` listing every fault: non-finite, negative or zero-length
    segments, unordered or overlapping ones, gaps (when ``contiguous``), and the overall limits."""
    if not segments:
        raise InvalidInput("no phones were given", [FieldError(field, "at least one phone is required")])
    if _all_valid(segments, max_duration, max_phones, contiguous, tolerance):
        return
    errors: list[FieldError] = []
    if max_phones is not None and len(segments) > max_phones:
        errors.append(FieldError(field, f"{len(segments)} phones exceed the limit of {max_phones}"))
    prev_end: float | None = None
    for i, s in enumerate(segments):
        where = f"{field}/{i}"
        if not (math.isfinite(s.start) and math.isfinite(s.end)):
            errors.append(FieldError(where, "start and end must be finite numbers"))
            continue
        if s.start < 0:
            errors.append(FieldError(f"{where}/start", f"negative start time {s.start}"))
        if s.end <= s.start:
            errors.append(FieldError(f"{where}/end", f"end {s.end} is not after start {s.start}"))
        if prev_end is not None:
            if s.start < prev_end - tolerance:
                errors.append(
                    FieldError(
                        f"{where}/start", f"start {s.start} overlaps the previous phone (ends {prev_end})"
                    )
                )
            elif contiguous and s.start > prev_end + tolerance:
                errors.append(FieldError(f"{where}/start", f"gap after the previous phone (ends {prev_end})"))
        prev_end = s.end
    if max_duration is not None and prev_end is not None and prev_end > max_duration:
        errors.append(
            FieldError(field, f"utterance lasts {prev_end:.3f} s, over the limit of {max_duration} s")
        )
    if errors:
        raise InvalidInput(f"{len(errors)} fault(s) in the phone segments", errors)


def _all_valid(
    segments: Sequence[Segment],
    max_duration: float | None,
    max_phones: int | None,
    contiguous: bool,
    tolerance: float,
) -> bool:
    """Whether :func:`validate_segments` would find no fault, by whole-array comparisons (the usual
    case, on every request: several times cheaper than the per-segment loop, which then only runs to
    list the faults). Starts and ends are (N,) arrays."""
    n = len(segments)
    if max_phones is not None and n > max_phones:
        return False
    try:
        start = np.fromiter([s.start for s in segments], np.float64, n)
        end = np.fromiter([s.end for s in segments], np.float64, n)
    except (TypeError, ValueError):
        return False
    return times_valid(start, end, max_duration, contiguous, tolerance)


def times_valid(start: np.ndarray, end: np.ndarray, max_duration: float | None = None,
                contiguous: bool = False, tolerance: float = 1e-6) -> bool:
    """Whether segments with ``start`` / ``end`` (N,) seconds, N >= 1, pass :func:`validate_segments`:
    finite, non-negative, each longer than zero, none overlapping the previous one (by more than
    ``tolerance``), no gap when ``contiguous``, ending by ``max_duration``. Whole-array comparisons."""
    if len(start) == 0:
        return False
    with np.errstate(invalid="ignore"):
        ok = bool(
            np.isfinite(start).all()
            and np.isfinite(end).all()
            and (start >= 0).all()
            and (end > start).all()
            and (start[1:] >= end[:-1] - tolerance).all()
            and (not contiguous or (start[1:] <= end[:-1] + tolerance).all())
        )
    return ok and (max_duration is None or float(end[-1]) <= max_duration)


def from_durations(phones: Sequence[tuple[str, float]], start: float = 0.0) -> list[Segment]:
    """Contiguous segments from ``(phone, duration)`` pairs in order."""
    out: list[Segment] = []
    t = start
    for phone, dur in phones:
        out.append(Segment(phone, t, t + dur))
        t += dur
    return out
