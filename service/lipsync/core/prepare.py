"""The one normaliser: every request of every protocol (REST, gRPC and the live streams) is checked
and normalised here before any synthesis, and every fault is a :mod:`lipsync.errors` class naming the
field. :meth:`Normaliser.prepare` turns an :class:`~lipsync.core.types.Utterance` into a
:class:`~lipsync.core.types.Prepared` request (served speaker, offered system, frame rate within the
limits, internal phones with ordered, non-overlapping times, an utterance long enough to synthesize);
:meth:`Normaliser.stream_phones` gives a live stream the same checks for each batch of phones.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..clone import Clone
from ..control import systems as control_systems
from ..control.model import load_kernels
from ..errors import FieldError, InvalidInput, LabelParseError, LipsyncError, NotFound, UnknownPhone
from ..labels import registry as label_formats
from ..segments import Segment, from_durations, validate_segments
from ..settings import Settings
from . import budget
from .types import LabelText, PhoneLike, Prepared, TimedPhones, Utterance


@functools.lru_cache(maxsize=8192)
def _expansion(symbol: str, phone_set: str, language: str | None = None) -> tuple[str, ...] | None:
    """Internal phones of one symbol the phone table reads exactly (cached: the same few dozen
    symbols arrive in every request); None for anything else (approximations, marks, unknowns)."""
    from ..phones import expand

    return expand(symbol, phone_set, language)


def _check_phone_set(phone_set: str) -> None:
    from ..phones import AUTO, PHONE_SETS

    if phone_set not in PHONE_SETS and phone_set != AUTO:
        raise InvalidInput(f"unknown phone set {phone_set!r}",
                           [FieldError("phone_set", f"must be one of {', '.join((*PHONE_SETS, AUTO))}")])


def _locate_warnings(warnings: Sequence[Any], lines: Sequence[Any], fmt: str) -> list[Any]:
    """Approximations addressed by segment index re-addressed to their label line (or JSON item), as
    :func:`lipsync.labels.locate` does for faults."""
    from ..labels import locate

    placed = locate([FieldError(w.field, "") for w in warnings], lines, fmt)
    return [replace(w, field=f.field, line=f.line) for w, f in zip(warnings, placed, strict=True)]


#: the fewest frames of the control model an utterance must cover: every system synthesizes one
#: frame (MLPG keeps each frame's static row), none synthesizes zero
MIN_MODEL_FRAMES = 1


def _check_length(duration: float, model_rate: float, rate: float, field_name: str = "phones") -> None:
    """Refuse an utterance shorter than :data:`MIN_MODEL_FRAMES` frame of the control model, or than
    one frame at the output ``rate``: no trajectory exists for it, and anything answered instead
    (an empty or made-up trajectory) would fail later in the renderer or exporter."""
    # lipsync.resample.frame_count's rule, written out: that module imports scipy.signal (1.3 s)
    n_model = math.floor(duration * model_rate + 0.5)
    n_out = math.floor(duration * rate + 0.5)
    if n_model < MIN_MODEL_FRAMES or n_out < 1:
        least = max((MIN_MODEL_FRAMES - 0.5) / model_rate, 0.5 / rate)
        raise InvalidInput(
            f"the utterance ({duration:.3f} s) is too short: {n_model} frame(s) of the control model at "
            f"{model_rate:g} Hz, {n_out} at {rate:g} Hz",
            [FieldError(field_name, f"the utterance must last at least {least:.3f} s")],
        )



class Normaliser:
    """The checks of one service's requests: ``clones`` (speaker id -> clone) served with
    ``default_speaker``, within ``settings``' limits."""

    def __init__(self, settings: Settings, clones: Mapping[str, Clone], default_speaker: str) -> None:
        self.settings = settings
        self.clones = clones
        self.default_speaker = default_speaker
        self._systems_of: dict[int, list[str]] = {}  # id(clone) -> its systems; clones live as long
        #: phone set -> {symbol: internal phone} of the symbols seen that stand for one phone
        self.symbols: dict[str, dict[str, str]] = {}

    # -- speaker, system, frame rate ---------------------------------------------------------------

    def clone(self, speaker: str | None, field_name: str = "speaker") -> Clone:
        sid = speaker or self.default_speaker
        try:
            return self.clones[sid]
        except KeyError:
            raise NotFound(
                f"speaker {sid!r} does not exist; served: {', '.join(sorted(self.clones))}",
                [FieldError(field_name, f"unknown speaker {sid!r}")],
            ) from None

    def systems(self, clone: Clone) -> list[str]:
        """The systems a clone offers (fixed once loaded: computed once per clone)."""
        systems = self._systems_of.get(id(clone))
        if systems is None:
            offered = getattr(clone.control, "systems", control_systems.names())
            systems = self._systems_of[id(clone)] = list(offered)
        return systems

    def frame_rate(self, clone: Clone, requested: float | None) -> float:
        """The output frame rate: the clone's, or ``requested`` within the settings' range."""
        s = self.settings
        rate = clone.frame_rate if requested is None else float(requested)
        if not (math.isfinite(rate) and s.min_frame_rate <= rate <= s.max_frame_rate):
            raise InvalidInput(
                f"frame rate {requested} is out of range",
                [FieldError("frame_rate", f"must lie in [{s.min_frame_rate}, {s.max_frame_rate}] Hz")],
            )
        return rate

    # -- normalisation -----------------------------------------------------------------------------

    def prepare(self, req: Utterance) -> Prepared:
        """Validate and normalise a request; every fault raises a :mod:`lipsync.errors` class."""
        s = self.settings
        speaker = req.speaker or self.default_speaker
        clone = self.clone(speaker)
        systems = self.systems(clone)
        # No system named: the clone's own default (chosen by cross-validation at build time).
        system = req.system or str(clone.meta.get("default_system") or "phmm")
        if system not in systems:
            raise InvalidInput(
                f"system {system!r} is not offered by speaker {speaker!r}",
                [FieldError("system", f"must be one of {', '.join(systems)}")],
            )
        rate = self.frame_rate(clone, req.frame_rate)
        if req.language is not None:  # the phone tables (and PanPhon) load on first use only
            from ..phones import check_language

            check_language(req.language)
        language = req.language or None
        if req.phone_set:
            _check_phone_set(req.phone_set)
        if (req.phones is None) == (req.labels is None):
            raise InvalidInput(
                "give exactly one of 'phones' and 'labels'",
                [FieldError("phones", "exactly one of phones and labels is required")],
            )
        if isinstance(req.phones, TimedPhones):
            fast = self._prepare_timed(req.phones, req.phone_set or "arpabet", language)
            if fast is not None:
                _check_length(float(fast[2][-1]), clone.frame_rate, rate)
                return Prepared(speaker, clone, system, fast[0], fast[1], fast[2], rate, req)
        if req.phones is not None:
            raw = self._from_phones(req.phones)
            phone_set = req.phone_set or "arpabet"  # a superset of the internal symbols
            where = "phones"
        else:
            assert req.labels is not None
            lines = self._from_labels(req.labels)
            raw = [ll.segment for ll in lines]
            phone_set = req.phone_set or label_formats.get(req.labels.format).default_phone_set
            where = "labels"
        try:
            prefer = None if req.labels is None else label_formats.get(req.labels.format).default_phone_set
            segments, warnings = self._normalize(raw, phone_set, where, language, req.approximate, prefer)
        except UnknownPhone as exc:
            errors = list(exc.errors)
            if req.labels is not None:
                from ..labels import locate  # unknown symbols by line (or espeak item), not segment index

                errors = locate(errors, lines, req.labels.format)
            try:  # the timing faults too (they do not depend on the symbols): every fault at once
                validate_segments(raw, field=where, max_duration=s.max_duration, max_phones=s.max_phones)
            except InvalidInput as timing:
                errors += timing.errors
            raise UnknownPhone(exc.detail if len(errors) == len(exc.errors)
                               else f"{exc.detail}, and {len(errors) - len(exc.errors)} other fault(s)",
                               errors) from None
        if req.labels is not None:
            # Front ends end with a zero-length pause event (espeak); it carries no time.
            segments = [g for g in segments if not (g.phone == "pau" and g.end == g.start)]
            if warnings:
                warnings = _locate_warnings(warnings, lines, req.labels.format)
        if not segments:  # every symbol was a mark (a lone stress or length sign)
            raise InvalidInput("no phone in the utterance", [FieldError(where, "only marks, no phone")])
        validate_segments(segments, field=where, max_duration=s.max_duration, max_phones=s.max_phones)
        _check_length(segments[-1].end, clone.frame_rate, rate, where)
        return Prepared.of_segments(speaker, clone, system, segments, rate, req, warnings)

    def _prepare_timed(self, tp: TimedPhones, phone_set: str, language: str | None = None
                       ) -> tuple[tuple[str, ...], np.ndarray, np.ndarray] | None:
        """Internal phones, starts and ends of timed phones whose symbols each stand for one internal
        phone and whose times pass every check, by whole-array operations; ``None`` sends the
        request down the per-segment path, which splits symbols and names every fault."""
        s = self.settings
        n = len(tp.phones)
        if n > s.max_phones:
            return None
        key = phone_set if language is None else f"{phone_set}/{language}"
        table = self.symbols.get(key)
        if table is None:
            from ..phones import PHONE_SETS

            if phone_set not in PHONE_SETS:  # the per-segment path names the fault; no table per typo
                return None
            if len(self.symbols) > 256:  # one table per (set, language): bounded against odd tags
                self.symbols.clear()
            table = self.symbols.setdefault(key, {})
        try:
            internal = tuple([table[q] for q in tp.phones])
        except (KeyError, TypeError):
            for q in tp.phones:  # learn the one-to-one symbols of this request, then try once more
                hit = _expansion(q, phone_set, language) if isinstance(q, str) else None
                if hit is None or len(hit) != 1:
                    return None
                table[q] = hit[0]
            internal = tuple([table[q] for q in tp.phones])
        try:
            start = np.array(tp.start, dtype=np.float64)
            end = np.array(tp.end, dtype=np.float64)
        except (TypeError, ValueError):
            return None
        if start.shape != (n,) or end.shape != (n,):
            return None
        if not load_kernels().times_ok(start, end, float(s.max_duration), 1e-6):
            return None
        return internal, start, end

    def _from_phones(self, phones: Sequence[PhoneLike] | TimedPhones) -> list[Segment]:
        s = self.settings
        if len(phones) > s.max_phones:
            raise InvalidInput(
                f"{len(phones)} phones exceed the limit of {s.max_phones}",
                [FieldError("phones", f"at most {s.max_phones} phones")],
            )
        if isinstance(phones, TimedPhones):  # one that failed the array checks: name its faults
            phones = phones.specs()
        if all(p.duration is None for p in phones):
            # the usual request (every phone timed) in one pass; a missing start or end (float(None))
            # falls through to the checks below, which name every fault
            try:
                return [Segment(p.phone, float(p.start), float(p.end)) for p in phones]  # type: ignore[arg-type]
            except TypeError:
                pass
        timed = [p.start is not None or p.end is not None for p in phones]
        if all(timed):
            errors = [
                FieldError(f"phones/{i}/{k}", "required")
                for i, p in enumerate(phones)
                for k in ("start", "end")
                if getattr(p, k) is None
            ]
            errors += [
                FieldError(f"phones/{i}/duration", "give start and end, or duration, not both")
                for i, p in enumerate(phones)
                if p.duration is not None
            ]
            if errors:
                raise InvalidInput("timed phones need both start and end", errors)
            return [Segment(p.phone, float(p.start), float(p.end)) for p in phones]  # type: ignore[arg-type]
        errors = []
        for i, p in enumerate(phones):
            if timed[i]:
                errors.append(FieldError(f"phones/{i}", "timed phone among phones given by duration"))
            elif p.duration is None:
                errors.append(FieldError(f"phones/{i}/duration", "required (or give start and end)"))
            elif not (math.isfinite(p.duration) and p.duration > 0):
                errors.append(
                    FieldError(f"phones/{i}/duration", f"must be a positive number, got {p.duration}")
                )
        if errors:
            raise InvalidInput(f"{len(errors)} fault(s) in the phones", errors)
        return from_durations([(p.phone, float(p.duration)) for p in phones])  # type: ignore[arg-type]

    def _from_labels(self, labels: LabelText) -> list[Any]:
        """The label text's segments with their source lines (:class:`lipsync.labels.LabelLine`)."""
        label_formats.get(labels.format, "labels/format")  # InvalidInput naming the valid ones
        budget.check_label_lines(labels.text, self.settings.max_phones)  # before parsing them all
        from ..labels import parse_label_lines

        try:  # a byte-order mark copied with the text into a JSON string is no label
            return parse_label_lines(labels.text.lstrip("\ufeff"), labels.format)
        except LipsyncError:
            raise
        except (ValueError, KeyError, IndexError, TypeError) as exc:
            # A parser fault the parser did not classify is still the caller's label text.
            raise LabelParseError(
                f"the {labels.format} labels cannot be parsed: {exc}", [FieldError("labels/text", str(exc))]
            ) from exc

    @staticmethod
    def _normalize(raw: list[Segment], phone_set: str, where: str, language: str | None = None,
                   approximate: bool = True, prefer: str | None = None) -> tuple[list[Segment], list[Any]]:
        """Internal phones and the approximations made; a symbol standing for two phones splits its
        segment (lipsync.phones). Known one-to-one symbols are looked up in a cache; anything else
        goes through :func:`lipsync.phones.map_segments`, which reads IPA, X-SAMPA and espeak-ng
        symbols by articulatory features, merges marks, detects ``auto`` (``prefer``, a label
        format's own set, first among sets that read the symbols alike) and reports unknowns."""
        from ..phones import AUTO_ORDER, map_segments

        out: list[Segment] = []
        for seg in raw:
            hit = _expansion(seg.phone, phone_set, language)
            if hit is None or len(hit) != 1:
                order = tuple(dict.fromkeys([prefer, *AUTO_ORDER])) if prefer in AUTO_ORDER else AUTO_ORDER
                m = map_segments(raw, phone_set, language=language, approximate=approximate, field=where,
                                 candidates=order)
                return m.segments, list(m.approximations)
            out.append(seg if hit[0] == seg.phone else Segment(hit[0], seg.start, seg.end))
        return out, []

    # -- live streams ------------------------------------------------------------------------------

    def stream_phones(self, phone_set: str | None, language: str | None = None,
                      approximate: bool = True) -> StreamPhones:
        """The normaliser of one live stream's phones, symbols of ``phone_set`` (as an offline
        request: ARPAbet, a superset of the internal symbols, when ``None``; ``auto`` is detected on
        the first batch and kept) read in ``language``."""
        from ..phones import check_language

        phone_set = phone_set or "arpabet"
        _check_phone_set(phone_set)
        check_language(language)
        s = self.settings
        return StreamPhones(phone_set, s.max_phones, s.max_duration, language or None, approximate)


