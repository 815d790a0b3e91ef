"""Motion-capture import: C3D (written here with the c3d package's Writer) and CSV markers with HTK
or TextGrid labels -> corpus + guided-PCA shape model."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from lipsync.clone import mocap
from lipsync.corpus import load_corpus
from lipsync.errors import CorpusError
from mocap_support import NAMES, REGIONS, SPEC, labels, motion, write_c3d, write_csv, write_mocap_inputs

c3d = pytest.importorskip("c3d")
pytestmark = pytest.mark.filterwarnings("ignore:No analog data found")


def test_read_c3d_round_trip(tmp_path: Path) -> None:
    pts = motion(120, 100.0, 0)
    write_c3d(tmp_path / "a.c3d", pts, 100.0, invalid=(10, 3))
    md = mocap.read_c3d(tmp_path / "a.c3d")
    assert md.names == NAMES and md.rate == pytest.approx(100.0)
    assert md.points.shape == (120, len(NAMES), 3)
    assert np.isnan(md.points[10, 3]).all()  # the invalid sample
    filled = mocap.fill_gaps(md.points)
    assert np.allclose(filled[10, 3], 0.5 * (pts[9, 3] + pts[11, 3]), atol=0.05)
    assert np.allclose(md.points[0], pts[0], atol=0.05)


def test_import_c3d_and_textgrid(tmp_path: Path) -> None:
    from praatio import textgrid

    src = tmp_path / "in"
    src.mkdir()
    for k in range(4):
        n = 200 + 20 * k
        pts = motion(n, 100.0, k)
        write_c3d(src / f"u{k}.c3d", pts, 100.0)
        dur = n / 100.0
        if k == 3:  # one utterance labelled as a TextGrid
            edges = np.linspace(0, dur, 5)
            entries = [
                (float(a), float(b), p)
                for a, b, p in zip(edges[:-1], edges[1:], ["", "m", "aa", ""], strict=True)
            ]
            tg = textgrid.Textgrid()
            tg.addTier(textgrid.IntervalTier("phones", entries, 0, dur))
            tg.save(str(src / f"u{k}.TextGrid"), format="long_textgrid", includeBlankSpaces=True)
        else:
            (src / f"u{k}.lab").write_text(labels(dur))
    pairs = mocap.pair_inputs(src)
    assert [p[0].stem for p in pairs] == ["u0", "u1", "u2", "u3"]
    report = mocap.import_mocap(pairs, tmp_path / "corpus", REGIONS, spec=SPEC, test_ids=["u3"])
    assert report["variance_explained_total"] > 0.99
    assert report["held_out"]["rmse_mm"] < 0.5
    corpus = load_corpus(tmp_path / "corpus")
    assert corpus.parameters == ["jaw1", "lips1", "lar1"]
    u0 = corpus.utterances[0]
    assert u0.frames.shape == (100, 3)  # 2 s at 50 Hz
    assert np.load(u0.markers).shape == (100, len(NAMES), 3)
    assert [s.phone for s in u0.segments][:3] == ["pau", "m", "aa"]
    assert (tmp_path / "corpus" / "shape_model" / "manifest.json").is_file()
    # jaw1 follows the jaw-opening factor (positive = open)
    t = np.arange(100) / 50.0
    ph = np.random.default_rng(0).uniform(0, 6, 3)
    jaw = 4 * (1 + np.sin(2 * np.pi * 2.1 * t + ph[0]))
    assert np.corrcoef(u0.frames[:, 0], jaw)[0, 1] > 0.95


def test_import_csv(tmp_path: Path) -> None:
    src = tmp_path / "in"
    src.mkdir()
    for k in range(3):
        write_csv(src / f"c{k}.csv", motion(150, 60.0, k), 60.0)
        (src / f"c{k}.lab").write_text(labels(2.5))
    report = mocap.import_mocap(mocap.pair_inputs(src), tmp_path / "out", REGIONS, spec=SPEC)
    assert report["variance_explained_total"] > 0.99
    assert len(load_corpus(tmp_path / "out").utterances) == 3


def test_csv_errors_name_line_and_column(tmp_path: Path) -> None:
    p = tmp_path / "bad.csv"
    p.write_text("time,A_x,A_y,A_z,B_x\n0,1,2,3,4\n0.01,1,oops,3,4\n")
    with pytest.raises(CorpusError) as err:
        mocap.read_marker_csv(p)
    reasons = [(e.field, e.line, e.reason) for e in err.value.errors]
    assert any(f == "bad.csv/B" and "x y z" in r for f, _, r in reasons)
    assert any(line == 3 and "oops" in r for _, line, r in reasons)


def test_unknown_marker_in_regions(tmp_path: Path) -> None:
    write_csv(tmp_path / "c.csv", motion(50, 50.0, 0), 50.0)
    (tmp_path / "c.lab").write_text(labels(1.0))
    bad = {**REGIONS, "chin": ["CHIN", "NOPE"]}
    with pytest.raises(CorpusError) as err:
        mocap.import_mocap(mocap.pair_inputs(tmp_path), tmp_path / "o", bad, spec=SPEC)
    assert any("NOPE" in e.reason for e in err.value.errors)


def test_cli_import_mocap(tmp_path: Path) -> None:
    from lipsync.cli import app
    from typer.testing import CliRunner

    src = write_mocap_inputs(tmp_path)
    (tmp_path / "spec.json").write_text(json.dumps(SPEC))
    res = CliRunner().invoke(
        app,
        [
            "clone",
            "import-mocap",
            str(src),
            "--out",
            str(tmp_path / "c"),
            "--regions",
            str(tmp_path / "regions.json"),
            "--spec",
            str(tmp_path / "spec.json"),
        ],
    )
    assert res.exit_code == 0, res.output
    assert json.loads(res.output)["utterances"] == 2
