from __future__ import annotations

import json
from pathlib import Path

import pytest
from lipsync import phones
from lipsync.errors import LabelParseError
from lipsync.labels import FORMATS, parse_labels, read_htk_file, write_htk
from lipsync.segments import Segment

# Captured on this machine: festival 2.5.0, voice kal_diphone,
# (set! u (Utterance Text "Hello world.")) (utt.synth u) (utt.save.segs u "segs.txt")
FESTIVAL_HELLO = """#
0.2200 100 pau
0.2871 100 hh
0.3294 100 ax
0.4111 100 l
0.5615 100 ow
0.6370 100 w
0.7374 100 er
0.8249 100 l
0.9007 100 d
1.3495 100 pau
"""

# espeak-ng 1.51 phoneme events for "Hello world." (audio_position in ms -> seconds), with the trailing
# zero-length pause event it emits at the clause end.
ESPEAK_HELLO = [
    {"phone": "_", "start": 0.0, "end": 0.011},
    {"phone": "h", "start": 0.011, "end": 0.062},
    {"phone": "@", "start": 0.062, "end": 0.112},
    {"phone": "l", "start": 0.112, "end": 0.184},
    {"phone": "oU", "start": 0.184, "end": 0.306},
    {"phone": "w", "start": 0.306, "end": 0.436},
    {"phone": "3:", "start": 0.436, "end": 0.687},
    {"phone": "l", "start": 0.687, "end": 0.711},
    {"phone": "d", "start": 0.711, "end": 0.758},
    {"phone": "_:", "start": 0.758, "end": 0.758},
]

TEXTGRID_LONG = """File type = "ooTextFile"
Object class = "TextGrid"

xmin = 0
xmax = 0.5
tiers? <exists>
size = 2
item []:
    item [1]:
        class = "IntervalTier"
        name = "words"
        xmin = 0
        xmax = 0.5
        intervals: size = 3
        intervals [1]:
            xmin = 0
            xmax = 0.05
            text = ""
        intervals [2]:
            xmin = 0.05
            xmax = 0.4
            text = "hello"
        intervals [3]:
            xmin = 0.4
            xmax = 0.5
            text = ""
    item [2]:
        class = "IntervalTier"
        name = "phones"
        xmin = 0
        xmax = 0.5
        intervals: size = 6
        intervals [1]:
            xmin = 0
            xmax = 0.05
            text = ""
        intervals [2]:
            xmin = 0.05
            xmax = 0.12
            text = "HH"
        intervals [3]:
            xmin = 0.12
            xmax = 0.2
            text = "AH0"
        intervals [4]:
            xmin = 0.2
            xmax = 0.28
            text = "L"
        intervals [5]:
            xmin = 0.28
            xmax = 0.4
            text = "OW1"
        intervals [6]:
            xmin = 0.4
            xmax = 0.5
            text = "sil"
"""

TEXTGRID_SHORT = """File type = "ooTextFile"
Object class = "TextGrid"

0
0.5
<exists>
1
"IntervalTier"
"phones"
0
0.5
3
0
0.05
""
0.05
0.3
"HH"
0.3
0.5
"AH0"
"""


def _errors(text: str, fmt: str) -> list[tuple[int | None, str]]:
    with pytest.raises(LabelParseError) as e:
        parse_labels(text, fmt)
    assert e.value.status == 400
    assert all(x.field.startswith("labels") for x in e.value.errors)
    return [(x.line, x.reason) for x in e.value.errors]


def test_htk_mono_with_scores() -> None:
    text = "0 2200000 sil\n2200000 2871000 hh -12.5\n2871000 3294000 ah0 -3.1 hello\n"
    segs = parse_labels(text, "htk")
    assert segs == [Segment("sil", 0.0, 0.22), Segment("hh", 0.22, 0.2871), Segment("ah0", 0.2871, 0.3294)]


def test_htk_errors_name_every_line() -> None:
    text = "0 1000 a\nb\n2000 xx c\n\n3000 2500 d\n2000 4000 e\n"
    errs = _errors(text, "htk")
    lines = [ln for ln, _ in errs]
    assert lines == [2, 3, 5, 6]
    assert "overlaps" in errs[-1][1] and "not after" in errs[2][1]


