"""Any IPA segment -> the clone's internal phones, by the articulatory features that decide the visible
shape; X-SAMPA and espeak-ng mnemonics are read as IPA first.

What this module owns:

* **Features.** Each IPA segment (base letter + diacritics: nasalisation, length, syllabicity,
  aspiration, palatalisation, ties ...) gets PanPhon's 24 articulatory features (Mortensen et al. 2016,
  ``panphon`` on PyPI, MIT; its tables ship in the wheel). Stress, tone letters/digits and syllable
  marks are not segments and are dropped first (:func:`clean_ipa`).
* **Nearest phone.** Each internal phone but ``pau`` and the three gliding diphthongs has a reference
  IPA segment (:data:`REFERENCE`). A segment maps to the reference with the smallest weighted feature
  distance ``d(a, b) = sum_f w_f |a_f - b_f| / 2`` (PanPhon values are -1, 0, +1), weights
  :data:`WEIGHTS`: large on what the face shows (lip rounding/protrusion ``round``, labial place
  ``lab``, vowel openness ``hi lo``, consonant vs vowel ``syl cons``), middling on frontness ``back``
  and the tongue tip's place ``cor ant distr`` (dental vs alveolar vs postalveolar, seen between the
  lips), manner ``cont son strid delrel lat``; small or zero on what the face does not show (voicing,
  nasality, aspiration, glottalisation, tenseness, length, tone). So French /y/ (+round, front) lands on
  ``uw`` (d = 1.0, frontness only) rather than ``iy`` (d = 6.0, rounding and labiality): the clone has
  no front rounded vowel, and its lips, the visible part, are those of /u/ (the paper's /y/ and /u/
  share the protruded lip target); nasal vowels land on their oral counterparts (nasality weighs the
  same against every oral reference, so it never decides).
* **Diphthongs.** A symbol with two vowel segments whose nearest phones form an English diphthong
  (a+i -> ``ay``, a+u -> ``aw``, o+i -> ``oy``, e+i -> ``ey``, o+u -> ``ow``) gives that diphthong;
  otherwise each segment gives its phone (identical neighbours merged).
* **X-SAMPA** through PanPhon's X-SAMPA -> IPA table; **espeak-ng mnemonics** through espeak-ng's own
  readings per language (``data/espeak_ipa.tsv``, written by ``python3 -m lipsync.gen_espeak_ipa``)
  and, for the rest, the Kirshenbaum character table espeak-ng itself uses (:data:`KIRSHENBAUM`).

Every result records why (:class:`Mapping`: the IPA read, the distance, the features that differ).
Pure: imports numpy, panphon (lazily) and the standard library.
"""

from __future__ import annotations

import re
import unicodedata
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from typing import Any

import numpy as np

#: PanPhon's feature names, in its order, then ``labiodental``: PanPhon has no feature that separates
#: labiodental from bilabial place (only ``strid`` on f/v, not on ɱ ʋ), and the lower lip on the upper
#: teeth is one of the most visible places; it is +1 for f v ɱ ʋ ⱱ and labials with the dental mark.
FEATURES: tuple[str, ...] = (
    "syl", "son", "cons", "cont", "delrel", "lat", "nas", "strid", "voi", "sg", "cg", "ant", "cor",
    "distr", "lab", "hi", "lo", "back", "round", "velaric", "tense", "long", "hitone", "hireg",
    "labiodental")
_PANPHON = FEATURES[:-1]
_LABIODENTAL = set("fvɱʋⱱ")

#: Weight of each feature in the distance (see the module docstring for why).
WEIGHTS: dict[str, float] = {
    "syl": 2.0, "son": 1.0, "cons": 2.0, "cont": 1.0, "delrel": 1.0, "lat": 1.0, "nas": 0.5,
    "strid": 1.0, "voi": 0.25, "sg": 0.0, "cg": 0.0, "ant": 1.0, "cor": 1.5, "distr": 1.0, "lab": 3.0,
    "hi": 1.5, "lo": 1.5, "back": 1.0, "round": 3.0, "velaric": 0.0, "tense": 0.5, "long": 0.0,
    "hitone": 0.0, "hireg": 0.0, "labiodental": 3.0}

