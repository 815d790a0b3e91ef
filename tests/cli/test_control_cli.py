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
    assert set(p["parameters"]["jaw1"]) == {"correlation_mean", "correlation_sd", "unit", "rmse_mean",
                                            "rmse_sd", "rmse_sd_units_mean", "rmse_sd_units_sd"}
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


def test_train_select_auto_records_the_choice_and_the_default_system(tmp_path: Path) -> None:
    write_corpus(tmp_path / "train", make_corpus(30, -0.06, seed=0))
    runner = CliRunner()
    r = runner.invoke(app, ["train", "--corpus", str(tmp_path / "train"), "--out", str(tmp_path / "m"),
                            "-s", "hmm", "-s", "phmm", "-s", "conc", "--iterations", "2",
                            "--min-context-count", "5", "--select", "auto", "--folds", "3", "-q"])
    assert r.exit_code == 0, r.output
    manifest = json.loads((tmp_path / "m" / "manifest.json").read_text())
    sel = manifest["report"]["selection"]
    assert sel["folds"] == 3 and len(sel["candidates"]) >= 2
    chosen = sel["chosen"]
    assert 1 <= chosen["n_iterations"] <= 2 and set(chosen["settings"]) >= {"align_with", "align_passes"}
    assert manifest["default_system"] == sel["default_system"] in ("phmm", "hmm", "conc")
    assert manifest["control"]["n_phmm_iterations"] == chosen["n_iterations"]
    for key, value in chosen["settings"].items():
        assert manifest["control"]["config"][key] == value
    # the winner is the best cross-validated score among the candidates
    best = max(sel["default_scores"].values(), key=lambda s: s["mean_correlation"])
    winner = sel["default_scores"][manifest["default_system"]]
    assert winner["mean_correlation"] >= best["mean_correlation"] - 1e-4

    r = runner.invoke(app, ["train", "--corpus", str(tmp_path / "train"), "--out", str(tmp_path / "m2"),
                            "-s", "hmm", "-s", "phmm", "--iterations", "1", "--default-system", "hmm", "-q"])
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "m2" / "manifest.json").read_text())["default_system"] == "hmm"
    r = runner.invoke(app, ["train", "--corpus", str(tmp_path / "train"), "--out", str(tmp_path / "m3"),
                            "--select", "sometimes"])
    assert r.exit_code == 2 and "--select" in r.output
    r = runner.invoke(app, ["train", "--corpus", str(tmp_path / "train"), "--out", str(tmp_path / "m3"),
                            "--select", "auto", "--folds", "31"])
    assert r.exit_code == 2 and "folds" in r.output and not (tmp_path / "m3").exists()


def test_train_and_evaluate_with_overlapping_gesture_references(tmp_path: Path) -> None:
    """Gesture annotations of real data: onsets that overlap the previous gesture or leave gaps."""
    for name, n, seed in (("train", 30, 0), ("test", 5, 1)):
        write_corpus(tmp_path / name, make_corpus(n, 0.06, seed=seed))
        for g in (tmp_path / name).glob("*.gestures.lab"):
            rows = [ln.split() for ln in g.read_text().splitlines()]
            out = []
            for i, (a, b, p) in enumerate(rows):
                if i % 3 == 1:  # overlaps the next gesture by 40 ms
                    out.append(f"{a} {int(b) + 400000} {p}")
                elif i % 3 == 2:  # onset only
                    out.append(f"{a} {p}")
                else:  # ends 20 ms early: a gap
                    out.append(f"{a} {max(int(a) + 1, int(b) - 200000)} {p}")
            g.write_text("\n".join(out) + "\n")
    runner = CliRunner()
    r = runner.invoke(app, ["train", "--corpus", str(tmp_path / "train"), "--out", str(tmp_path / "m"),
                            "--iterations", "2", "--min-context-count", "5", "-q"])
    assert r.exit_code == 0, r.output
    rep = tmp_path / "rep.json"
    r = runner.invoke(app, ["evaluate", "--model", str(tmp_path / "m"), "--corpus", str(tmp_path / "test"),
                            "--json", str(rep), "-q"])
    assert r.exit_code == 0, r.output
    report = json.loads(rep.read_text())
    b = report["boundaries"]
    assert b["utterances"] == 5 and b["phmm_mae_ms"] < b["acoustic_mae_ms"]
    assert report["landmarks"]["phmm_mae_ms"] < report["landmarks"]["acoustic_mae_ms"]
    assert "reference gesture onsets" in r.output and "movement landmarks" in r.output


def test_clone_build_select_auto_records_the_winner_as_the_default(tmp_path: Path) -> None:
    """`lipsync clone build --select auto`: settings and iterations chosen on the training sentences,
    the winner the clone's default system (what the rebuild of models/jd3 runs)."""
    from lipsync.bundle import write_bundle
    from lipsync.clone import load_clone
    from lipsync.shape import ShapeModel
    from standins import standin_shape_model

    corpus = make_corpus(24, -0.06, seed=0)
    write_corpus(tmp_path / "train", corpus)
    st = standin_shape_model()
    shape = ShapeModel(parameters=list(corpus.parameters), mean=st.mean, basis=st.basis,
                       triangles=st.triangles, uv=st.uv,
                       regions={k: np.asarray(v) for k, v in st.mesh.regions.items()},
                       mouth_opening=np.asarray(getattr(st.mesh, "mouth_opening", np.zeros(0, np.int64))))
    section, arrays = shape.to_bundle()
    write_bundle(tmp_path / "train" / "shape_model", {"name": "t-shape", "shape": section}, {"shape": arrays})
    r = CliRunner().invoke(app, ["clone", "build", "--corpus", str(tmp_path / "train"), "--out",
                                 str(tmp_path / "c"), "--no-appearance", "--no-rigs", "--iterations", "2",
                                 "--min-context-count", "5", "--select", "auto", "--folds", "2"])
    assert r.exit_code == 0, r.output
    clone = load_clone(tmp_path / "c")
    sel = clone.meta["report"]["selection"]
    assert clone.meta["default_system"] == sel["default_system"] in clone.control.systems
    assert clone.control.n_phmm_iterations == sel["chosen"]["n_iterations"]
    r = CliRunner().invoke(app, ["clone", "build", "--corpus", str(tmp_path / "train"), "--out",
                                 str(tmp_path / "c"), "--no-appearance", "--no-rigs", "--iterations", "1",
                                 "--default-system", "conc"])
    assert r.exit_code == 0, r.output
    assert load_clone(tmp_path / "c").meta["default_system"] == "conc"
