"""Phones by articulatory features (lipsync.phonology, lipsync.phones.map_segments): IPA of any
language, X-SAMPA and espeak-ng mnemonics through IPA, non-segmental marks, TIMIT, auto detection."""

from __future__ import annotations

import pytest
from lipsync import phones, phonology
from lipsync.errors import InvalidInput, UnknownPhone
from lipsync.segments import Segment


def _segs(symbols: list[str], step: float = 0.1) -> list[Segment]:
    return [Segment(s, i * step, (i + 1) * step) for i, s in enumerate(symbols)]


def test_rounded_references_agree_with_the_table() -> None:
    table = {p for p in phones.inventory() if p != "pau" and phones.info(p).rounded}
    assert table == set(phonology.ROUNDED)
    assert set(phonology.REFERENCE) == set(phones.inventory()) - {"pau", "aw", "ay", "oy"}
    assert set(phonology.WEIGHTS) == set(phonology.FEATURES)


def test_french_front_rounded_and_nasal_vowels() -> None:
    # the espeak-ng French IPA, then its X-SAMPA
    m = phones.map_segments(_segs("b ɔ̃ ʒ u ʁ y ø œ̃".split()), "ipa", language="fr")
    assert [s.phone for s in m.segments] == ["b", "ao", "zh", "uw", "hh", "uw", "ow", "ao"]
    approx = {a.symbol: a for a in m.approximations}
    assert set(approx) == {"ɔ̃", "ʁ", "y", "ø", "œ̃"}  # b ʒ u are reference letters
    assert approx["y"].phones == ("uw",) and approx["y"].distance == 1.0
    assert "back" in approx["y"].reason and "round" not in approx["y"].reason
    assert phones.normalize(["O~", "y", "2", "9~", "E~", "A~"], "xsampa", language="fr") == \
        ["ao", "uw", "ow", "ao", "eh", "aa"]
    # nasal vowels read like their oral vowels
    for nasal, oral in (("ɔ̃", "ɔ"), ("ɛ̃", "ɛ"), ("ɑ̃", "ɑ"), ("œ̃", "œ"), ("ĩ", "i"), ("ũ", "u")):
        assert phonology.map_ipa(nasal).phones == phonology.map_ipa(oral).phones, nasal


@pytest.mark.parametrize(("ipa", "phone"), [
    ("tʰ", "t"), ("pʲ", "p"), ("kʷ", "k"), ("aː", "aa"), ("ˈa", "aa"), ("a˥˩", "aa"), ("t͡s", "s"),
    ("ʋ", "v"), ("ɸ", "p"), ("β", "b"), ("ð̞", "dh"), ("θ", "th"), ("ɥ", "w"), ("ʏ", "uh"), ("ɯ", "ih"),
    ("ʔ", "hh"), ("ɐ", "ah"), ("ɪ̯", "y"), ("ɛɪ", "ey"), ("ai", "ay"), ("au", "aw"),
])
def test_diacritics_and_places(ipa: str, phone: str) -> None:
    assert phonology.map_ipa(ipa).phones == (phone,)


def test_language_changes_the_reading() -> None:
    # espeak-ng's mnemonic r is [ɹ] in English, [ʁ] in French; IPA ʔ is English /t/, German onset ʔ
    assert phones.normalize(["r"], "espeak") == ["r"]
    assert phones.normalize(["r"], "espeak", language="fr-FR") == ["hh"]
    assert phones.normalize(["ʔ"], "ipa") == ["t"]
    assert phones.normalize(["ʔ"], "ipa", language="de") == ["hh"]
    assert phonology.espeak_to_ipa("W~", "fr") == "œ̃"
    with pytest.raises(InvalidInput) as e:
        phones.normalize(["a"], "ipa", language="not a tag")
    assert e.value.errors[0].field == "language"


def test_non_segmental_marks_join_their_neighbour() -> None:
    # espeak-ng events of Russian "привет": palatalisation ';' after r and v, pauses _: _! ||
    syms = ["_", "p", "r", ";", "i", "v", ";", "e", "t", "_:", "_!", "||", "'", "a"]
    out = phones.normalize_segments(_segs(syms), "espeak", language="ru")
    assert [s.phone for s in out] == ["pau", "p", "l", "iy", "v", "ey", "t", "pau", "pau", "pau", "aa"]
    assert out[2] == Segment("l", 0.2, pytest.approx(0.4))  # r took the time of its ';'
    assert out[-1].start == pytest.approx(1.2) and out[-1].end == pytest.approx(1.4)  # stress: to a
    # IPA events: a modifier letter alone, stress, tone digits
    out = phones.normalize_segments(_segs(["n", "ʲ", "ˈ", "a", "55"]), "ipa", language="ru")
    assert [s.phone for s in out] == ["n", "aa"] and out[0].end == pytest.approx(0.2)  # ʲ to n, ˈ to a
    # Festival and MBROLA pauses
    assert phones.normalize(["pau", "h#", "brth", "ssil"], "festival") == ["pau"] * 4
    assert phones.normalize(["_", "#"], "xsampa") == ["pau", "pau"]