#: Internal phones that English speakers round or protrude (``rounded`` in ``phones.tsv``; a test
#: checks the two agree). Their references are +round whatever PanPhon says of the IPA letter (it has
#: ʃ ʒ t͡ʃ d͡ʒ unrounded): the clone's ``sh`` is protruded, so an unrounded [ɕ] or [t͡s] must not take it.
ROUNDED: frozenset[str] = frozenset({"ao", "aw", "er", "ow", "oy", "uh", "uw", "ch", "jh", "r", "sh", "w",
                                     "zh"})

#: The IPA segment each internal phone is compared with (its target; ``ey``/``ow`` by their onsets).
REFERENCE: dict[str, str] = {
    "aa": "ɑ", "ae": "æ", "ah": "ʌ", "ao": "ɔ", "eh": "ɛ", "er": "ɜ˞", "ey": "e", "ih": "ɪ", "iy": "i",
    "ow": "o", "uh": "ʊ", "uw": "u", "b": "b", "ch": "t͡ʃ", "d": "d", "dh": "ð", "f": "f", "g": "ɡ",
    "hh": "h", "jh": "d͡ʒ", "k": "k", "l": "l", "m": "m", "n": "n", "ng": "ŋ", "p": "p", "r": "ɹ",
    "s": "s", "sh": "ʃ", "t": "t", "th": "θ", "v": "v", "w": "w", "y": "j", "z": "z", "zh": "ʒ"}

_DIPHTHONGS: dict[tuple[str, str], str] = {}
for _a in ("aa", "ae", "ah"):
    for _b, _d in (("ih", "ay"), ("iy", "ay"), ("uh", "aw"), ("uw", "aw")):
        _DIPHTHONGS[(_a, _b)] = _d
for _a in ("ao", "ow"):
    _DIPHTHONGS[(_a, "ih")] = _DIPHTHONGS[(_a, "iy")] = "oy"
for _a in ("ey", "eh"):
    _DIPHTHONGS[(_a, "ih")] = _DIPHTHONGS[(_a, "iy")] = "ey"
for _a in ("ow", "ah"):
    _DIPHTHONGS.setdefault((_a, "uh"), "ow")
    _DIPHTHONGS.setdefault((_a, "uw"), "ow")

#: Marks that are no segment: stress, tone letters, syllable and linking marks, length (length does
#: not change the lip target), the extra-short and non-syllabic marks are kept (PanPhon reads them).
_DROP = set("-ˈˌ'ːˑ˥˦˧˨˩꜒꜓꜔꜕꜖.‿|‖↗↘0123456789" "\u0300\u0301\u0302\u0304\u0306\u030b\u030c\u030f")
#: Spellings PanPhon lacks, rewritten to ones it has.
#: PanPhon gives ɐ the features of e; it is the near-open central vowel, read as ə. Greek ε and Φ
#: are what some espeak-ng voices write for ɛ and ɸ.
_RESPELL = {"ɐ": "ə", "ε": "ɛ", "Φ": "ɸ", "ɝ": "ɜ˞", "ɚ": "ə˞", "ᵻ": "ɨ", "g": "ɡ", "ʦ": "t͡s",
            "ʣ": "d͡z", "ʧ": "t͡ʃ", "ʤ": "d͡ʒ", "ʨ": "t͡ɕ", "ʥ": "d͡ʑ", "ɫ": "lˠ", "ɩ": "ɪ", "ɷ": "ʊ",
            "ʚ": "ɞ", "ɼ": "r"}
_TIE = "\u0361"

#: espeak-ng's Kirshenbaum ASCII -> IPA table (``ipa1`` of espeak-ng's dictionary.c), code points for
#: the characters 0x20..0x7f.
_IPA1 = (
    0x20, 0x21, 0x22, 0x2b0, 0x24, 0x25, 0x0e6, 0x2c8, 0x28, 0x29, 0x27e, 0x2b, 0x2cc, 0x2d, 0x2e, 0x2f,
    0x252, 0x31, 0x32, 0x25c, 0x34, 0x35, 0x36, 0x37, 0x275, 0x39, 0x2d0, 0x2b2, 0x3c, 0x3d, 0x3e, 0x294,
    0x259, 0x251, 0x3b2, 0xe7, 0xf0, 0x25b, 0x46, 0x262, 0x127, 0x26a, 0x25f, 0x4b, 0x26b, 0x271, 0x14b,
    0x254, 0x3a6, 0x263, 0x280, 0x283, 0x3b8, 0x28a, 0x28c, 0x153, 0x3c7, 0xf8, 0x292, 0x32a, 0x5c, 0x5d,
    0x5e, 0x5f, 0x60, 0x61, 0x62, 0x63, 0x64, 0x65, 0x66, 0x261, 0x68, 0x69, 0x6a, 0x6b, 0x6c, 0x6d,
    0x6e, 0x6f, 0x70, 0x71, 0x72, 0x73, 0x74, 0x75, 0x76, 0x77, 0x78, 0x79, 0x7a, 0x7b, 0x7c, 0x7d,
    0x303, 0x7f)
