from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from lipsync.corpus import Corpus, Utterance, load_corpus, write_corpus
from lipsync.errors import CorpusError, FieldError
from lipsync.segments import Segment

RATE = 50
PARAMS = ["jaw", "lips", "protrusion"]


def _utt(uid: str, phones: list[str], seed: int, *, gestures: bool = True) -> Utterance:
    rng = np.random.default_rng(seed)
    t, segs = 0.0, []
    for p in phones:
        d = round(float(rng.uniform(0.06, 0.2)), 3)
        segs.append(Segment(p, t, t + d))
        t += d
    frames = rng.normal(size=(round(t * RATE), len(PARAMS)))
    ges = [Segment(s.phone, max(0.0, s.start - 0.02) if i else 0.0, s.end - 0.02) for i, s in enumerate(segs)]
    if ges:
        ges[-1] = Segment(ges[-1].phone, ges[-1].start, segs[-1].end)
    return Utterance(uid, segs, frames, ges if gestures else None, None, None)


def _corpus() -> Corpus:
    return Corpus(
        name="toy",
        frame_rate=RATE,
        parameters=list(PARAMS),
        units={"jaw": "mm", "lips": "mm", "protrusion": "mm"},
        phone_set="arpabet",
        utterances=[
            _utt("u01", ["pau", "hh", "ah", "l", "ow", "pau"], 1),
            _utt("u02", ["pau", "b", "uw", "t", "er", "pau"], 2, gestures=False),
            _utt("u03", ["pau", "sh", "iy", "z", "pau"], 3),
        ],
        path=None,
    )


@pytest.fixture
def written(tmp_path: Path) -> Path:
    write_corpus(tmp_path, _corpus())
    return tmp_path


def _faults(path: Path) -> list[FieldError]:
    with pytest.raises(CorpusError) as e:
        load_corpus(path)
    assert e.value.status == 500
    return list(e.value.errors)


def _has(errors: list[FieldError], file: str, words: str, line: int | None = None) -> bool:
    return any(e.field == file and words in e.reason and (line is None or e.line == line) for e in errors)


@pytest.mark.parametrize("phone_set", ["arpabet", "internal", "ipa", "xsampa", "espeak", "festival"])
def test_round_trip(tmp_path: Path, phone_set: str) -> None:
    c = _corpus()
    write_corpus(tmp_path, c, phone_set=phone_set)
    meta = json.loads((tmp_path / "corpus.json").read_text())
    assert meta["format"] == "lipsync-corpus/1" and meta["frame_rate"] == 50
    assert meta["utterances"] == ["u01", "u02", "u03"] and meta["phone_set"] == phone_set
    back = load_corpus(tmp_path)
    assert back.name == c.name and back.frame_rate == RATE and back.parameters == PARAMS
    assert back.units == c.units and back.phone_set == phone_set and back.path == tmp_path
    for a, b in zip(c.utterances, back.utterances, strict=True):
        assert a.id == b.id
        assert [s.phone for s in a.segments] == [s.phone for s in b.segments]
        np.testing.assert_allclose([s.end for s in b.segments], [s.end for s in a.segments], atol=1e-7)
        assert b.frames.dtype == np.float64
        np.testing.assert_array_equal(a.frames, b.frames)
        assert (a.gestures is None) == (b.gestures is None)
        assert b.wav is None and b.markers is None


def test_written_files_look_like_the_spec(written: Path) -> None:
    lab = (written / "u01.lab").read_text().splitlines()
    assert lab[0].split() == ["0", str(round(_corpus().utterances[0].segments[0].end * 1e7)), "pau"]
    csv = (written / "u01.csv").read_text().splitlines()
    assert csv[0] == "jaw,lips,protrusion"
    assert len(csv) - 1 == len(_corpus().utterances[0].frames)
    assert (written / "u01.gestures.lab").is_file() and not (written / "u02.gestures.lab").exists()
    assert not list(written.glob(".*.tmp"))


def test_utterances_key_absent_discovers_sorted_pairs(written: Path) -> None:
    meta = json.loads((written / "corpus.json").read_text())
    del meta["utterances"]
    (written / "corpus.json").write_text(json.dumps(meta))
    (written / "orphan.lab").write_text("0 1000000 pau\n")  # no .csv: not an utterance
    assert load_corpus(written).ids() == ["u01", "u02", "u03"]


