from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from lipsync import phones
from lipsync.errors import UnknownPhone
from lipsync.segments import Segment, from_durations

INTERNAL = (
    "aa ae ah ao aw ay b ch d dh eh er ey f g hh ih iy jh k l m n ng ow oy p r s sh t th uh uw v w y z zh pau"
).split()

# VocalTractLab's German-SAMPA inventory (shared/notes/vocaltractlab.md) plus the r-diphthongs that
# vocaltractlab-cython 0.0.17 turned into a 6_low vowel gesture here; any other symbol is a pause there.
VTL = set(
    "a: e: i: o: u: E: 2: y: a e i o u E 2 y I O U 9 Y @ 6 aI aU OY "
    "a:6 e:6 o:6 E:6 2:6 a6 e6 o6 E6 26 O6 96 "
    "? p b t d k g f v T D s z S Z C j x r R h pf ts tS dZ m n N l".split()
)
OCULUS = set("sil PP FF TH DD kk CH SS nn RR aa E ih oh ou".split())

# Symbols seen in real output on this machine (festival 2.5 kal_diphone `utt.save.segs`; espeak-ng 1.51
# `-x` and `--ipa` for en-us) for "Hello world, the bottle of butter is thirty-one ..." and a word list.
FESTIVAL_SEEN = "pau hh ax l ow w er d dh b aa t v ah ih z th iy n jh s m eh zh ch".split()
ESPEAK_SEEN = (
    "h @ l oU w 3: d D @2 b 0 t# @L V v 3 r- I z T i n dZ s t m E Z tS k aU f g eI O: N j OI aI u: U A: a "
    "? n- A@ O@ o@ U@ i@3 e@ i@ aI3 p S r"
).split()
IPA_SEEN = (
    "h ə l ˈoʊ w ˈɜː d ð b ˈɑː ɾ əl ʌ ɚ ɹ ɪ z θ i ˌʌ n dʒ s t m ˈɛ ʒ tʃ k ˈaʊ f ɑː ɡ ˈeɪ ˈɔː ŋ j ˈɔɪ ˈaɪ "
    "ˈuː ˈʊ ˈæ ʔ n̩ ˈɪɹ ˈɛɹ ˈɑːɹ ˈɔːɹ ˈoːɹ ˈʊɹ ˈaɪɚ ˈiə iə ʃ p"
).split()


def test_inventory_is_the_contract() -> None:
    assert sorted(phones.inventory()) == sorted(INTERNAL)
    assert phones.PHONE_SETS == ("internal", "arpabet", "festival", "xsampa", "espeak", "ipa")


@pytest.mark.parametrize("phone_set", phones.PHONE_SETS)
def test_every_symbol_of_every_set_maps_to_internal_phones(phone_set: str) -> None:
    table = phones.symbols(phone_set)
    assert table, phone_set
    for sym, expansion in table.items():
        got = phones.normalize([sym], phone_set)
        assert got == list(expansion)
        assert 1 <= len(got) <= 2
        assert all(p in INTERNAL for p in got), (sym, got)


@pytest.mark.parametrize("phone_set", phones.PHONE_SETS)
def test_round_trip_from_internal(phone_set: str) -> None:
    written = phones.to_set(INTERNAL, phone_set)
    assert phones.normalize(written, phone_set) == INTERNAL


@pytest.mark.parametrize(
    ("phone_set", "seen"),
    [("festival", FESTIVAL_SEEN), ("espeak", ESPEAK_SEEN), ("ipa", IPA_SEEN)],
)
def test_symbols_the_real_tools_emit_are_known(phone_set: str, seen: list[str]) -> None:
    stripped = [s.lstrip("',") for s in seen]
    assert len(phones.normalize(stripped, phone_set)) >= len(seen)


def test_arpabet_case_and_stress() -> None:
    cmu = ["HH", "AH0", "L", "OW1", "W", "ER1", "L", "D"]
    assert phones.normalize(cmu, "arpabet") == ["hh", "ah", "l", "ow", "w", "er", "l", "d"]
    assert phones.normalize(["aa2", "Ae1", "iY0"], "arpabet") == ["aa", "ae", "iy"]
    assert phones.normalize(["AX0", "AXR1"], "arpabet") == ["ah", "er"]
    with pytest.raises(UnknownPhone) as e:
        phones.normalize(["B1", "AA3", "AA"], "arpabet")
    assert [x.field for x in e.value.errors] == ["phones/0", "phones/1"]


def test_case_matters_where_the_set_says_so() -> None:
    # X-SAMPA and espeak mnemonics are case-sensitive: "T" is theta, "t" is t.
    assert phones.normalize(["T", "t", "D", "d"], "xsampa") == ["th", "t", "dh", "d"]
    assert phones.normalize(["S", "s", "Z", "z", "N", "n"], "espeak") == ["sh", "s", "zh", "z", "ng", "n"]


