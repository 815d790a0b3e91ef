"""Phone sets and the one reviewed phone table.

Every input phone set (ARPAbet as CMUdict and the Montreal Forced Aligner write it, Festival's US radio
phones, X-SAMPA, espeak-ng's English mnemonics, IPA as espeak-ng writes it) is mapped onto the internal
inventory: lower-case ARPAbet without stress plus ``pau``. The mapping and each internal phone's
features (class, place, manner, voicing, rounding, Oculus viseme, Azure/SAPI viseme id, VocalTractLab
German-SAMPA symbol) live in one table, ``lipsync/data/phones.tsv``; this module only reads it.

A few input symbols stand for two internal phones (syllabic consonants ``el`` → ``ah l``, r-coloured
diphthongs ``A@`` → ``aa r``...). :func:`normalize` expands them in place; :func:`normalize_segments`
splits such a segment's time equally among its phones.
"""

from __future__ import annotations

import unicodedata
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from typing import Literal

from .errors import FieldError, UnknownPhone
from .segments import Segment

#: Names accepted as ``phone_set``.
PHONE_SETS: tuple[str, ...] = ("internal", "arpabet", "festival", "xsampa", "espeak", "ipa")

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


# Fallback classes for symbols outside the table (documented in docs/formats.md): a vowel-looking first
# character gives ``ah``; a first letter that starts an internal consonant gives that consonant;
# anything else, ``hh`` (it takes the lip shape of its neighbours, the least harmful guess).
_VOWEL_CHARS = set("aeiouAEIOUVQ@{}369æɑɒɐəɛɜɝɚɪɨʉɔʊʌᵻøœɶɯɤɵɘ")
_CONSONANT_LETTERS = {
    "b": "b",
    "c": "k",
    "d": "d",
    "f": "f",
    "g": "g",
    "h": "hh",
    "j": "jh",
    "k": "k",
    "l": "l",
    "m": "m",
    "n": "n",
    "p": "p",
    "q": "k",
    "r": "r",
    "s": "s",
    "t": "t",
    "v": "v",
    "w": "w",
    "x": "k",
    "z": "z",
    "ɡ": "g",
    "ɹ": "r",
    "ʃ": "sh",
    "ʒ": "zh",
    "θ": "th",
    "ð": "dh",
    "ŋ": "ng",
    "ɲ": "n",
    "ɾ": "d",
    "ʔ": "t",
    "β": "b",
    "ɸ": "f",
    "χ": "k",
    "ʁ": "r",
    "ɬ": "l",
    "ʎ": "l",
    "ç": "hh",
    "ɣ": "g",
}


def fallback_phone(symbol: str) -> str:
    """The broad-class guess for a symbol outside the table: ``pau`` for punctuation only, ``ah`` for
    a vowel-looking first character, the consonant its first letter starts, else ``hh``."""
    s = "".join(
        c for c in _nfc(symbol.strip()) if c.isalnum() or c in _VOWEL_CHARS or c in _CONSONANT_LETTERS
    )
    if not s:
        return PAUSE
    first = s[0]
    if first in _VOWEL_CHARS:
        return "ah"
    return _CONSONANT_LETTERS.get(first.lower(), _CONSONANT_LETTERS.get(first, "hh"))


def _check_set(phone_set: str, field: str) -> None:
    if phone_set not in PHONE_SETS:
        raise UnknownPhone(
            f"unknown phone set {phone_set!r}",
            [FieldError(field, f"phone_set must be one of {', '.join(PHONE_SETS)}")],
        )


def expand(symbol: str, phone_set: str) -> tuple[str, ...] | None:
    """The internal phones one symbol stands for (one or two), or None if it is not in the set."""
    _check_set(phone_set, "phone_set")
    return _lookup(symbol, phone_set)


def normalize(
    symbols: Sequence[str], phone_set: str, *, fallback: bool = False, field: str = "phones"
) -> list[str]:
    """Map ``symbols`` of ``phone_set`` onto internal phones; a symbol standing for two internal phones
    adds both, so the result can be longer than the input. Raises :class:`UnknownPhone` naming every
    unknown symbol as ``{field}/{index}`` unless ``fallback``, which substitutes :func:`fallback_phone`."""
    _check_set(phone_set, "phone_set")
    out: list[str] = []
    errors: list[FieldError] = []
    for i, sym in enumerate(symbols):
        hit = _lookup(sym, phone_set)
        if hit is None:
            if fallback:
                out.append(fallback_phone(sym))
            else:
                errors.append(FieldError(f"{field}/{i}", f"unknown {phone_set} phone {sym!r}"))
            continue
        out.extend(hit)
    if errors:
        raise UnknownPhone(f"{len(errors)} unknown {phone_set} phone symbol(s)", errors)
    return out


def normalize_segments(
    segments: Sequence[Segment], phone_set: str, fallback: bool = False, *, field: str = "phones"
) -> list[Segment]:
    """Segments with internal phones. A symbol that stands for ``k`` internal phones becomes ``k``
    contiguous segments of equal duration covering the original one. Unknown symbols are reported
    as :func:`normalize` does, indexed by input segment."""
    _check_set(phone_set, "phone_set")
    out: list[Segment] = []
    errors: list[FieldError] = []
    for i, seg in enumerate(segments):
        hit = _lookup(seg.phone, phone_set)
        if hit is None:
            if not fallback:
                errors.append(FieldError(f"{field}/{i}", f"unknown {phone_set} phone {seg.phone!r}"))
                continue
            hit = (fallback_phone(seg.phone),)
        k = len(hit)
        step = (seg.end - seg.start) / k
        for j, p in enumerate(hit):
            start = seg.start + j * step
            end = seg.end if j == k - 1 else seg.start + (j + 1) * step
            out.append(Segment(p, start, end))
    if errors:
        raise UnknownPhone(f"{len(errors)} unknown {phone_set} phone symbol(s)", errors)
    return out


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
