"""The front-end label formats of issue 17 (Kaldi/MFA CTM, Gentle JSON, Amazon Polly speech marks,
Azure viseme events, MaryTTS REALISED_DURATIONS): each parses a sample in the tool's own layout and
rejects a broken one naming the line (or JSON item)."""

from __future__ import annotations

import json

import pytest
from lipsync import phones
from lipsync.errors import LabelParseError
from lipsync.labels import parse_labels, registry

# "the lack" as each tool writes it (times in the tool's units)
CTM = """;; phone CTM of ali-to-phones --ctm-output (word-position suffixes), one utterance
lack_utt 1 0.220 0.037 DH_B
lack_utt 1 0.257 0.073 AH0_E
lack_utt 1 0.330 0.060 L_B
lack_utt 1 0.390 0.110 AE1_I
lack_utt 1 0.500 0.090 K_E
"""
GENTLE = json.dumps({"transcript": "the lack of", "words": [
    {"alignedWord": "the", "case": "success", "end": 0.33, "endOffset": 3, "start": 0.22, "startOffset": 0,
     "word": "the", "phones": [{"duration": 0.037, "phone": "dh_B"}, {"duration": 0.073, "phone": "ah_E"}]},
    {"alignedWord": "lack", "case": "success", "end": 0.59, "endOffset": 8, "start": 0.33, "startOffset": 4,
     "word": "lack", "phones": [{"duration": 0.06, "phone": "l_B"}, {"duration": 0.11, "phone": "ae_I"},
                                {"duration": 0.09, "phone": "k_E"}]},
    {"case": "not-found-in-audio", "endOffset": 11, "startOffset": 9, "word": "of"}]}, indent=2)
POLLY = "\n".join(json.dumps(m, separators=(",", ":")) for m in [
    {"time": 0, "type": "sentence", "start": 0, "end": 8, "value": "the lack"},
    {"time": 0, "type": "viseme", "value": "sil"},
    {"time": 220, "type": "word", "start": 0, "end": 3, "value": "the"},
    {"time": 220, "type": "viseme", "value": "T"},
    {"time": 257, "type": "viseme", "value": "@"},
    {"time": 330, "type": "word", "start": 4, "end": 8, "value": "lack"},
    {"time": 330, "type": "viseme", "value": "l"},
    {"time": 390, "type": "viseme", "value": "a"},
    {"time": 500, "type": "viseme", "value": "k"},
    {"time": 590, "type": "viseme", "value": "sil"}]) + "\n"
AZURE = json.dumps([{"visemeId": 0, "audioOffset": 500000}, {"visemeId": 17, "audioOffset": 2200000},
                    {"visemeId": 1, "audioOffset": 2570000}, {"visemeId": 14, "audioOffset": 3300000},
                    {"visemeId": 1, "audioOffset": 3900000}, {"visemeId": 20, "audioOffset": 5000000},
                    {"visemeId": 0, "audioOffset": 5900000}])
MARYTTS = "#\n0.22 125 _\n0.257 125 D\n0.33 125 @\n0.39 125 l\n0.5 125 {\n0.59 125 k\n0.8 125 _\n"


def _internal(text: str, fmt: str) -> list[str]:
    f = registry.get(fmt)
    segs = phones.normalize_segments(parse_labels(text, fmt), f.default_phone_set)
    return [s.phone for s in segs]


@pytest.mark.parametrize(("fmt", "text", "want"), [
    ("ctm", CTM, ["pau", "dh", "ah", "l", "ae", "k"]),
    ("gentle", GENTLE, ["pau", "dh", "ah", "l", "ae", "k"]),
    ("polly", POLLY, ["pau", "th", "ah", "l", "aa", "k", "pau"]),
    ("azure", AZURE, ["pau", "dh", "ae", "l", "ae", "g", "pau"]),
    ("marytts", MARYTTS, ["pau", "dh", "ah", "l", "ae", "k", "pau"]),
])
def test_sample_parses(fmt: str, text: str, want: list[str]) -> None:
    assert _internal(text, fmt) == want
    segs = parse_labels(text, fmt)
    assert segs[0].start == 0.0
    assert all(a.end == pytest.approx(b.start) for a, b in zip(segs, segs[1:], strict=False))
    th = next(s for s in segs if s.start == pytest.approx(0.22))
    assert th.end == pytest.approx(0.257)


@pytest.mark.parametrize(("fmt", "text", "field", "line", "words"), [
    ("ctm", CTM.replace("0.060 L_B", "x L_B"), "labels", 4, "duration"),
    ("ctm", CTM + "other_utt 1 0.6 0.1 S\n", "labels", 7, "second utterance"),
    ("gentle", GENTLE.replace('"duration": 0.11', '"duration": -1'), "labels/words/1/phones/1", None,
     "duration"),
    ("polly", POLLY.replace('"value":"a"', '"value":"Q"'), "labels", 8, "viseme"),
    ("polly", POLLY.replace('{"time":257,', '{"time":"257",'), "labels", 5, "time"),
    ("azure", AZURE.replace('"visemeId": 14', '"visemeId": 99'), "labels/3", None, "visemeId"),
    ("azure", AZURE.replace('"audioOffset": 3900000', '"audioOffset": 1.5'), "labels/4", None, "ticks"),
    ("marytts", MARYTTS.replace("0.39 125 l", "0.3x 125 l"), "labels", 5, "number"),
])
def test_broken_sample_names_the_line(fmt: str, text: str, field: str, line: int | None, words: str) -> None:
    with pytest.raises(LabelParseError) as e:
        parse_labels(text, fmt)
    hit = [x for x in e.value.errors if x.field == field and x.line == line]
    assert hit, e.value.errors
    assert words in hit[0].reason


def test_polly_phoneme_marks_win_over_visemes() -> None:
    text = POLLY + ('{"time":0,"type":"ssml","value":"phone:b"}\n'
                    '{"time":300,"type":"ssml","value":"phone:y"}\n')
    segs = parse_labels(text, "polly")
    assert [s.phone for s in segs] == ["b", "y"] and segs[1].end == pytest.approx(0.4)


def test_every_new_format_is_registered_with_a_media_type() -> None:
    for name in ("ctm", "gentle", "polly", "azure", "marytts"):
        f = registry.get(name)
        assert f.media_types and f.example and f.default_phone_set in phones.PHONE_SETS
        assert registry.by_media_type()[f.media_types[0]] is f
        # the registered example is itself a valid sample
        assert parse_labels(f.example, name)


@pytest.mark.parametrize(("fmt", "text"), [("ctm", CTM), ("gentle", GENTLE), ("polly", POLLY),
                                           ("azure", AZURE), ("marytts", MARYTTS)])
def test_each_format_over_rest(service: object, fmt: str, text: str) -> None:
    from fastapi.testclient import TestClient
    from lipsync.api.http import create_app

    client = TestClient(create_app(service))  # type: ignore[arg-type]
    media = registry.get(fmt).media_types[0]
    r = client.post("/v1/boundaries", content=text.encode(), headers={"content-type": media})
    assert r.status_code == 200, r.text
    assert r.json()["phones"][0]["start"] == 0.0
    r = client.post("/v1/trajectories", json={"labels": {"format": fmt, "text": text[:-6]}})  # cut short
    assert r.status_code in (400, 422) and r.headers["content-type"].startswith("application/problem+json")
