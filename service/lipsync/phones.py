"""Phone sets and the one reviewed phone table.

Every input phone set (ARPAbet as CMUdict and the Montreal Forced Aligner write it, Festival's US radio
phones, X-SAMPA, espeak-ng's English mnemonics, IPA as espeak-ng writes it) is mapped onto the internal
inventory: lower-case ARPAbet without stress plus ``pau``. The mapping and each internal phone's
features (class, place, manner, voicing, rounding, Oculus viseme, Azure/SAPI viseme id, VocalTractLab
German-SAMPA symbol) live in one table, ``lipsync/data/phones.tsv``; this module only reads it.

Symbols outside the table (any IPA segment, X-SAMPA, espeak-ng mnemonics of every language) are read
as IPA and mapped by articulatory features (:mod:`lipsync.phonology`); :func:`map_segments` reports
each such approximation. Pauses, non-segmental marks and TIMIT closures are handled here too.

A few input symbols stand for two internal phones (syllabic consonants ``el`` → ``ah l``, r-coloured
diphthongs ``A@`` → ``aa r``...). :func:`normalize` expands them in place; :func:`normalize_segments`
splits such a segment's time equally among its phones.
"""

from __future__ import annotations

import re
import unicodedata
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from typing import Literal

from . import phonology
from .errors import FieldError, InvalidInput, UnknownPhone
from .segments import Segment

#: Names of the phone sets of the table (``phone_set`` also accepts :data:`AUTO`).
PHONE_SETS: tuple[str, ...] = ("internal", "arpabet", "festival", "xsampa", "espeak", "ipa")
#: ``phone_set`` value asking for detection (:func:`detect_phone_set`).
AUTO = "auto"

#: The internal inventory, in table order (``pau`` first).
PAUSE = "pau"

#: Symbols that mean a pause in every phone set (compared case-insensitively); the empty symbol too.
PAUSE_SYMBOLS: frozenset[str] = frozenset({"pau", "sil", "sp", "_", "#", "h#", ""})

#: Sets whose symbols are matched case-insensitively (ARPAbet is written both ways; Festival lower).
_CASELESS = frozenset({"internal", "arpabet", "festival"})

Kind = Literal["vowel", "consonant", "pause"]


@dataclass(frozen=True)
class PhoneInfo:
    """Features of one internal phone (one row of ``phones.tsv``).

    ``oculus`` is the Oculus/Meta viseme name (``sil PP FF TH DD kk CH SS nn RR aa E ih oh ou``),
    ``azure`` the Azure/SAPI viseme id 0–21, ``vtl`` the VocalTractLab German-SAMPA symbols that
    synthesize it (empty only for ``pau``). ``rounded`` marks lip rounding or protrusion as English
    speakers produce it (also for ``w r sh zh ch jh``)."""

    phone: str
    kind: Kind
    place: str
    manner: str
    voiced: bool
    rounded: bool
    oculus: str
    azure: int
    vtl: tuple[str, ...]

    @property
    def is_vowel(self) -> bool:
        return self.kind == "vowel"

    @property
    def is_consonant(self) -> bool:
        return self.kind == "consonant"


@dataclass(frozen=True)
class _Table:
    info: dict[str, PhoneInfo]
    #: phone_set -> symbol (folded as :func:`_fold` does) -> internal phones
    maps: dict[str, dict[str, tuple[str, ...]]]
    #: phone_set -> internal phone -> the symbol written for it
    canonical: dict[str, dict[str, str]]


def _cells(text: str) -> list[str]:
    return [] if text.strip() in ("", "-") else text.split()


def _nfc(s: str) -> str:
    return unicodedata.normalize("NFC", s)