def test_htk_phone_only_lines_are_rejected() -> None:
    assert [ln for ln, _ in _errors("pau\nb\n", "htk")] == [1, 2]


def test_hts_full_context_takes_the_centre_phone() -> None:
    text = (
        "0 2000000 x^x-pau+dh=ax@x_x/A:0_0_0/B:x-x-x@x-x&x-x#x-x$x-x!x-x;x-x|x\n"
        "2000000 2600000 x^pau-dh+ax=k@1_2/A:0_0_0/B:0-0-2@1-1&1-5#1-3$1-2!0-1;0-1|0\n"
        "2600000 3100000 pau^dh-ax+k=ae@2_1/A:0_0_0/B:0-0-2@1-1&1-5#1-3$1-2!0-1;0-1|0\n"
    )
    assert [s.phone for s in parse_labels(text, "hts")] == ["pau", "dh", "ax"]
    assert parse_labels(text, "hts")[1] == Segment("dh", 0.2, 0.26)
    errs = _errors("0 10 x^x-pau+dh=ax\n10 20 nocentre\n", "hts")
    assert errs[0][0] == 2 and "centre" in errs[0][1]


def test_mbrola_pho() -> None:
    text = "; a comment\n_ 50\nh 60 0 120 100 118 ; inline comment\n@ 40\n\nl 80 50 110\n"
    segs = parse_labels(text, "mbrola")
    assert [s.phone for s in segs] == ["_", "h", "@", "l"]
    assert segs[1].start == pytest.approx(0.05) and segs[1].end == pytest.approx(0.11)
    assert segs[-1].end == pytest.approx(0.23)


def test_mbrola_errors() -> None:
    errs = _errors("_ 50\nh\na -3\nb 40 10\nc 40 x 100\n", "mbrola")
    assert [ln for ln, _ in errs] == [2, 3, 4, 5]


def test_festival_real_output() -> None:
    segs = parse_labels(FESTIVAL_HELLO, "festival")
    assert [s.phone for s in segs] == "pau hh ax l ow w er l d pau".split()
    assert segs[0] == Segment("pau", 0.0, 0.22) and segs[1].start == 0.22
    assert segs[-1].end == pytest.approx(1.3495)
    internal = phones.normalize_segments(segs, "festival")
    assert [s.phone for s in internal] == "pau hh ah l ow w er l d pau".split()


def test_festival_errors() -> None:
    errs = _errors("#\n0.2 100 pau\n0.1 100 hh\nbad line\nx 100 l\n", "festival")
    assert [ln for ln, _ in errs] == [3, 4, 5]


def test_espeak_json_drops_zero_length_events() -> None:
    segs = parse_labels(json.dumps(ESPEAK_HELLO), "espeak")
    assert len(segs) == len(ESPEAK_HELLO) - 1 and segs[-1].phone == "d"
    assert [s.phone for s in phones.normalize_segments(segs, "espeak")] == "pau hh ah l ow w er l d".split()


def test_espeak_ipa_names() -> None:
    ipa = [
        {"phone": "h", "start": 0, "end": 0.05},
        {"phone": "ə", "start": 0.05, "end": 0.1},
        {"phone": "oʊ", "start": 0.1, "end": 0.2},
        {"phone": "_", "start": 0.2, "end": 0.2},
    ]
    segs = parse_labels(json.dumps(ipa, ensure_ascii=False), "espeak")
    assert [s.phone for s in phones.normalize_segments(segs, "ipa")] == ["hh", "ah", "ow"]


def test_espeak_errors() -> None:
    with pytest.raises(LabelParseError) as e:
        parse_labels('[{"phone": "a", "start": 0}', "espeak")
    assert e.value.errors[0].line == 1
    bad = [
        {"phone": "a", "start": 0, "end": 0.1},
        {"phone": 3, "start": 0.1, "end": 0.2},
        {"phone": "b", "start": "x", "end": 0.3},
        {"phone": "c", "start": 0.05, "end": 0.3},
    ]
    with pytest.raises(LabelParseError) as e:
        parse_labels(json.dumps(bad), "espeak")
    assert [x.field for x in e.value.errors] == ["labels/1", "labels/2", "labels/3"]
    with pytest.raises(LabelParseError):
        parse_labels('{"phone": "a"}', "espeak")