KIRSHENBAUM: dict[str, str] = {chr(0x20 + i): chr(c) for i, c in enumerate(_IPA1)}
_ESPEAK_VOWEL_START = set("aeiouyAEIOUVY@03&8W")


class UnreadableSymbol(ValueError):
    """A symbol with a character that no feature table reads (``reason`` says which)."""


@dataclass(frozen=True)
class Mapping:
    """How one symbol became internal phones: ``ipa`` as read, ``phones``, ``distance`` (the largest
    segment distance, 0 for a reference segment) and ``reason`` (what differs, for the warning)."""

    phones: tuple[str, ...]
    ipa: str
    distance: float
    reason: str

    @property
    def exact(self) -> bool:
        return self.distance == 0.0


@lru_cache(maxsize=1)
def _table() -> Any:
    import panphon.featuretable  # lazily: loading its tables takes a second

    return panphon.featuretable.FeatureTable()


def _vector(seg: str) -> np.ndarray | None:
    fts = _table().fts(seg)
    if fts is None or not len(fts):
        return None
    nfd = unicodedata.normalize("NFD", seg)
    labiodental = nfd[:1] in _LABIODENTAL or (fts["lab"] > 0 and "\u032a" in nfd)
    return np.array([fts[f] for f in _PANPHON] + [1.0 if labiodental else -1.0], dtype=np.float64)


@lru_cache(maxsize=1)
def _references() -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    names = tuple(REFERENCE)
    vecs = []
    for p in names:
        v = _vector(REFERENCE[p])
        if v is None:  # a broken PanPhon install, not the caller's fault
            raise RuntimeError(f"PanPhon has no features for the reference of {p!r}: {REFERENCE[p]!r}")
        if p in ROUNDED:
            v[FEATURES.index("round")] = 1.0
        vecs.append(v)
    return names, np.stack(vecs), np.array([WEIGHTS[f] for f in FEATURES])


def clean_ipa(symbol: str) -> str:
    """``symbol`` (NFD) without stress, tone, length and syllable marks, PanPhon's spellings used."""
    s = unicodedata.normalize("NFD", symbol.strip())
    s = "".join(c for c in s if c not in _DROP)
    s = "".join(_RESPELL.get(c, c) for c in unicodedata.normalize("NFC", s))
    return unicodedata.normalize("NFD", s).replace("\u035c", _TIE)


def segments(ipa: str) -> list[tuple[str, np.ndarray]]:
    """IPA text -> its segments with feature vectors (24,). Diacritics PanPhon does not know are
    dropped (they never change the lip target more than the base letter); a base letter it does not
    know raises :class:`UnreadableSymbol`. A stop + fricative within one symbol is read as the
    affricate (espeak-ng writes ``ts`` for one phoneme)."""
    t = _table()
    s = unicodedata.normalize("NFD", ipa)
    out: list[tuple[str, np.ndarray]] = []
    i = 0
    while i < len(s):
        prefix = t.longest_one_seg_prefix(unicodedata.normalize("NFC", s[i:])) or ""
        if prefix and i + len(unicodedata.normalize("NFD", prefix)) < len(s):
            # prefer the tied affricate when the next letter is a fricative of the same symbol
            nxt = s[i + len(unicodedata.normalize("NFD", prefix)):]
            tied = t.longest_one_seg_prefix(unicodedata.normalize("NFC", prefix + _TIE + nxt)) or ""
            if len(tied) > len(prefix) + 1:
                v = _vector(tied)
                if v is not None and v[FEATURES.index("delrel")] > 0:
                    out.append((tied, v))
                    i += len(unicodedata.normalize("NFD", tied)) - 1
                    continue
        if prefix:
            v = _vector(prefix)
            if v is not None:
                out.append((prefix, v))
                i += len(unicodedata.normalize("NFD", prefix))
                continue
        c = s[i]
        if unicodedata.category(c) in ("Mn", "Lm", "Sk") or c == _TIE:
            i += 1  # an unknown diacritic or modifier letter on its own: no segment
            continue
        raise UnreadableSymbol(f"no articulatory features for {c!r} (U+{ord(c):04X}) in {ipa!r}")
    return out