@lru_cache(maxsize=1)
def _table() -> _Table:
    text = resources.files("lipsync").joinpath("data/phones.tsv").read_text(encoding="utf-8")
    header: list[str] | None = None
    info: dict[str, PhoneInfo] = {}
    maps: dict[str, dict[str, tuple[str, ...]]] = {s: {} for s in PHONE_SETS}
    canonical: dict[str, dict[str, str]] = {s: {} for s in PHONE_SETS}
    for lineno, raw in enumerate(text.splitlines(), 1):
        if not raw.strip() or raw.startswith("# "):
            continue
        cols = raw.split("\t")
        if header is None:
            header = cols
            continue
        if len(cols) != len(header):
            raise RuntimeError(f"phones.tsv:{lineno}: {len(cols)} columns, expected {len(header)}")
        row = dict(zip(header, cols, strict=True))
        phones = tuple(row["phone"].split())
        if len(phones) == 1:
            p = phones[0]
            info[p] = PhoneInfo(
                phone=p,
                kind=row["kind"],  # type: ignore[arg-type]
                place=row["place"],
                manner=row["manner"],
                voiced=row["voiced"] == "1",
                rounded=row["rounded"] == "1",
                oculus=row["oculus"],
                azure=int(row["azure"]),
                vtl=tuple(_cells(row["vtl"])),
            )
        for name in PHONE_SETS:
            for i, sym in enumerate(_cells(row[name])):
                key = _fold(sym, name)
                if key in maps[name]:
                    raise RuntimeError(f"phones.tsv:{lineno}: {name} symbol {sym!r} listed twice")
                maps[name][key] = phones
                if i == 0 and len(phones) == 1:
                    canonical[name].setdefault(phones[0], sym)
    return _Table(info, maps, canonical)


def _fold(symbol: str, phone_set: str) -> str:
    s = _nfc(symbol.strip())
    return s.lower() if phone_set in _CASELESS else s


# Marks stripped before a second look-up: stress and length, tie bars (IPA), which never change the
# internal phone. Syllabicity and rhoticity are kept because they do (``n̩`` → ``ah n``).
_STRESS = {
    "arpabet": "",
    "festival": "",
    "internal": "",
    "xsampa": "\"%'",
    "espeak": "',%=",
    "ipa": "ˈˌ'",
}
_LENGTH = {"xsampa": ":", "espeak": "", "ipa": "ːˑ"}
_TIES = "\u0361\u035c"


def _lookup(symbol: str, phone_set: str) -> tuple[str, ...] | None:
    maps = _table().maps[phone_set]
    key = _fold(symbol, phone_set)
    if key.lower() in PAUSE_SYMBOLS:
        return (PAUSE,)
    hit = maps.get(key)
    if hit is not None:
        return hit
    if phone_set == "arpabet" and key[-1:] in ("0", "1", "2"):
        # CMUdict/MFA stress digits sit on vowels (and syllabic consonants) only.
        base = maps.get(key[:-1])
        if base is not None and _table().info[base[0]].kind == "vowel":
            return base
        return None
    stripped = key.lstrip(_STRESS.get(phone_set, ""))
    stripped = "".join(c for c in stripped if c not in _TIES)
    for c in _LENGTH.get(phone_set, ""):
        stripped = stripped.replace(c, "")
    if stripped != key and stripped:
        return maps.get(stripped)
    return None


# --- reading one symbol ------------------------------------------------------------------------------

#: TIMIT stop closures: the closure of a stop is that stop (merged with its release when one follows).
CLOSURES: dict[str, str] = {"bcl": "b", "dcl": "d", "gcl": "g", "pcl": "p", "tcl": "t", "kcl": "k"}
#: Symbols that are no phone of their own and give their time to the previous segment: TIMIT's
#: epenthetic silence (a few ms between a fricative and a stop, no mouth gesture).
_ATTACH_WORDS = frozenset({"epi"})


def _is_pause_symbol(key: str, phone_set: str) -> bool:
    low = key.lower()
    if low in PAUSE_SYMBOLS or low in ("ssil", "spn", "brth", "br", "ns", "#", "##"):
        return True
    # espeak-ng's pauses all start with "_" (``_: _:: _! _| _^_``), MBROLA's are ``_`` and ``#``
    return low.startswith("_") or (phone_set == "espeak" and low == "||")


#: Marks that are no segment (stress, length, espeak-ng's palatalisation ``;``) need no list: they read
#: as IPA without a segment (:func:`lipsync.phonology.map_ipa`) and become marks.
_LANGUAGE_SWITCH = re.compile(r"^\([a-z]{2,3}(-[a-z0-9]+)*\)$")


@dataclass(frozen=True)
class Reading:
    """What one input symbol is: ``kind`` ``phone`` (``phones`` holds one or two internal phones),
    ``pause`` or ``mark`` (no phone: its time joins the previous segment); ``approx`` says how a symbol
    outside the reviewed table was mapped (None for a table symbol)."""

    kind: Literal["phone", "pause", "mark"]
    phones: tuple[str, ...]
    approx: phonology.Mapping | None = None
    #: a mark that belongs to the next segment (a stress mark precedes its syllable)
    forward: bool = False


