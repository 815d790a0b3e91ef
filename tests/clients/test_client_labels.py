"""The client's label helpers: format guessing from names and texts, reading files, local parsing with
the service's own parsers, and every input shape a phone may take."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from lipsync.errors import LabelParseError
from lipsync.segments import Segment
from lipsync_client import Labels, Phone, PhoneDuration, guess_format, read_labels
from lipsync_client.models import to_phone, utterance_body

HTK = "0 2200000 pau\n2200000 2570000 dh\n2570000 3300000 ah\n"
HTS = "0 2200000 x^x-pau+dh=ah@x_x/A:0_0_0\n2200000 2570000 x^pau-dh+ah=pau@1_1/A:0_0_0\n"
TEXTGRID = '''File type = "ooTextFile"
Object class = "TextGrid"

xmin = 0
xmax = 0.33
tiers? <exists>
size = 1
item []:
    item [1]:
        class = "IntervalTier"
        name = "phones"
        xmin = 0
        xmax = 0.33
        intervals: size = 2
        intervals [1]:
            xmin = 0
            xmax = 0.22
            text = ""
        intervals [2]:
            xmin = 0.22
            xmax = 0.33
            text = "DH"
'''


@pytest.mark.parametrize("name,text,fmt", [
    ("a.lab", HTK, "htk"),
    ("a.lab", HTS, "hts"),
    ("a.LAB", HTK, "htk"),
    ("a.pho", "_ 220\nD 37\n", "mbrola"),
    ("a.TextGrid", TEXTGRID, "textgrid"),
    ("a.txt", TEXTGRID, "textgrid"),
    ("a.segs", "separator ;\n#\n0.22 125 pau\n", "festival"),
    ("a.json", '[{"phone": "h", "start": 0, "end": 0.1}]', "espeak"),
    ("events", '[{"phone": "h", "start": 0, "end": 0.1}]', "espeak"),
])
def test_guess_format(name: str, text: str, fmt: str) -> None:
    assert guess_format(name, text) == fmt


def test_an_unknown_name_must_be_named() -> None:
    with pytest.raises(ValueError, match="cannot tell"):
        guess_format("labels.dat", "0 1 a\n")
    with pytest.raises(ValueError, match="unknown label format"):
        Labels("praat", "")


def test_read_and_parse_locally(tmp_path: Path) -> None:
    (tmp_path / "utt.lab").write_text(HTK)
    (tmp_path / "utt.TextGrid").write_text(TEXTGRID)
    htk = read_labels(tmp_path / "utt.lab")
    assert (htk.format, htk.text) == ("htk", HTK)
    assert htk.parse() == [Phone("pau", 0.0, 0.22), Phone("dh", 0.22, 0.257), Phone("ah", 0.257, 0.33)]
    tg = read_labels(tmp_path / "utt.TextGrid").parse()
    assert [p.phone for p in tg] == ["", "DH"] and tg[1].end == pytest.approx(0.33)
    with pytest.raises(LabelParseError) as info:
        Labels("htk", "0 100 pau\nnonsense\n").parse()
    assert any(e.line == 2 for e in info.value.errors)


def test_from_segments_round_trips_through_the_espeak_format() -> None:
    segs = [Segment("pau", 0.0, 0.1), Segment("m", 0.1, 0.25)]
    labels = Labels.from_segments(segs)
    assert labels.format == "espeak"
    assert json.loads(labels.text)[1] == {"phone": "m", "start": 0.1, "end": 0.25}
    assert labels.parse() == [Phone("pau", 0.0, 0.1), Phone("m", 0.1, 0.25)]


def test_phone_shapes() -> None:
    assert to_phone(Segment("m", 0.1, 0.2)) == Phone("m", 0.1, 0.2)
    assert to_phone({"phone": "m", "duration": 0.1}) == PhoneDuration("m", 0.1)
    assert to_phone(("m", 0.1, 0.2)) == Phone("m", 0.1, 0.2)
    assert to_phone(["m", 0.1]) == PhoneDuration("m", 0.1)
    with pytest.raises(ValueError):
        to_phone(("m",))
    with pytest.raises(ValueError, match="exactly one"):
        utterance_body()
    with pytest.raises(ValueError, match="exactly one"):
        utterance_body([("m", 0.1)], Labels("htk", HTK))