def test_timit_with_the_default_sets() -> None:
    syms = "h# ax ix axr ux dx el em en nx hv q bcl b dcl gcl g pcl tcl t kcl epi k h#".split()
    for phone_set in ("internal", "arpabet"):
        out = phones.normalize_segments(_segs(syms), phone_set)
        got = [s.phone for s in out]
        assert got == ["pau", "ah", "ih", "er", "uw", "d", "ah", "l", "ah", "m", "ah", "n", "n", "hh",
                       "t", "b", "d", "g", "p", "t", "k", "pau"], phone_set
        b = got.index("b")
        assert out[b].start == pytest.approx(1.2) and out[b].end == pytest.approx(1.4)  # bcl + b
        assert out[-2].start == pytest.approx(2.0) and out[-2].end == pytest.approx(2.3)  # kcl epi k


def test_auto_detects_the_set_where_unambiguous() -> None:
    assert phones.detect_phone_set(["HH", "AH0", "L", "OW1"]) == "arpabet"
    assert phones.detect_phone_set(["h", "@", "l", "oU", "t#"]) == "espeak"
    assert phones.detect_phone_set(["b", "ɔ̃", "ʒ", "u", "ʁ"]) == "ipa"
    assert phones.detect_phone_set(["h", "{", "l", "@U"]) == "xsampa"
    m = phones.map_segments(_segs(["b", "ɔ̃", "ʒ", "u"]), "auto", language="fr")
    assert m.phone_set == "ipa" and [s.phone for s in m.segments] == ["b", "ao", "zh", "uw"]
    with pytest.raises(UnknownPhone) as e:  # ARPAbet D is /d/, espeak-ng's and X-SAMPA's D is /ð/
        phones.detect_phone_set(["D", "aa"])
    assert e.value.errors[0].field == "phone_set" and "espeak" in e.value.errors[0].reason


def test_unreadable_symbols_are_named() -> None:
    with pytest.raises(UnknownPhone) as e:
        phones.normalize(["a", "☺", "b", "Ж"], "ipa")
    assert [x.field for x in e.value.errors] == ["phones/1", "phones/3"]
    assert "U+263A" in e.value.errors[0].reason
    with pytest.raises(UnknownPhone) as e:
        phones.normalize(["a", "§", "ɔ"], "xsampa", language="fr")
    assert [x.field for x in e.value.errors] == ["phones/1", "phones/2"]  # X-SAMPA is ASCII


def test_espeak_table_reads_what_espeak_wrote() -> None:
    # rows of data/espeak_ipa.tsv are espeak-ng's own readings; the Kirshenbaum table covers the rest
    assert phonology.espeak_to_ipa("r", "fr") == "ʁ"
    assert phonology.espeak_to_ipa("r", "x-none") == "r"  # no row: the Kirshenbaum reading
    assert phonology.kirshenbaum_ipa("O~") == "ɔ̃" and phonology.kirshenbaum_ipa("a#") == "a"
    assert phonology.kirshenbaum_ipa("t#") == "tʰ" and phonology.kirshenbaum_ipa("l/2") == "l"
    assert len(phonology.espeak_languages()) >= 100


def test_every_mnemonic_of_every_espeak_voice_reads() -> None:
    """All but a handful of the (voice, mnemonic) pairs of the installed espeak-ng's phoneme tables
    have a reading (the rest are named as unreadable, never a crash)."""
    from pathlib import Path

    pytest.importorskip("lipsync.gen_espeak_ipa")
    from lipsync import gen_espeak_ipa as gen

    data = next((p for p in (Path("/usr/lib/x86_64-linux-gnu/espeak-ng-data"),
                             Path("/usr/share/espeak-ng-data")) if (p / "phontab").is_file()), None)
    if data is None:
        pytest.skip("espeak-ng data not installed")
    tables = gen._tables(data)
    total, unreadable = 0, set()
    for lang, table, _voice in gen._voices(data):
        table = table if table in tables else lang.split("-")[0]
        for m in gen._chain(tables, table) if table in tables else []:
            if not m.isprintable():
                continue
            total += 1
            try:
                phones.read_symbol(m, "espeak", lang)
            except phonology.UnreadableSymbol:
                unreadable.add((lang, m))
    assert total > 10000 and len(unreadable) < 0.001 * total, sorted(unreadable)
