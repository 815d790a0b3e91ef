"""`lipsync train / synthesize / evaluate` end to end on a small synthetic corpus."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from lipsync.cli import app
from lipsync.control.synthetic import make_corpus
from lipsync.corpus import write_corpus
from lipsync.labels import read_htk_file
from typer.testing import CliRunner


def test_train_synthesize_evaluate(tmp_path: Path) -> None:
    write_corpus(tmp_path / "train", make_corpus(50, 0.06, seed=0))
    write_corpus(tmp_path / "test", make_corpus(6, 0.06, seed=1))
    runner = CliRunner()
    r = runner.invoke(app, ["train", "--corpus", str(tmp_path / "train"), "--out", str(tmp_path / "m"),
                            "--iterations", "2", "--min-context-count", "5", "-q"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "m" / "manifest.json").is_file()

    rep = tmp_path / "rep.json"
    r = runner.invoke(app, ["evaluate", "--model", str(tmp_path / "m"), "--corpus", str(tmp_path / "test"),
                            "--json", str(rep), "--plot", str(tmp_path / "f.png"), "-q"])
    assert r.exit_code == 0, r.output
    report = json.loads(rep.read_text())
    assert {"hmm", "phmm", "phmm_iter1", "conc", "tda", "baseline"} <= set(report["systems"])
    p = report["systems"]["phmm"]
    assert set(p["parameters"]["jaw1"]) == {"correlation_mean", "correlation_sd", "rmse_mean", "rmse_sd"}
    assert p["mean_correlation"] > report["systems"]["hmm"]["mean_correlation"]
    b = report["boundaries"]
    assert b["phmm_mae_ms"] < b["acoustic_mae_ms"]
    assert (tmp_path / "f.png").stat().st_size > 10_000
    assert "phmm" in r.output

    lab = tmp_path / "test" / "syn0000.lab"
    out = tmp_path / "o.csv"
    r = runner.invoke(app, ["synthesize", "--model", str(tmp_path / "m"), str(lab), "-o", str(out)])
    assert r.exit_code == 0, r.output
    rows = out.read_text().splitlines()
    assert rows[0].split(",")[0] == "jaw1"
    frames = np.loadtxt(out, delimiter=",", skiprows=1)
    segs = read_htk_file(lab)
    assert frames.shape == (round(segs[-1].end * 50), 6)
    gest = read_htk_file(tmp_path / "o.gestures.lab")
    assert [g.phone for g in gest] == [s.phone for s in segs]

    r = runner.invoke(app, ["synthesize", "--model", str(tmp_path / "m"), str(lab), "--json", "-s", "hmm",
                            "--gestures", str(tmp_path / "g.lab")])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout.splitlines()[0])
    assert len(doc["frames"]) == frames.shape[0] and doc["gestures"][0]["phone"] == "pau"

    r = runner.invoke(app, ["synthesize", "--model", str(tmp_path / "m"), str(lab), "-s", "nope"])
    assert r.exit_code == 2 and "unknown system" in r.output