@dataclass
class StreamPhones:
    """The checks of a live stream's phones, batch by batch: each phone timed (``start``/``end``,
    audio-clock seconds) or given by a positive ``duration`` (following the previous phone), the
    whole stream within ``max_phones`` and ``max_duration``, the symbols those of ``phone_set`` in
    ``language``. Faults name the phone by its index in the stream (``phones/12/end``); the
    approximations of the last batch are in :attr:`last_warnings`, addressed the same way."""

    phone_set: str
    max_phones: int | None = None
    max_duration: float | None = None
    language: str | None = None
    approximate: bool = True
    last_warnings: list[Any] = field(default_factory=list)

    def __call__(self, phones: Sequence[Any], n_before: int, t_end: float) -> tuple[list[Segment], float]:
        """Internal segments of ``phones``, which follow ``n_before`` phones ending at ``t_end`` (s),
        and the end (s) of the last of them on the input's clock."""
        raw: list[Segment] = []
        errors: list[FieldError] = []
        t = t_end
        for i, p in enumerate(phones):
            where = f"phones/{n_before + i}"
            start, end, dur = getattr(p, "start", None), getattr(p, "end", None), getattr(p, "duration", None)
            if dur is not None:
                if start is not None or end is not None:
                    errors.append(FieldError(where, "give start and end, or duration, not both"))
                    continue
                if not (isinstance(dur, (int, float)) and math.isfinite(dur) and dur > 0):
                    errors.append(FieldError(f"{where}/duration", f"must be a positive number, got {dur}"))
                    continue
                raw.append(Segment(str(p.phone), t, t + float(dur)))
            else:
                if start is None or end is None:
                    errors.append(FieldError(where, "start and end (or duration) are required"))
                    continue
                raw.append(Segment(str(p.phone), float(start), float(end)))
            t = raw[-1].end
        if self.max_phones is not None and n_before + len(phones) > self.max_phones:
            errors.append(FieldError("phones", f"the stream exceeds the limit of {self.max_phones} phones"))
        if raw and self.max_duration is not None and raw[-1].end > self.max_duration:
            errors.append(FieldError("phones", f"the stream lasts over the limit of {self.max_duration} s"))
        if errors:
            raise InvalidInput(f"{len(errors)} fault(s) in the streamed phones", errors)
        try:
            if self.phone_set == "auto":  # detected on the first batch, then fixed for the stream
                from ..phones import map_segments

                m = map_segments(raw, "auto", language=self.language, approximate=self.approximate)
                self.phone_set = m.phone_set
                segments, warnings = m.segments, list(m.approximations)
            else:
                segments, warnings = Normaliser._normalize(raw, self.phone_set, "phones", self.language,
                                                           self.approximate)
        except InvalidInput as exc:
            raise type(exc)(exc.detail, [_shift_index(e, n_before) for e in exc.errors]) from None
        self.last_warnings = [replace(w, field=_shift_index(FieldError(w.field, ""), n_before).field)
                              for w in warnings]
        return segments, (raw[-1].end if raw else t_end)


def _shift_index(e: FieldError, offset: int) -> FieldError:
    """``e`` with the phone index of its field (``phones/3/...``) moved by ``offset``."""
    parts = e.field.split("/")
    if len(parts) < 2 or not parts[1].isdigit():
        return e
    parts[1] = str(int(parts[1]) + offset)
    return FieldError("/".join(parts), e.reason, e.line)


#: what a live stream calls with each batch of phones (:class:`StreamPhones`)
PhoneNormaliser = Callable[[Sequence[Any], int, float], tuple[list[Segment], float]]