_PAUSE_READING = Reading("pause", (PAUSE,))
_MARK_READING = Reading("mark", ())
_STRESS_READING = Reading("mark", (), forward=True)
_STRESS_CHARS = set("ˈˌ'\",%")


def _ascii_symbol(key: str, phone_set: str) -> bool:
    """X-SAMPA is ASCII; espeak-ng mnemonics are too, but for tone letters and modifier letters
    (``˥``, ``ʲ``) some voices use."""
    if phone_set == "espeak":
        return all(c.isascii() or unicodedata.category(c) in ("Sk", "Lm") for c in key)
    return key.isascii()


def _features(ipa: str) -> Reading:
    m = phonology.map_ipa(ipa)
    if not m.phones:
        return _STRESS_READING if ipa and set(ipa) <= _STRESS_CHARS else _MARK_READING
    return Reading("phone", m.phones, None if m.exact else m)


@lru_cache(maxsize=16384)
def read_symbol(symbol: str, phone_set: str, language: str | None = None) -> Reading:
    """One symbol of ``phone_set`` (not ``auto``) in ``language`` (BCP-47; ``None``: English). English
    readings come from the reviewed table; IPA, X-SAMPA and espeak-ng symbols outside it, and every
    such symbol of another language, are read as IPA and mapped by articulatory features
    (:mod:`lipsync.phonology`). Raises :class:`lipsync.phonology.UnreadableSymbol` when no reading
    exists."""
    key = _fold(symbol, phone_set)
    if _is_pause_symbol(key, phone_set):
        return _PAUSE_READING
    english = phonology.is_english(language)
    if phone_set in ("internal", "arpabet", "festival"):
        low = key.lower()
        if low in CLOSURES:
            return Reading("phone", (CLOSURES[low],))
        if low in _ATTACH_WORDS:
            return _MARK_READING
        for s in (phone_set, "arpabet", "festival") if phone_set == "internal" else (phone_set,):
            hit = _lookup(symbol, s)
            if hit is not None:
                return Reading("phone", hit)
        if low == "ax-h":  # TIMIT's devoiced schwa
            return Reading("phone", ("ah",))
        raise phonology.UnreadableSymbol(f"unknown {phone_set} phone {symbol!r}")
    if _LANGUAGE_SWITCH.match(key):  # espeak-ng's "(en)" ... "(ja)": a switch of phoneme table
        return _MARK_READING
    if english:
        hit = _lookup(symbol, phone_set)
        if hit is not None:
            return Reading("phone", hit)
    if phone_set in ("xsampa", "espeak") and not _ascii_symbol(key, phone_set):
        raise phonology.UnreadableSymbol(f"{symbol!r} is not ASCII, so no {phone_set} symbol")
    if phone_set in ("xsampa", "espeak") and key and set(key) <= _STRESS_CHARS:
        return _STRESS_READING
    if phone_set == "xsampa":
        return _features(phonology.xsampa_to_ipa(key))
    if phone_set == "espeak":
        return _features(phonology.espeak_to_ipa(key, language))
    return _features(key)


def _check_set(phone_set: str, field: str, allow_auto: bool = False) -> None:
    if phone_set not in PHONE_SETS and not (allow_auto and phone_set == AUTO):
        raise UnknownPhone(
            f"unknown phone set {phone_set!r}",
            [FieldError(field, f"phone_set must be one of {', '.join((*PHONE_SETS, AUTO))}")],
        )


def check_language(language: str | None, field: str = "language") -> None:
    """:class:`InvalidInput` unless ``language`` is None or a well-formed BCP-47 tag."""
    if language is not None and not phonology.valid_language(language):
        raise InvalidInput(f"{language!r} is not a BCP-47 language tag",
                           [FieldError(field, "must be a BCP-47 language tag such as 'fr' or 'pt-BR'")])


def expand(symbol: str, phone_set: str, language: str | None = None) -> tuple[str, ...] | None:
    """The internal phones one symbol stands for (one or two) when the reviewed table reads it
    exactly, else None (features, marks and unknown symbols go through :func:`map_segments`)."""
    _check_set(phone_set, "phone_set", allow_auto=True)
    if phone_set == AUTO:
        return None
    try:
        r = read_symbol(symbol, phone_set, language)
    except phonology.UnreadableSymbol:
        return None
    return r.phones if r.kind != "mark" and r.approx is None else None