@lru_cache(maxsize=1)
def _exact() -> dict[str, str]:
    """Reference segment (NFC) -> its phone: a reference letter is that phone, at distance 0."""
    return {unicodedata.normalize("NFC", clean_ipa(ipa)): p for p, ipa in REFERENCE.items()}


def warm_up() -> None:
    """Load PanPhon's tables and the espeak-ng readings now (a server calls it before it listens)."""
    _references()
    _exact()
    _espeak_readings()
    _xsampa_table()


def nearest(vec: np.ndarray) -> tuple[str, float, list[str]]:
    """The internal phone whose reference is nearest to a feature vector (24,): (phone, distance,
    the features that differ from it)."""
    names, refs, w = _references()
    d = (np.abs(refs - vec[None, :]) / 2.0) @ w
    k = int(np.argmin(d))
    differ = [FEATURES[j] for j in np.nonzero((refs[k] != vec) & (w > 0))[0]]
    return names[k], float(d[k]), differ


@lru_cache(maxsize=4096)
def map_ipa(symbol: str) -> Mapping:
    """The internal phones of one IPA symbol by feature distance (:class:`UnreadableSymbol` if a base
    letter has no features; an empty tuple when nothing segmental is left, e.g. a lone stress mark)."""
    ipa = clean_ipa(symbol)
    segs = segments(ipa)
    if not segs:
        return Mapping((), ipa, 0.0, "no segment")
    exact = _exact()
    picks = [(seg, exact[seg], 0.0, []) if seg in exact else (seg, *nearest(v)) for seg, v in segs]
    syl = FEATURES.index("syl")
    vowels = [k for k, (_, v) in enumerate(segs) if v[syl] > 0]
    phones: list[str] = []
    if len(vowels) == 2 and len(segs) == 2:
        pair = (picks[0][1], picks[1][1])
        if pair in _DIPHTHONGS:
            phones = [_DIPHTHONGS[pair]]
    if not phones:
        for _, p, _, _ in picks:
            if not phones or phones[-1] != p:
                phones.append(p)
    dist = max(p[2] for p in picks)
    why = "; ".join(
        f"{seg} -> {p} (distance {d:g}" + (f", differs in {' '.join(diff)})" if diff else ")")
        for seg, p, d, diff in picks)
    return Mapping(tuple(phones), unicodedata.normalize("NFC", ipa), dist, why)


# --- X-SAMPA and espeak-ng mnemonics -> IPA ---------------------------------------------------------

@lru_cache(maxsize=1)
def _xsampa_table() -> tuple[re.Pattern[str], dict[str, str]]:
    import csv

    text = resources.files("panphon").joinpath("data/ipa-xsampa.csv").read_text(encoding="utf-8")
    table: dict[str, str] = {}
    for row in list(csv.reader(text.splitlines()))[1:]:  # IPA,X-SAMPA,Name
        if len(row) >= 2 and row[0] and row[1]:
            table.setdefault(row[1], row[0])
    table.update({"r\\": "ɹ", "4": "ɾ", "?": "ʔ", "=": "\u0329", "~": "\u0303", "_h": "ʰ", "'": "ʲ"})
    keys = sorted(table, key=len, reverse=True)
    return re.compile("|".join(map(re.escape, keys))), table


def xsampa_to_ipa(symbol: str) -> str:
    """X-SAMPA -> IPA (PanPhon's table, longest match first); stress ``" %`` and ``.`` dropped.
    :class:`UnreadableSymbol` names a character that no X-SAMPA symbol starts with."""
    rx, table = _xsampa_table()
    s = symbol.strip().lstrip("\"%")
    out: list[str] = []
    i = 0
    while i < len(s):
        if s[i] in '"%.':
            i += 1
            continue
        m = rx.match(s, i)
        if m is None or not m.group(0):
            raise UnreadableSymbol(f"{s[i]!r} starts no X-SAMPA symbol (in {symbol!r})")
        out.append(table[m.group(0)])
        i = m.end()
    return "".join(out)