def test_optional_files(written: Path) -> None:
    (written / "u01.wav").write_bytes(b"RIFF")
    n = len(_corpus().utterances[0].frames)
    np.save(written / "u01.markers.npy", np.zeros((n, 4, 3)))
    meta = json.loads((written / "corpus.json").read_text())
    meta["markers"] = {"names": ["a", "b", "c", "d"]}
    (written / "corpus.json").write_text(json.dumps(meta))
    c = load_corpus(written)
    u = c.utterance("u01")
    assert u.wav == written / "u01.wav" and u.markers == written / "u01.markers.npy"
    assert c.marker_names == ["a", "b", "c", "d"]
    assert c.utterance("u02").wav is None
    # Copied along when written elsewhere.
    out = written / "copy"
    write_corpus(out, c)
    assert (out / "u01.wav").read_bytes() == b"RIFF" and (out / "u01.markers.npy").is_file()


def test_bad_markers(written: Path) -> None:
    np.save(written / "u01.markers.npy", np.zeros((5, 4)))
    assert _has(_faults(written), "u01.markers.npy", "expected (frames, markers, 3)")


def test_missing_files(written: Path) -> None:
    (written / "u01.lab").unlink()
    (written / "u02.csv").unlink()
    errs = _faults(written)
    assert _has(errs, "u01.lab", "missing file") and _has(errs, "u02.csv", "missing file")


def test_missing_corpus_json(tmp_path: Path) -> None:
    assert _has(_faults(tmp_path), "corpus.json", "missing file")


def test_bad_json_names_the_line(written: Path) -> None:
    (written / "corpus.json").write_text('{\n  "format": "lipsync-corpus/1",\n  "name": toy\n}\n')
    assert _has(_faults(written), "corpus.json", "bad JSON", line=3)


def test_wrong_format_string_and_bad_keys(written: Path) -> None:
    meta = json.loads((written / "corpus.json").read_text())
    meta.update(format="lipsync-corpus/2", frame_rate=-1, phone_set="klingon", units={"nose": "mm"})
    (written / "corpus.json").write_text(json.dumps(meta))
    errs = _faults(written)
    fields = {e.field for e in errs}
    assert {
        "corpus.json/format",
        "corpus.json/frame_rate",
        "corpus.json/phone_set",
        "corpus.json/units/nose",
    } <= fields


def _edit_lines(path: Path, edits: dict[int, str]) -> None:
    lines = path.read_text().splitlines()
    for k, v in edits.items():
        lines[k - 1] = v
    path.write_text("\n".join(lines) + "\n")


def test_label_faults_name_file_and_line(written: Path) -> None:
    lab = written / "u01.lab"
    rows = [ln.split() for ln in lab.read_text().splitlines()]
    _edit_lines(
        lab,
        {
            2: f"{int(rows[1][0]) - 100} {rows[1][1]} {rows[1][2]}",  # overlaps line 1
            3: f"{int(rows[2][0]) + 100} {rows[2][1]} qq",  # gap after line 2 and unknown phone
            5: f"{rows[4][0]} {rows[4][0]} {rows[4][2]}",  # zero length
        },
    )
    errs = _faults(written)
    assert _has(errs, "u01.lab", "overlaps", line=2)
    assert _has(errs, "u01.lab", "gap", line=3)
    assert _has(errs, "u01.lab", "unknown arpabet phone 'qq'", line=3)
    assert _has(errs, "u01.lab", "not after start", line=5)


def test_negative_segment_and_syntax(written: Path) -> None:
    _edit_lines(written / "u02.lab", {1: "-5000 400000 pau", 2: "abc def b"})
    errs = _faults(written)
    assert _has(errs, "u02.lab", "negative start", line=1)
    assert _has(errs, "u02.lab", "must be numbers", line=2)


def test_every_unknown_phone_listed(written: Path) -> None:
    lab = written / "u03.lab"
    rows = [ln.split() for ln in lab.read_text().splitlines()]
    _edit_lines(lab, {2: f"{rows[1][0]} {rows[1][1]} xx", 4: f"{rows[3][0]} {rows[3][1]} yy"})
    errs = _faults(written)
    assert _has(errs, "u03.lab", "'xx'", line=2) and _has(errs, "u03.lab", "'yy'", line=4)
    (written / "u03.gestures.lab").unlink()
    with pytest.raises(CorpusError):  # an ARPAbet symbol outside the table has no features to go by
        load_corpus(written, approximate=True)


def test_frame_count_off(written: Path) -> None:
    csv = written / "u01.csv"
    lines = csv.read_text().splitlines()
    csv.write_text("\n".join(lines[:-3]) + "\n")
    assert _has(_faults(written), "u01.csv", "frames but the labels last")
    csv.write_text("\n".join(lines[:-2]) + "\n")  # within the 2-frame tolerance
    load_corpus(written)