@dataclass(frozen=True)
class Approximation:
    """An input symbol outside the reviewed table, mapped by features: ``field`` addresses it
    (``phones/3``), ``phones`` what it became, ``ipa`` how it was read, ``distance`` the weighted
    feature distance (:data:`lipsync.phonology.WEIGHTS`), ``reason`` the features that differ."""

    field: str
    symbol: str
    phones: tuple[str, ...]
    ipa: str
    distance: float
    reason: str
    #: the 1-based source line of a label text (``field`` is then ``labels``)
    line: int | None = None

    def message(self) -> str:
        return (f"{self.symbol!r} (IPA {self.ipa}) approximated as {' '.join(self.phones)}: "
                f"{self.reason}")


@dataclass
class Mapped:
    """Result of :func:`map_segments`: the internal segments, the phone set used (``auto`` resolved)
    and the approximations made."""

    segments: list[Segment]
    phone_set: str
    approximations: list[Approximation]


def _read_all(symbols: Sequence[str], phone_set: str, language: str | None, field: str
              ) -> tuple[list[Reading | None], list[FieldError]]:
    out: list[Reading | None] = []
    errors: list[FieldError] = []
    for i, sym in enumerate(symbols):
        try:
            out.append(read_symbol(sym, phone_set, language))
        except phonology.UnreadableSymbol as e:
            out.append(None)
            msg = str(e) if phone_set in ("xsampa", "espeak", "ipa") else f"unknown {phone_set} phone {sym!r}"
            errors.append(FieldError(f"{field}/{i}", msg))
    return out, errors


#: Sets tried by ``auto``, in order of preference when several read the input identically.
AUTO_ORDER: tuple[str, ...] = ("arpabet", "festival", "espeak", "xsampa", "ipa")


def detect_phone_set(symbols: Sequence[str], language: str | None = None, *,
                     candidates: Sequence[str] = AUTO_ORDER, field: str = "phone_set") -> str:
    """The phone set of ``symbols`` where that is unambiguous: the sets that read every symbol from
    the reviewed table (no approximation) and agree on the phones, else the sets that read every
    symbol with the fewest approximations, if they agree. :class:`UnknownPhone` names the sets when
    they disagree (``ambiguous``) or when none reads every symbol."""
    scored: list[tuple[int, str, tuple[tuple[str, ...], ...]]] = []
    for name in candidates:
        readings, errors = _read_all(symbols, name, language, "phones")
        if errors:
            continue
        approx = sum(1 for r in readings if r is not None and r.approx is not None)
        scored.append((approx, name, tuple(r.phones for r in readings if r is not None)))
    if not scored:
        raise UnknownPhone("no phone set reads every symbol",
                           [FieldError(field, f"none of {', '.join(candidates)} reads every symbol; "
                                              "name the phone set")])
    best = min(a for a, _, _ in scored)
    top = [(n, p) for a, n, p in scored if a == best]
    if len({p for _, p in top}) > 1:
        names = [n for n, _ in top]
        raise UnknownPhone("the phone set is ambiguous",
                           [FieldError(field, f"{' and '.join(names)} read these symbols differently; "
                                              "name the phone set")])
    return top[0][0]


