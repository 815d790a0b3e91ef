"""The `lipsync` CLI refuses, before any work, what would destroy data or fail half-way: outputs that
are not bundles, corpora or writable files, options out of range, inputs that do not fit; every
refusal is one message naming the field (and line) and exit status 2, never a traceback. Written
bundles, corpora and MP4s get the umask's modes."""

from __future__ import annotations

import json
import os
import stat
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from lipsync.cli import app
from lipsync.control.synthetic import make_corpus
from lipsync.corpus import write_corpus
from typer.testing import CliRunner, Result

LABEL = "0 2000000 pau\n2000000 3000000 m\n3000000 4500000 aa\n4500000 6000000 pau\n"


def run(*args: str) -> Result:
    return CliRunner().invoke(app, list(args))


def refused(r: Result, *words: str) -> None:
    """Exit status 2, an ``error:`` message with every word, and no exception escaping."""
    assert r.exit_code == 2, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    assert "Traceback" not in r.output
    for w in words:
        assert w in r.output, (w, r.output)


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``train/`` (20 synthetic utterances), ``test/`` (3) and ``m/``, a control-only clone trained
    on ``train/``."""
    from lipsync.clone import Clone, save_clone
    from lipsync.control import TrainConfig, train

    root = tmp_path_factory.mktemp("cli")
    corpus = make_corpus(20, 0.06, seed=0)
    write_corpus(root / "train", corpus)
    write_corpus(root / "test", make_corpus(3, 0.06, seed=1))
    model = train(corpus, TrainConfig(n_iterations=1, min_context_count=3), progress=False)
    meta = {"name": "m", "frame_rate": corpus.frame_rate, "parameters": list(corpus.parameters),
            "units": dict(corpus.units), "phone_set": corpus.phone_set}
    save_clone(root / "m", Clone(meta=meta, control=model))
    return root


@pytest.fixture
def umask022() -> Iterator[None]:
    old = os.umask(0o022)
    try:
        yield
    finally:
        os.umask(old)


def _mode(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


def _train(corpus: Path, out: Path, *extra: str) -> Result:
    return run("train", "--corpus", str(corpus), "--out", str(out), "-n", "1", "--min-context-count", "3",
               "-q", *extra)


# --------------------------------------------------------------------------------- --out of train/build


def test_train_refuses_an_out_that_is_not_a_clone(work: Path, tmp_path: Path) -> None:
    precious = tmp_path / "p"
    precious.mkdir()
    (precious / "thesis.txt").write_text("x")
    refused(_train(work / "train", precious), "--out", "not a lipsync-clone/1 bundle")
    assert (precious / "thesis.txt").read_text() == "x"

    afile = tmp_path / "afile"
    afile.write_text("keep")
    refused(_train(work / "train", afile), "is a file")
    assert afile.read_text() == "keep" and not (tmp_path / ".afile.old").exists()


def test_train_refuses_an_out_in_or_around_the_corpus(work: Path, tmp_path: Path) -> None:
    before = sorted(p.name for p in (work / "train").iterdir())
    for out in (work / "train", work / "train" / "model", work):
        refused(_train(work / "train", out), "corpus")
    assert sorted(p.name for p in (work / "train").iterdir()) == before


def test_train_refuses_an_out_without_a_name(work: Path, tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    for out in (".", ".."):
        refused(_train(work / "train", Path(out)), "names no directory")


def test_train_replaces_a_clone_keeping_its_other_files(work: Path, tmp_path: Path, umask022: None) -> None:
    import shutil

    out = tmp_path / "clone"
    shutil.copytree(work / "m", out)
    (out / "REPORT.md").write_text("report")
    os.chmod(out, 0o700)
    r = _train(work / "train", out, "-s", "hmm")
    assert r.exit_code == 0, r.output
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["control"]["systems"] == ["hmm"]
    assert (out / "REPORT.md").read_text() == "report"
    assert _mode(out) == 0o755 and _mode(out / "control.npz") == 0o644
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []

    empty = tmp_path / "empty"
    empty.mkdir()
    assert _train(work / "train", empty, "-s", "hmm").exit_code == 0
    assert (empty / "manifest.json").is_file()


def test_bundle_directories_honour_the_umask(tmp_path: Path) -> None:
    from lipsync.bundle import write_bundle

    old = os.umask(0o027)
    try:
        path = write_bundle(tmp_path / "b", {"name": "b"}, {"x": {"a": np.zeros(3)}})
    finally:
        os.umask(old)
    assert _mode(path) == 0o750 and _mode(path / "x.npz") == 0o640


def test_write_bundle_refuses_what_it_would_delete(tmp_path: Path) -> None:
    from lipsync.bundle import write_bundle
    from lipsync.errors import InvalidInput

    d = tmp_path / "d"
    d.mkdir()
    (d / "notes.txt").write_text("mine")
    with pytest.raises(InvalidInput) as info:
        write_bundle(d, {}, {"x": {"a": np.zeros(1)}})
    assert info.value.errors[0].field == str(d)
    assert (d / "notes.txt").read_text() == "mine" and not (d / "manifest.json").exists()


def test_clone_build_needs_out_and_reports_faults_without_traceback(work: Path, tmp_path: Path) -> None:
    r = run("clone", "build", "--corpus", str(work / "train"))
    assert r.exit_code == 2 and "--out" in r.output  # no default: it replaced the shipped models/jd3
    refused(run("clone", "build", "--corpus", str(tmp_path / "none"), "--out", str(tmp_path / "c")),
            "not a directory")
    refused(run("clone", "build", "--corpus", str(work / "train"), "--out", str(tmp_path / "c")),
            "shape_model")
    refused(run("clone", "build", "--corpus", str(work / "train"), "--out", str(tmp_path / "c"),
                "--iterations", "-1"), "n_iterations")
    refused(run("clone", "build", "--corpus", str(work / "train"), "--out", str(tmp_path / "c"),
                "--tolerance", "nan"), "--tolerance")
    refused(run("clone", "build", "--corpus", str(work / "train"), "--out", str(work / "train")), "corpus")
    assert not (tmp_path / "c").exists()


# ---------------------------------------------------------------------------------- train: degenerate data


def test_train_refuses_a_corpus_with_nothing_to_learn(tmp_path: Path) -> None:
    corpus = make_corpus(6, 0.06, seed=0)
    for u in corpus.utterances:
        u.frames[:] = 0.25
    write_corpus(tmp_path / "flat", corpus)
    refused(_train(tmp_path / "flat", tmp_path / "m"), "nothing to learn", "constant")
    assert not (tmp_path / "m").exists()


def test_a_corpus_frame_rate_beyond_the_limit_is_a_corpus_error(work: Path, tmp_path: Path) -> None:
    import shutil

    from lipsync.corpus import load_corpus
    from lipsync.errors import CorpusError

    shutil.copytree(work / "test", tmp_path / "c")
    meta = json.loads((tmp_path / "c" / "corpus.json").read_text())
    (tmp_path / "c" / "corpus.json").write_text(json.dumps({**meta, "frame_rate": 1e308}))
    with pytest.raises(CorpusError) as info:
        load_corpus(tmp_path / "c")
    assert [e.field for e in info.value.errors] == ["corpus.json/frame_rate"]
    refused(_train(tmp_path / "c", tmp_path / "m"), "corpus.json/frame_rate")


def test_written_corpus_files_honour_the_umask(tmp_path: Path, umask022: None) -> None:
    root = write_corpus(tmp_path / "c", make_corpus(2, 0.06, seed=0))
    assert {_mode(p) for p in root.iterdir()} == {0o644}


# ---------------------------------------------------------------------------------------------- evaluate


def test_evaluate_checks_its_outputs_before_the_work(work: Path, tmp_path: Path) -> None:
    base = ["evaluate", "--model", str(work / "m"), "--corpus", str(work / "test"), "-q"]
    refused(run(*base, "--json", str(tmp_path / "no" / "d" / "r.json")), "--json", "no folder")
    refused(run(*base, "--plot", str(tmp_path / "no" / "p.png")), "--plot", "no folder")
    refused(run(*base, "--plot", str(tmp_path / "p.png"), "--utterance", "nope"), "--utterance", "'nope'")
    assert not (tmp_path / "p.png").exists()


def test_evaluate_refuses_a_corpus_that_does_not_fit_the_model(work: Path, tmp_path: Path) -> None:
    from lipsync.clone import load_clone
    from lipsync.control.evaluate import evaluate
    from lipsync.corpus import load_corpus
    from lipsync.errors import InvalidInput

    write_corpus(tmp_path / "fast", make_corpus(2, 0.06, seed=1, frame_rate=100.0))
    refused(run("evaluate", "--model", str(work / "m"), "--corpus", str(tmp_path / "fast"), "-q"),
            "corpus.json/frame_rate", "100 Hz")
    renamed = make_corpus(2, 0.06, seed=1)
    renamed.parameters = [f"p{k}" for k in range(len(renamed.parameters))]
    renamed.units = {}
    write_corpus(tmp_path / "renamed", renamed)
    refused(run("evaluate", "--model", str(work / "m"), "--corpus", str(tmp_path / "renamed"), "-q"),
            "corpus.json/parameters")
    three = make_corpus(2, 0.06, seed=1)
    three.parameters, three.units = three.parameters[:3], {}
    for u in three.utterances:
        u.frames = u.frames[:, :3]
    write_corpus(tmp_path / "three", three)
    with pytest.raises(InvalidInput) as info:
        evaluate(load_clone(work / "m").control, load_corpus(tmp_path / "three"))
    assert [e.field for e in info.value.errors] == ["corpus.json/parameters"]


# -------------------------------------------------------------------------------------------- synthesize


def test_synthesize_checks_every_output_first(work: Path, tmp_path: Path) -> None:
    lab = tmp_path / "u.lab"
    lab.write_text(LABEL)
    m = str(work / "m")
    refused(run("synthesize", "--model", m, str(lab), "-o", str(tmp_path / "no" / "x.csv")), "--out")
    out = tmp_path / "x.csv"
    refused(run("synthesize", "--model", m, str(lab), "-o", str(out), "--gestures",
                str(tmp_path / "no" / "g.lab")), "--gestures", "no folder")
    assert not out.exists()  # nothing half-done
    refused(run("synthesize", "--model", m, str(lab), "--gestures", str(lab)), "input file")
    assert lab.read_text() == LABEL
    r = run("synthesize", "--model", m, str(lab), "-o", str(out))
    assert r.exit_code == 0, r.output
    assert out.is_file() and (tmp_path / "x.gestures.lab").is_file()


def test_synthesize_refuses_binary_and_endless_labels(work: Path, tmp_path: Path) -> None:
    m = str(work / "m")
    binary = tmp_path / "b.lab"
    binary.write_bytes(b"0 100 pau\n\x7fELF\x02\x01\x01\x00\xff\xfe\x00")
    refused(run("synthesize", "--model", m, str(binary)), "b.lab:2", "not UTF-8")
    for text in ("0 1e30 pau\n", "0 1000000000000000 pau\n"):
        lab = tmp_path / "long.lab"
        lab.write_text(text)
        refused(run("synthesize", "--model", m, str(lab)), "long.lab:1", "120 s")
    lab = tmp_path / "u.lab"
    lab.write_text(LABEL)
    refused(run("synthesize", "--model", m, str(lab), "--max-duration", "0.5"), "0.5 s")
    refused(run("synthesize", "--model", m, str(lab), "--max-duration", "nan"), "--max-duration")


def test_library_errors_are_exit_2_with_their_fields(work: Path, tmp_path: Path) -> None:
    lab = tmp_path / "u.lab"
    lab.write_text(LABEL)
    refused(run("synthesize", "--model", str(work / "m"), str(lab), "-s", "nope"), "unknown system")
    refused(run("synthesize", "--model", str(tmp_path / "none"), str(lab)), "error:", "manifest")
    (tmp_path / "bad.lab").write_text("0 100 pau\n300 200 m\n")
    refused(run("synthesize", "--model", str(work / "m"), str(tmp_path / "bad.lab")), "bad.lab:2")


# ------------------------------------------------------------------------------------------- import-mocap


@pytest.fixture
def mocap_inputs(tmp_path: Path) -> Path:
    pytest.importorskip("c3d")
    from mocap_support import write_mocap_inputs

    return write_mocap_inputs(tmp_path)


@pytest.mark.filterwarnings("ignore:No analog data found")
def test_import_mocap_validates_options_and_leaves_no_out(mocap_inputs: Path, tmp_path: Path) -> None:
    out = tmp_path / "c"
    base = ["clone", "import-mocap", str(mocap_inputs), "--out", str(out)]
    regions = ["--regions", str(tmp_path / "regions.json")]
    refused(run(*base, "--regions", str(tmp_path / "none.json")), "none.json")
    (tmp_path / "bad.json").write_text('{\n  "chin": [\n')
    refused(run(*base, "--regions", str(tmp_path / "bad.json")), "bad.json:3", "JSON")
    refused(run(*base, *regions, "--spec", str(tmp_path / "bad.json")), "bad.json:3")
    (tmp_path / "list.json").write_text("[1, 2]")
    refused(run(*base, "--regions", str(tmp_path / "list.json")), "regions")
    refused(run(*base, *regions, "--spec", str(tmp_path / "list.json")), "spec/0")
    for rate in ("0", "nan", "-5"):
        refused(run(*base, *regions, "--rate", rate), "rate")
    refused(run(*base, *regions, "--phone-set", "klingon"), "phone_set", "klingon")
    refused(run(*base, *regions, "--test", "nope"), "test", "nope")
    refused(run(*base, *regions, "--test", "u0", "--test", "u1"), "every utterance is held out")
    assert not out.exists()
    refused(run("clone", "import-mocap", str(mocap_inputs), "--out", str(mocap_inputs), *regions), "input")
    assert sorted(p.name for p in mocap_inputs.iterdir()) == ["u0.c3d", "u0.lab", "u1.c3d", "u1.lab"]
    r = run(*base, *regions, "--test", "u1")
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["held_out"] is not None


# ------------------------------------------------------------------------------------------------ record


def test_record_validates_options_before_festival(tmp_path: Path) -> None:
    pytest.importorskip("lipsync.clone.record")
    out = tmp_path / "rec"
    for args, field in ((["--sentences", "0"], "sentences"), (["--sentences", "-3"], "sentences"),
                        (["--pool", "0"], "pool"), (["--jobs", "0"], "jobs"),
                        (["--test-out", str(out)], "--test-out")):
        refused(run("clone", "record", "--out", str(out), *args), field)
    assert not out.exists() and not (tmp_path / "rec-test").exists()
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "thesis.txt").write_text("x")
    refused(run("clone", "record", "--out", str(tmp_path / "mine")), "not a corpus")


def test_record_check_options_lists_every_fault(tmp_path: Path) -> None:
    from lipsync.clone.record import check_options
    from lipsync.errors import InvalidInput

    with pytest.raises(InvalidInput) as info:
        check_options(1, 0, 0, tmp_path / "a", tmp_path / "a")
    assert [e.field for e in info.value.errors] == ["sentences", "pool", "jobs", "test_out"]
    check_options(2, 1, 2, tmp_path / "a")


# ----------------------------------------------------------------------------------------------- render


def test_render_refuses_before_opening_the_writer(work: Path, tmp_path: Path) -> None:
    lab = tmp_path / "u.lab"
    lab.write_text(LABEL)
    out = tmp_path / "u.mp4"
    m = ["--model", str(work / "m")]
    refused(run("render", str(lab), "-o", str(out), *m, "--preset", "bogus"), "--preset", "ultrafast")
    r = run("render", str(lab), "-o", str(out), *m)
    refused(r, "no shape or appearance model")
    assert "No frames have been written" not in r.output
    (tmp_path / "long.lab").write_text("0 1e30 pau\n")
    refused(run("render", str(tmp_path / "long.lab"), "-o", str(out), *m), "120 s")
    refused(run("render", str(lab), "-o", str(tmp_path / "no" / "u.mp4"), *m), "no folder")
    refused(run("render", "/bin/ls", "-o", str(out), *m), "not UTF-8")
    (tmp_path / "bad.TextGrid").write_text("nonsense")
    refused(run("render", str(tmp_path / "bad.TextGrid"), "--format", "textgrid", "-o", str(out), *m),
            "bad.TextGrid")
    assert not out.exists()


def test_rendered_mp4_honours_the_umask(tmp_path: Path, umask022: None) -> None:
    from service_support import build_tiny_clone

    clone = build_tiny_clone(tmp_path / "tiny", n_utterances=12)
    assert _mode(clone) == 0o755
    lab = tmp_path / "u.lab"
    lab.write_text(LABEL)
    out = tmp_path / "u.mp4"
    r = run("render", str(lab), "--model", str(clone), "--phone-set", "internal", "--size", "256",
            "--fps", "25", "-o", str(out))
    assert r.exit_code == 0, r.output
    assert _mode(out) == 0o644


def test_train_refuses_to_drop_a_full_clones_other_components(tmp_path: Path) -> None:
    """`lipsync train` writes a control-only clone: over a full clone it deleted shape, appearance
    and rigs."""
    import shutil

    src = Path(__file__).resolve().parents[2] / "models" / "jd3"
    if not (src / "manifest.json").is_file():
        pytest.skip("models/jd3 is not in this checkout")
    full = tmp_path / "full"
    shutil.copytree(src, full)
    before = sorted(p.name for p in full.iterdir())
    corpus = tmp_path / "c"
    write_corpus(corpus, make_corpus(6, 0.06, seed=2))
    refused(_train(corpus, full), "full clone", "clone build")
    assert sorted(p.name for p in full.iterdir()) == before


def test_synthesize_never_writes_into_a_corpus(work: Path, tmp_path: Path) -> None:
    """The default gesture file of an output next to a corpus's labels is the corpus's own reference
    (<id>.gestures.lab): writing there overwrote it."""
    import shutil

    corpus = tmp_path / "c"
    shutil.copytree(work / "test", corpus)
    lab = sorted(corpus.glob("*.lab"))[0]
    before = {p.name: p.read_bytes() for p in corpus.iterdir()}
    refused(run("synthesize", "--model", str(work / "m"), str(lab), "-o", str(lab.with_suffix(".csv"))),
            "corpus directory")
    assert {p.name: p.read_bytes() for p in corpus.iterdir()} == before


def test_hidden_directories_are_no_speakers(tmp_path: Path) -> None:
    from lipsync.core import discover_clones

    for name in ("jd3", ".jd3.old-x1y2"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "manifest.json").write_text("{}")
    assert list(discover_clones(tmp_path)) == ["jd3"]