def test_nan_inf_and_short_rows(written: Path) -> None:
    csv = written / "u02.csv"
    lines = csv.read_text().splitlines()
    lines[3] = "nan,1,2"
    lines[5] = "1,inf,2"
    lines[6] = "1,2"
    lines[7] = "1,x,2"
    csv.write_text("\n".join(lines) + "\n")
    errs = _faults(written)
    assert _has(errs, "u02.csv", "NaN or infinite value in jaw", line=4)
    assert _has(errs, "u02.csv", "NaN or infinite value in lips", line=6)
    assert _has(errs, "u02.csv", "2 values, expected 3", line=7)
    assert _has(errs, "u02.csv", "not a number", line=8)


def test_header_disagrees(written: Path) -> None:
    _edit_lines(written / "u03.csv", {1: "jaw,protrusion,lips"})
    assert _has(_faults(written), "u03.csv", "header", line=1)


def test_gestures_must_have_the_same_phones(written: Path) -> None:
    g = written / "u01.gestures.lab"
    rows = [ln.split() for ln in g.read_text().splitlines()]
    _edit_lines(g, {2: f"{rows[1][0]} {rows[1][1]} b"})
    assert _has(_faults(written), "u01.gestures.lab", "phones differ")


def test_faults_of_several_files_are_collected(written: Path) -> None:
    (written / "u01.lab").unlink()
    _edit_lines(written / "u03.csv", {1: "a,b,c"})
    errs = _faults(written)
    assert {e.field for e in errs} >= {"u01.lab", "u03.csv"}


def test_split_is_deterministic() -> None:
    c = Corpus(
        "big", 50, ["a"], {}, "arpabet", [Utterance(f"u{i:03d}", [], np.zeros((0, 1))) for i in range(40)]
    )
    train, test = c.split(0.25)
    assert len(test) == 10 and len(train) == 30
    assert not set(train.ids()) & set(test.ids())
    rev = Corpus("big", 50, ["a"], {}, "arpabet", list(reversed(c.utterances)))
    assert sorted(rev.split(0.25)[1].ids()) == sorted(test.ids())
    tr, te = c.split(["u001", "u005"])
    assert te.ids() == ["u001", "u005"] and len(tr) == 38
    with pytest.raises(KeyError):
        c.split(["nope"])
    assert len(c.split(0.001)[1]) == 1


def test_gesture_references_are_onset_lists_that_may_overlap_or_leave_gaps(written: Path) -> None:
    """Real gesture annotations: onsets in any order, overlapping or with gaps, ends optional."""
    lab = [ln.split() for ln in (written / "u01.lab").read_text().splitlines()]
    onsets = [0, 700000, 600000, 1900000, 2600000, 3300000]  # the 3rd starts before the 2nd: overlap
    lines = [f"{onsets[0]} {lab[0][2]}",  # onset only
             f"{onsets[1]} 2500000 {lab[1][2]}",  # an end past the next onsets: overlap
             f"{onsets[2]} 900000 {lab[2][2]}",  # ends before the next onset: a gap
             f"{onsets[3]} {lab[3][2]} 0.93",  # an extra column, ignored
             f"{onsets[4]} {lab[4][2]}",
             f"{onsets[5]} {lab[5][2]}"]
    (written / "u01.gestures.lab").write_text("\n".join(lines) + "\n")
    g = load_corpus(written).utterance("u01").gestures
    assert g is not None
    assert [s.start for s in g] == pytest.approx([o / 1e7 for o in onsets])
    assert [s.phone for s in g] == [s.phone for s in load_corpus(written).utterance("u01").segments]
    assert g[1].end == pytest.approx(0.25) and g[0].end == pytest.approx(0.07)  # given, else next onset


def test_malformed_gesture_references_are_refused_by_line(written: Path) -> None:
    g = written / "u01.gestures.lab"
    rows = [ln.split() for ln in g.read_text().splitlines()]
    _edit_lines(g, {1: "abc pau", 2: f"-100 {rows[1][2]}", 3: f"{rows[2][0]} {rows[2][1]}",
                    4: f"999999999 {rows[3][2]}", 5: f"{rows[4][0]} zz"})
    errs = _faults(written)
    assert _has(errs, "u01.gestures.lab", "expected 'onset [end] phone'", line=1)
    assert _has(errs, "u01.gestures.lab", "negative onset", line=2)
    assert _has(errs, "u01.gestures.lab", "no phone after the times", line=3)
    assert _has(errs, "u01.gestures.lab", "after the end of the utterance", line=4)
    assert _has(errs, "u01.gestures.lab", "unknown arpabet phone 'zz'", line=5)
    g.write_text("\n\n")
    assert _has(_faults(written), "u01.gestures.lab", "no onsets")