def map_segments(segments: Sequence[Segment], phone_set: str, *, language: str | None = None,
                 approximate: bool = True, field: str = "phones",
                 candidates: Sequence[str] = AUTO_ORDER) -> Mapped:
    """Segments with internal phones, the phone set read (``auto`` detected among ``candidates``) and
    the approximations. A symbol standing for ``k`` phones becomes ``k`` contiguous segments of equal
    duration; a pause symbol becomes ``pau``; a mark (stress, length, espeak-ng ``;``, TIMIT ``epi``)
    gives its time to the previous segment (the next one when it comes first); a TIMIT closure and
    the release of the same stop become one segment. Unreadable symbols, and approximations when not
    ``approximate``, raise :class:`UnknownPhone` naming every one as ``{field}/{index}``."""
    _check_set(phone_set, "phone_set", allow_auto=True)
    check_language(language)
    if phone_set == AUTO:
        phone_set = detect_phone_set([s.phone for s in segments], language, candidates=candidates)
    readings, errors = _read_all([s.phone for s in segments], phone_set, language, field)
    approximations: list[Approximation] = []
    for i, (seg, r) in enumerate(zip(segments, readings, strict=True)):
        if r is not None and r.approx is not None:
            a = r.approx
            approximations.append(Approximation(f"{field}/{i}", seg.phone, a.phones, a.ipa, a.distance,
                                                a.reason))
            if not approximate:
                errors.append(FieldError(f"{field}/{i}", f"{seg.phone!r} is outside the {phone_set} "
                                                         "table (approximate is off)"))
    if errors:
        raise UnknownPhone(f"{len(errors)} unknown {phone_set} phone symbol(s)", errors)
    out: list[Segment] = []
    closure: list[bool] = []
    pending = 0.0  # start of marks waiting for the next segment (leading marks, stress marks)
    have_pending = False
    for seg, r in zip(segments, readings, strict=True):
        assert r is not None
        if r.kind == "mark":
            if out and not r.forward:
                out[-1] = Segment(out[-1].phone, out[-1].start, max(out[-1].end, seg.end))
            elif not have_pending:
                pending, have_pending = seg.start, True
            continue
        start = pending if have_pending else seg.start
        have_pending = False
        is_closure = seg.phone.lower() in CLOSURES and phone_set in ("internal", "arpabet", "festival")
        if out and closure[-1] and r.phones == (out[-1].phone,):
            out[-1] = Segment(out[-1].phone, out[-1].start, seg.end)  # closure + release: one stop
            closure[-1] = False
            continue
        k = len(r.phones)
        step = (seg.end - start) / k
        for j, p in enumerate(r.phones):
            t0 = start + j * step
            t1 = seg.end if j == k - 1 else start + (j + 1) * step
            out.append(Segment(p, t0, t1))
            closure.append(is_closure)
    return Mapped(out, phone_set, approximations)


def normalize(symbols: Sequence[str], phone_set: str, *, approximate: bool = True,
              language: str | None = None, field: str = "phones") -> list[str]:
    """Map ``symbols`` of ``phone_set`` onto internal phones (:func:`map_segments` without times:
    marks vanish, a symbol standing for two phones adds both)."""
    segs = [Segment(s, float(i), float(i + 1)) for i, s in enumerate(symbols)]
    return [g.phone for g in map_segments(segs, phone_set, language=language, approximate=approximate,
                                          field=field).segments]


def normalize_segments(segments: Sequence[Segment], phone_set: str, approximate: bool = True, *,
                       language: str | None = None, field: str = "phones") -> list[Segment]:
    """The segments of :func:`map_segments` (approximations dropped from the result)."""
    return map_segments(segments, phone_set, language=language, approximate=approximate,
                        field=field).segments


def to_set(phones: Iterable[str], phone_set: str) -> list[str]:
    """Write internal phones as symbols of ``phone_set`` (the first symbol of each table cell), so that
    ``normalize(to_set(p, s), s) == p``. Raises :class:`UnknownPhone` for non-internal phones."""
    _check_set(phone_set, "phone_set")
    canon = _table().canonical[phone_set]
    out: list[str] = []
    errors: list[FieldError] = []
    for i, p in enumerate(phones):
        sym = canon.get(p)
        if sym is None:
            errors.append(FieldError(f"phones/{i}", f"{p!r} is not an internal phone"))
        else:
            out.append(sym)
    if errors:
        raise UnknownPhone(f"{len(errors)} phone(s) outside the internal inventory", errors)
    return out


def inventory() -> tuple[str, ...]:
    """The internal phones in table order, ``pau`` first."""
    return tuple(_table().info)


def symbols(phone_set: str) -> dict[str, tuple[str, ...]]:
    """Every symbol the table lists for ``phone_set`` (folded: lower-case for caseless sets) with its
    internal phones. Pause symbols common to all sets are in :data:`PAUSE_SYMBOLS`."""
    _check_set(phone_set, "phone_set")
    return dict(_table().maps[phone_set])


def info(phone: str) -> PhoneInfo:
    """Features of an internal phone; :class:`UnknownPhone` for anything else."""
    try:
        return _table().info[phone]
    except KeyError:
        raise UnknownPhone(
            f"{phone!r} is not an internal phone", [FieldError("phone", f"unknown internal phone {phone!r}")]
        ) from None


def is_pause(phone: str) -> bool:
    return phone == PAUSE