def test_textgrid_long_format_phones_tier() -> None:
    segs = parse_labels(TEXTGRID_LONG, "textgrid")
    assert [s.phone for s in segs] == ["", "HH", "AH0", "L", "OW1", "sil"]
    assert segs[1] == Segment("HH", 0.05, 0.12)
    assert [s.phone for s in phones.normalize_segments(segs, "arpabet")] == [
        "pau",
        "hh",
        "ah",
        "l",
        "ow",
        "pau",
    ]


def test_textgrid_short_format() -> None:
    segs = parse_labels(TEXTGRID_SHORT, "textgrid")
    assert [s.phone for s in segs] == ["", "HH", "AH0"]
    assert segs[2].end == pytest.approx(0.5)


def test_textgrid_errors() -> None:
    with pytest.raises(LabelParseError):
        parse_labels("this is not a TextGrid", "textgrid")
    no_phones = TEXTGRID_LONG.replace('name = "phones"', 'name = "syllables"')
    with pytest.raises(LabelParseError) as e:
        parse_labels(no_phones, "textgrid")
    assert "phones" in e.value.errors[0].reason


def test_unknown_format() -> None:
    with pytest.raises(LabelParseError) as e:
        parse_labels("", "praat")
    assert e.value.errors[0].field == "format"


def test_every_format_is_parsed() -> None:
    assert set(FORMATS) == {"htk", "hts", "mbrola", "textgrid", "festival", "espeak", "ctm", "gentle",
                            "polly", "azure", "marytts"}


def test_htk_writer_round_trip(tmp_path: Path) -> None:
    segs = parse_labels(FESTIVAL_HELLO, "festival")
    text = write_htk(segs)
    assert text.splitlines()[1] == "2200000 2871000 hh"
    path = tmp_path / "x.lab"
    path.write_text(text)
    back = read_htk_file(path)
    assert [s.phone for s in back] == [s.phone for s in segs]
    assert all(
        abs(a.start - b.start) < 1e-9 and abs(a.end - b.end) < 1e-9 for a, b in zip(segs, back, strict=True)
    )


def test_read_htk_file_errors_name_the_file(tmp_path: Path) -> None:
    path = tmp_path / "bad.lab"
    path.write_text("0 100 a\n50 200 b\n")
    with pytest.raises(LabelParseError) as e:
        read_htk_file(path)
    assert e.value.errors[0].field == "bad.lab" and e.value.errors[0].line == 2


def test_festival_zero_length_segments_are_dropped_but_backward_times_rejected() -> None:
    segs = parse_labels("#\n0.2200 100 pau\n0.2871 100 hh\n0.2871 100 ax\n0.4111 100 l\n", "festival")
    assert [s.phone for s in segs] == ["pau", "hh", "l"]
    assert segs[2].start == pytest.approx(0.2871)
    # a leading one too (it used to be refused as "0 s is not after the previous end 0 s")
    assert [(s.phone, s.start) for s in parse_labels("#\n0.0000 100 pau\n0.2 100 hh\n", "festival")] == [
        ("hh", 0.0)]
    with pytest.raises(LabelParseError) as exc:
        parse_labels("#\n0.2200 100 pau\n0.1000 100 hh\n", "festival")
    assert exc.value.errors[0].line == 3


@pytest.mark.parametrize(
    ("text", "line"),
    [
        ("garbage", 1),
        ('File type = "ooTextFile"\nObject class = "TextGrid"\n\nxmin = 0\n', None),  # cut short
    ],
)
def test_textgrid_faults_say_what_is_wrong(text: str, line: int | None) -> None:
    with pytest.raises(LabelParseError) as exc:
        parse_labels(text, "textgrid")
    err = exc.value.errors[0]
    assert err.line == line and "IndexError" not in err.reason and err.reason