def test_stress_and_length_marks_are_stripped() -> None:
    assert phones.normalize(["'oU", ",aI", "'3:"], "espeak") == ["ow", "ay", "er"]
    assert phones.normalize(["ˈoʊ", "ˌaɪ", "iː", "t͡ʃ", "d͜ʒ"], "ipa") == ["ow", "ay", "iy", "ch", "jh"]
    assert phones.normalize(['"aI', "%u:", "i:", "O:"], "xsampa") == ["ay", "uw", "iy", "ao"]


@pytest.mark.parametrize("phone_set", phones.PHONE_SETS)
def test_pause_class(phone_set: str) -> None:
    assert phones.normalize(["pau", "sil", "sp", "_", "#", "h#", "", "SIL", "SP"], phone_set) == ["pau"] * 9


def test_festival_specific_pauses() -> None:
    assert phones.normalize(["brth", "h#"], "festival") == ["pau", "pau"]
    assert phones.normalize(["_:", "_!", "||"], "espeak") == ["pau", "pau", "pau"]


def test_every_unknown_symbol_is_listed_with_its_index() -> None:
    with pytest.raises(UnknownPhone) as e:
        phones.normalize(["aa", "qq", "b", "xx", "zz9"], "arpabet", field="segments")
    assert [x.field for x in e.value.errors] == ["segments/1", "segments/3", "segments/4"]
    assert "qq" in e.value.errors[0].reason
    assert e.value.status == 422


def test_unknown_phone_set() -> None:
    with pytest.raises(UnknownPhone):
        phones.normalize(["aa"], "sampa-de")


def test_symbols_outside_the_table_map_by_features() -> None:
    # French /y/ and /ø/ keep their rounding, nasal vowels their oral vowel; truly unknown ARPAbet
    # symbols still fail, and IPA letters without features are named
    got = phones.normalize(["ø", "y", "ɔ̃", "ʈ", "ɑ"], "ipa")
    assert got == ["ow", "uw", "ao", "t", "aa"]
    with pytest.raises(UnknownPhone) as e:
        phones.normalize(["aa", "qq"], "arpabet")
    assert [x.field for x in e.value.errors] == ["phones/1"]
    with pytest.raises(UnknownPhone) as e:
        phones.normalize(["a", "?!", "☺"], "ipa")
    assert [x.field for x in e.value.errors] == ["phones/1", "phones/2"]


def test_multi_phone_expansions() -> None:
    assert phones.normalize(["b", "ah1", "t", "en"], "arpabet") == ["b", "ah", "t", "ah", "n"]
    assert phones.normalize(["@L", "A@"], "espeak") == ["ah", "l", "aa", "r"]
    assert phones.normalize(["n̩", "ɑːɹ"], "ipa") == ["ah", "n", "aa", "r"]


def test_normalize_segments_splits_time() -> None:
    segs = [Segment("b", 0.0, 0.1), Segment("el", 0.1, 0.3), Segment("sil", 0.3, 0.5)]
    out = phones.normalize_segments(segs, "arpabet")
    assert [s.phone for s in out] == ["b", "ah", "l", "pau"]
    assert out[1].start == pytest.approx(0.1) and out[1].end == pytest.approx(0.2)
    assert out[2].start == pytest.approx(0.2) and out[2].end == 0.3
    assert out[-1] == Segment("pau", 0.3, 0.5)


def test_normalize_segments_lists_unknown_and_approximates() -> None:
    segs = [Segment("b", 0.0, 0.1), Segment("??x", 0.1, 0.2), Segment("qq", 0.2, 0.3)]
    with pytest.raises(UnknownPhone) as e:
        phones.normalize_segments(segs, "arpabet")
    assert [x.field for x in e.value.errors] == ["phones/1", "phones/2"]
    ipa = [Segment("b", 0.0, 0.1), Segment("y", 0.1, 0.2), Segment("u", 0.2, 0.3)]
    m = phones.map_segments(ipa, "ipa")
    assert [s.phone for s in m.segments] == ["b", "uw", "uw"]
    assert [(a.field, a.phones) for a in m.approximations] == [("phones/1", ("uw",))]
    with pytest.raises(UnknownPhone) as e:
        phones.normalize_segments(ipa, "ipa", approximate=False)
    assert [x.field for x in e.value.errors] == ["phones/1"]


