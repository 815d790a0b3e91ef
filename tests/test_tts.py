"""Front ends: Festival and espeak-ng text -> timed phones + WAV."""

from __future__ import annotations

import wave
from pathlib import Path

import pytest
from lipsync import tts
from lipsync.errors import InvalidInput
from lipsync.phones import inventory
from lipsync.segments import Segment, validate_segments

HAVE = tts.available()


def test_parse_festival_segs() -> None:
    text = "#\n0.2200 100 pau\n0.2871 100 hh\n0.2871 100 ax\n0.4111 100 l\n"
    segs = tts.parse_festival_segs(text)
    assert [s.phone for s in segs] == ["pau", "hh", "l"]  # the zero-length ax is dropped
    assert segs[0].start == 0.0 and segs[1].start == pytest.approx(0.22)
    assert segs[2].end == pytest.approx(0.4111)


def test_espeak_events_to_segments() -> None:
    segs = tts.espeak_events_to_segments([(10, "h"), (60, "@"), (60, ""), (110, "l")], total=0.2)
    assert [s.phone for s in segs] == ["_", "h", "@", "l"]
    assert segs[0].end == pytest.approx(0.01) and segs[-1].end == pytest.approx(0.2)


def test_merge_pauses() -> None:
    segs = [Segment("pau", 0, 1), Segment("pau", 1, 2), Segment("a", 2, 3), Segment("pau", 3, 4)]
    assert tts.merge_pauses(segs) == [Segment("pau", 0, 2), Segment("a", 2, 3), Segment("pau", 3, 4)]


def test_empty_text_rejected() -> None:
    with pytest.raises(InvalidInput):
        tts.festival("   ")


def _wav_seconds(path: Path) -> float:
    with wave.open(str(path), "rb") as w:
        return w.getnframes() / w.getframerate()


@pytest.mark.skipif(not HAVE["festival"], reason="festival not installed")
def test_festival_sentence(tmp_path: Path) -> None:
    sp = tts.festival("The lack of employment.", tmp_path / "a.wav")
    validate_segments(sp.segments, contiguous=True)
    phones = [s.phone for s in sp.segments]
    assert set(phones) <= set(inventory())
    assert phones[0] == "pau" and "l" in phones and "m" in phones
    assert sp.sample_rate == 16000
    assert abs(_wav_seconds(tmp_path / "a.wav") - sp.duration) < 0.1


@pytest.mark.skipif(not HAVE["festival"], reason="festival not installed")
def test_festival_batch_quotes(tmp_path: Path) -> None:
    out = tts.festival_batch(['He said "yes".', "Back\\slash me."], tmp_path)
    assert len(out) == 2 and all(o.wav is not None and o.wav.is_file() for o in out)
    assert "y" in [s.phone for s in out[0].segments]


@pytest.mark.skipif(not HAVE["espeak"], reason="espeak-ng not installed")
def test_espeak_sentence(tmp_path: Path) -> None:
    sp = tts.espeak("The lack of employment.", tmp_path / "b.wav")
    validate_segments(sp.segments, contiguous=True)
    phones = [s.phone for s in sp.segments]
    assert set(phones) <= set(inventory())
    assert "m" in phones and "k" in phones
    assert abs(_wav_seconds(tmp_path / "b.wav") - sp.duration) < 0.1
    # a second call works (the library stays initialised) and is deterministic
    again = tts.espeak("The lack of employment.")
    assert [s.phone for s in again.segments] == phones


def test_espeak_ipa_events_name_pauses_with_nothing() -> None:
    segs = tts.espeak_events_to_segments([(10, "h"), (60, ""), (160, "l")], total=0.2, empty="_")
    assert [s.phone for s in segs] == ["_", "h", "_", "l"]