def kirshenbaum_ipa(mnemonic: str) -> str:
    """espeak-ng's default IPA for a mnemonic (its ``WritePhMnemonic`` rules): the part after ``/`` is
    a variant, digits after the first character are variants, ``#`` after a vowel is a variant (after
    a consonant: aspiration), other characters go through :data:`KIRSHENBAUM`."""
    out: list[str] = []
    vowel = mnemonic[:1] in _ESPEAK_VOWEL_START
    for k, c in enumerate(mnemonic.replace("_h", "#")):
        if c == "/":
            break
        if c == "#" and vowel:
            break
        if (k and c.isdigit()) or c in _ESPEAK_VARIANT_MARKS:
            continue
        out.append(KIRSHENBAUM.get(c, c))
    return "".join(out)


#: Characters of espeak-ng mnemonics that mark a variant of a phoneme, not a sound (``O+``, ``'!``,
#: ``u"``, ``<h>``): no feature of the segment.
_ESPEAK_VARIANT_MARKS = set('+!"<>')


def _espeak_written(reading: str) -> str:
    """An IPA reading espeak-ng wrote with Kirshenbaum characters left in it (``dZ``, ``t[``, ``ɑ:``
    in some voices' tables) as IPA."""
    return "".join(KIRSHENBAUM.get(c, c) if c.isascii() else c for c in reading
                   if c not in _ESPEAK_VARIANT_MARKS)


@lru_cache(maxsize=1)
def _espeak_readings() -> dict[tuple[str, str], str]:
    text = resources.files("lipsync").joinpath("data/espeak_ipa.tsv").read_text(encoding="utf-8")
    out: dict[tuple[str, str], str] = {}
    for line in text.splitlines()[1:]:
        if line.startswith("#") or line.startswith("language\t") or not line.strip():
            continue
        lang, mnem, ipa = line.split("\t")
        out[(lang, mnem)] = ipa
    return out


@lru_cache(maxsize=1)
def espeak_languages() -> frozenset[str]:
    """The languages (lower-case voice language codes) with readings in ``espeak_ipa.tsv``."""
    return frozenset(lang for lang, _ in _espeak_readings())


#: BCP-47 primary subtags that espeak-ng's voices spell otherwise.
_ALIASES = {"zh": "cmn", "no": "nb", "fil": "tl", "iw": "he", "in": "id"}


def _language_chain(language: str | None) -> list[str]:
    """``pt-BR`` -> ``["pt-br", "pt", <the default pt voice's language>]``: the tag, its prefixes, then
    the voice espeak-ng names after the primary subtag (``fr`` -> ``fr-fr``)."""
    if not language:
        language = "en-us"
    parts = language.lower().split("-")
    parts[0] = _ALIASES.get(parts[0], parts[0])
    chain = ["-".join(parts[:k]) for k in range(len(parts), 0, -1)]
    same = sorted((lang for lang in espeak_languages() if lang.split("-")[0] == parts[0]),
                  key=lambda lang: (lang != f"{parts[0]}-{parts[0]}", len(lang), lang))
    return chain + [lang for lang in same if lang not in chain][:1]


def espeak_to_ipa(mnemonic: str, language: str | None) -> str:
    """The IPA espeak-ng writes for one of its mnemonics in ``language`` (BCP-47; ``None``: English).
    Stress marks ``' , % =`` before the mnemonic are dropped."""
    m = mnemonic.strip().lstrip("',%=")
    readings = _espeak_readings()
    for lang in _language_chain(language):
        hit = readings.get((lang, m))
        if hit is not None:
            return _espeak_written(hit)
    return kirshenbaum_ipa(m)


_BCP47 = re.compile(r"^[A-Za-z]{2,3}(-[A-Za-z]{4})?(-([A-Za-z]{2}|[0-9]{3}))?"
                    r"(-[A-Za-z0-9]{5,8}|-[0-9][A-Za-z0-9]{3})*"
                    r"(-[A-WY-Za-wy-z0-9](-[A-Za-z0-9]{2,8})+)*(-[xX](-[A-Za-z0-9]{1,8})+)?$")


def valid_language(tag: str) -> bool:
    """Whether ``tag`` is a well-formed BCP-47 language tag (RFC 5646 syntax, no registry check)."""
    return bool(_BCP47.match(tag))


def is_english(language: str | None) -> bool:
    """English readings apply: no language given, or a tag whose primary subtag is ``en``."""
    return language is None or language == "" or language.lower().split("-")[0] == "en"