@pytest.mark.parametrize("phone", INTERNAL)
def test_info_columns(phone: str) -> None:
    i = phones.info(phone)
    assert i.phone == phone
    assert i.kind in ("vowel", "consonant", "pause")
    assert i.oculus in OCULUS
    assert 0 <= i.azure <= 21
    if phone == "pau":
        assert i.kind == "pause" and i.oculus == "sil" and i.azure == 0 and i.vtl == ()
    else:
        # No phone may fall through to a VocalTractLab pause.
        assert i.vtl and all(v in VTL for v in i.vtl), (phone, i.vtl)
        assert i.oculus != "sil" and i.azure != 0


def test_info_features_spot_checks() -> None:
    assert phones.info("uw").rounded and phones.info("uw").is_vowel
    assert not phones.info("iy").rounded
    assert phones.info("p").place == "bilabial" and not phones.info("p").voiced
    assert phones.info("b").voiced and phones.info("b").manner == "stop"
    assert phones.info("w").vtl == ("u",)
    assert phones.info("ae").vtl == ("E",)
    assert {phones.info(p).oculus for p in ("p", "b", "m")} == {"PP"}
    with pytest.raises(UnknownPhone):
        phones.info("ax")


def _vtl_gestures(tmp_path: Path, symbol: str) -> int:
    vtl = pytest.importorskip("vocaltractlab_cython")
    seg, ges = tmp_path / "x.seg", tmp_path / "x.ges"
    seg.write_text(
        f"name = ; duration_s = 0.1;\nname = {symbol}; duration_s = 0.15;\nname = ; duration_s = 0.1;\n"
    )
    vtl.phoneme_file_to_gesture_file(str(seg), str(ges))
    return ges.read_text().count('neutral="0"')


def test_no_phone_becomes_a_vocaltractlab_pause(tmp_path: Path) -> None:
    """Runs VTL itself where the optional `record` extra is installed: a symbol VTL does not know
    yields the gestural score of a pause."""
    pause = _vtl_gestures(tmp_path, "")
    assert _vtl_gestures(tmp_path, "@6") == pause  # the control: a symbol VTL does not know
    for p in INTERNAL:
        for sym in phones.info(p).vtl:
            assert _vtl_gestures(tmp_path, sym) > pause, (p, sym)


RADIO_PHONES = Path("/usr/share/festival/radio_phones.scm")


@pytest.mark.skipif(not RADIO_PHONES.is_file(), reason="Festival is not installed")
def test_festival_column_covers_festivals_own_phoneset() -> None:
    import re

    text = RADIO_PHONES.read_text()
    # Phone definitions are the lines "(aa  +   l   3 ..." from the first phone on (feature
    # declarations before it look alike).
    body = text[text.index("(aa ") :]
    defined = set(re.findall(r"^\s*\(([a-z#]+)\s+[+-]\s", body, re.M))
    assert len(defined) >= 45
    assert len(phones.normalize(sorted(defined), "festival")) >= len(defined)


SENTENCES = (
    "Hello world, the bottle of butter is thirty-one. Just measure the church. The quick brown fox jumps "
    "over the lazy dog. Azure thought, ring, yellow, beige, boy, house, bite, bait, boat, boot, book, bird, "
    "father, cat, cot, caught, sing, vision, chin, judge, happy, button, little, rhythm, nurse, near, "
    "square, start, north, force, cure, letter, better, hour, fire, player, lawyer, idea, onion, oil, year, "
    "worse, "
    "shoe, huge, loch, what, when, bathroom, tomato, pneumonia, photography."
)


@pytest.mark.skipif(shutil.which("espeak-ng") is None, reason="espeak-ng is not installed")
@pytest.mark.parametrize(("flag", "phone_set"), [("-x", "espeak"), ("--ipa", "ipa")])
def test_what_espeak_ng_writes_is_known(flag: str, phone_set: str) -> None:
    out = subprocess.run(
        ["espeak-ng", "-v", "en-us", "-q", flag, "--sep= ", SENTENCES],
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    ).stdout
    symbols = out.split()
    assert len(symbols) > 200
    assert len(phones.normalize(symbols, phone_set)) >= len(symbols)


_ALL_ARPABET = sorted(phones.symbols("arpabet"))


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(st.sampled_from(_ALL_ARPABET), st.floats(min_value=0.001, max_value=1.0)),
        min_size=1,
        max_size=30,
    )
)
def test_normalize_segments_keeps_the_time_line(items: list[tuple[str, float]]) -> None:
    segs = from_durations(items)
    out = phones.normalize_segments(segs, "arpabet")
    assert out[0].start == segs[0].start and out[-1].end == segs[-1].end
    assert all(b.start == a.end for a, b in zip(out, out[1:], strict=False))
    assert all(s.end > s.start for s in out)
    assert [s.phone for s in out] == phones.normalize([p for p, _ in items], "arpabet")
