"""The shipped default clone (models/jd3) passes ``lipsync clone check``; broken copies fail it with
messages naming the file and the fault, and the service refuses to start on them."""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from lipsync.bundle import check_bundle, read_bundle, sha256_file
from lipsync.cli import app
from lipsync.clone import _build, check_clone, load_clone
from lipsync.clone.checks import array_faults, manifest_faults
from lipsync.core import LipsyncService
from lipsync.errors import CloneError
from lipsync.segments import Segment
from lipsync.settings import Settings
from typer.testing import CliRunner

JD3 = Path(os.environ.get("LIPSYNC_TEST_CLONE", Path(__file__).resolve().parents[2] / "models" / "jd3"))


@pytest.fixture()
def copy(tmp_path: Path) -> Path:
    dst = tmp_path / "jd3"
    shutil.copytree(JD3, dst)
    return dst


def _rewrite_npz(path: Path, change: dict[str, np.ndarray], *, update_manifest: bool, shapes: bool) -> None:
    """Replace arrays of one npz; optionally fix the manifest's checksum (and array shapes) so that
    only the deeper checks can catch the fault."""
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(change)
    np.savez(path, **arrays)
    if update_manifest:
        mpath = path.parent / "manifest.json"
        m = json.loads(mpath.read_text())
        entry = m["files"][path.name]
        entry["sha256"] = sha256_file(path)
        if shapes:
            for k, v in change.items():
                entry["arrays"][k] = {"shape": list(v.shape), "dtype": str(v.dtype)}
        mpath.write_text(json.dumps(m, indent=2))


def test_shipped_clone_passes_and_has_every_component() -> None:
    assert check_clone(JD3) == []
    clone = load_clone(JD3)
    assert clone.name == "jd3"
    assert clone.parameters == ["jaw1", "lips1", "lips2", "lips3", "jaw2", "lar1"]
    assert clone.shape is not None and clone.appearance is not None
    assert set(clone.meta["ranges"]) == set(clone.parameters)
    size = sum(p.stat().st_size for p in JD3.iterdir() if p.is_file())
    assert size < 20e6


def test_shipped_clone_speaks_an_english_sentence() -> None:
    from lipsync import tts

    clone = load_clone(JD3)
    if tts.available()["festival"]:
        segments = tts.festival("The poor earn less than it costs to survive.").segments
    else:
        segments = [
            Segment(p, 0.1 * i, 0.1 * (i + 1)) for i, p in enumerate(["pau", "m", "aa", "p", "uw", "pau"])
        ]
    syn = clone.control.synthesize(segments, system="phmm")
    t = round(segments[-1].end * clone.frame_rate)
    assert abs(syn.frames.shape[0] - t) <= 1 and syn.frames.shape[1] == 6
    assert np.all(np.isfinite(syn.frames))
    assert syn.frames.std(axis=0).min() > 0.05  # it moves
    verts = clone.shape.reconstruct(syn.frames)
    assert verts.shape == (len(syn.frames), clone.shape.n_vertices, 3)
    # the lips open and close: the inner-lip gap varies by more than a millimetre
    loop = clone.shape.mouth_opening
    gap = verts[:, loop[len(loop) // 4], 1] - verts[:, loop[3 * len(loop) // 4], 1]
    assert gap.max() - gap.min() > 1.0


def test_corrupted_array_fails_with_checksum_message(copy: Path) -> None:
    data = bytearray((copy / "shape.npz").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (copy / "shape.npz").write_bytes(bytes(data))
    faults = check_clone(copy)
    assert [f.field for f in faults] == ["shape.npz"]
    assert "sha256" in faults[0].reason


def test_missing_file_fails(copy: Path) -> None:
    (copy / "control.npz").unlink()
    faults = check_clone(copy)
    assert any(f.field == "control.npz" and "missing" in f.reason for f in faults)


def test_shape_differs_from_manifest(copy: Path) -> None:
    with np.load(copy / "shape.npz") as z:
        basis = z["basis"]
    _rewrite_npz(copy / "shape.npz", {"basis": basis[:, :-5]}, update_manifest=True, shapes=False)
    faults = check_clone(copy)
    assert any(f.field == "shape.npz/basis" and "differs from manifest" in f.reason for f in faults)


def test_inconsistent_arrays_fail_when_building_the_component(copy: Path) -> None:
    # A self-consistent bundle (checksums and shapes updated) whose shape model cannot be built:
    # the basis no longer matches the mean's vertex count.
    with np.load(copy / "shape.npz") as z:
        basis = z["basis"]
    _rewrite_npz(copy / "shape.npz", {"basis": basis[:, :-5]}, update_manifest=True, shapes=True)
    faults = check_clone(copy)
    assert len(faults) == 1 and faults[0].field == "shape.npz/basis"
    assert "V=840" in faults[0].reason  # the vertex count it must have, from the mean


def test_cli_check(copy: Path) -> None:
    runner = CliRunner()
    ok = runner.invoke(app, ["clone", "check", str(copy)])
    assert ok.exit_code == 0 and "ok" in ok.output
    (copy / "appearance.npz").unlink()
    bad = runner.invoke(app, ["clone", "check", str(copy)])
    assert bad.exit_code == 1
    assert "appearance.npz" in bad.output and "missing" in bad.output


# ---- semantic faults: a self-consistent bundle (checksums and array tables fixed up) that no system
# could serve. Each case: how to break the copy, the field that must be reported, a word of the reason.

Manifest = dict[str, Any]
Arrays = dict[str, np.ndarray]


def _edit_manifest(root: Path, change: Callable[[Manifest], None]) -> None:
    path = root / "manifest.json"
    m = json.loads(path.read_text())
    change(m)
    path.write_text(json.dumps(m, indent=1))


def _edit_arrays(root: Path, fname: str, change: Callable[[Arrays], None]) -> None:
    """Rewrite one npz through ``change`` and make the manifest describe it exactly (checksum, names,
    shapes, dtypes), as a careless tool or a hand edit would."""
    with np.load(root / fname, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    change(arrays)
    np.savez(root / fname, **arrays)

    def describe(m: Manifest) -> None:
        m["files"][fname] = {
            "sha256": sha256_file(root / fname),
            "arrays": {k: {"shape": list(v.shape), "dtype": str(v.dtype)} for k, v in arrays.items()},
        }

    _edit_manifest(root, describe)


def _set(key: str, value: Any, section: str | None = None) -> Callable[[Manifest], None]:
    def change(m: Manifest) -> None:
        (m if section is None else m[section])[key] = value

    return change


def _array(name: str, f: Callable[[np.ndarray], np.ndarray]) -> Callable[[Arrays], None]:
    def change(a: Arrays) -> None:
        a[name] = f(a[name])

    return change


def _drop(*names: str) -> Callable[[Arrays], None]:
    def change(a: Arrays) -> None:
        for n in names:
            del a[n]

    return change


def _nan_first(x: np.ndarray) -> np.ndarray:
    y = x.copy()
    y.flat[0] = np.nan
    return y


def _first_iteration_only(a: Arrays) -> None:
    for k in ("means", "variances", "dur_mean", "dur_var", "lags"):
        a[k] = a[k][:1]


def _files_entry(fname: str, value: Any) -> Callable[[Manifest], None]:
    def change(m: Manifest) -> None:
        m["files"][fname] = value

    return change


def _array_spec(value: Any) -> Callable[[Manifest], None]:
    def change(m: Manifest) -> None:
        m["files"]["control.npz"]["arrays"]["means"] = value

    return change


MANIFEST_CASES: dict[str, tuple[Callable[[Manifest], None], str, str]] = {
    "frame-rate-string": (_set("frame_rate", "fifty"), "manifest.json/frame_rate", "positive finite"),
    "frame-rate-negative": (_set("frame_rate", -50), "manifest.json/frame_rate", "positive finite"),
    "frame-rate-nan": (_set("frame_rate", float("nan")), "manifest.json/frame_rate", "positive finite"),
    "frame-rate-bool": (_set("frame_rate", True), "manifest.json/frame_rate", "positive finite"),
    "parameters-too-few": (_set("parameters", ["a"]), "manifest.json/control/parameters", "differ"),
    "parameters-renamed": (_set("parameters", list("abcdef")), "manifest.json/shape/parameters", "differ"),
    "parameters-repeated": (_set("parameters", ["jaw1"] * 6), "manifest.json/parameters", "unique"),
    "parameters-string": (_set("parameters", "jaw1"), "manifest.json/parameters", "list"),
    "parameters-missing": (lambda m: m.pop("parameters"), "manifest.json/parameters", "missing"),
    "name-number": (_set("name", 5), "manifest.json/name", "string"),
    "name-path": (_set("name", "../../etc"), "manifest.json/name", "path separators"),
    "phone-set": (_set("phone_set", "klingon"), "manifest.json/phone_set", "one of"),
    "ranges-string": (_set("ranges", "x"), "manifest.json/ranges", "low, high"),
    "ranges-reversed": (_set("ranges", {"jaw1": [2.0, -2.0]}), "manifest.json/ranges/jaw1", "low <= high"),
    "units-short-list": (_set("units", ["sd"]), "manifest.json/units", "per parameter"),
    "control-list": (_set("control", [1, 2]), "manifest.json/control", "object"),
    "control-missing": (lambda m: m.pop("control"), "manifest.json/control", "missing"),
    "files-string": (_set("files", "x"), "manifest.json/files", "checksums"),
    "file-entry-string": (_files_entry("shape.npz", "abc"), "manifest.json/files/shape.npz", "object"),
    "file-outside": (_files_entry("../../etc/passwd", {"sha256": "0", "arrays": {}}),
                     "manifest.json/files/../../etc/passwd", "plain .npz"),
    "array-spec-string": (_array_spec("x"), "manifest.json/files/control.npz/arrays/means", "shape"),
    "array-spec-shape": (_array_spec({"shape": "big", "dtype": "float64"}),
                         "manifest.json/files/control.npz/arrays/means", "shape"),
    "section-file-unlisted": (lambda m: m["files"].pop("rigs.npz"), "manifest.json/files", "rigs.npz"),
    "control-format": (_set("format", "lipsync-control/9", "control"), "manifest.json/control/format",
                       "unknown format"),
    "shape-format": (_set("format", "lipsync-shape/7", "shape"), "manifest.json/shape/format",
                     "unknown format"),
    "appearance-format": (_set("format", "x", "appearance"), "manifest.json/appearance/format",
                          "unknown format"),
    "rigs-format": (_set("format", "x", "rigs"), "manifest.json/rigs/format", "unknown format"),
    "control-frame-rate": (_set("frame_rate", 100.0, "control"), "manifest.json/control/frame_rate",
                           "differs"),
    "control-phones-repeated": (lambda m: m["control"]["phones"].append("aa"),
                                "manifest.json/control/phones", "unique"),
    "control-system-unknown": (lambda m: m["control"]["systems"].append("neural"),
                               "manifest.json/control/systems", "neural"),
    "control-states": (_set("n_states", 5, "control"), "manifest.json/control/n_states", "differs"),
    "control-report-string": (_set("report", "x", "control"), "manifest.json/control/report", "object"),
    "appearance-step": (_set("coefficient_step", 0, "appearance"),
                        "manifest.json/appearance/coefficient_step", "positive integer"),
    "shape-regions": (_set("regions", "lips", "shape"), "manifest.json/shape/regions", "list"),
    "rigs-reference": (_set("open_ref_mm", "x", "rigs"), "manifest.json/rigs/open_ref_mm", "positive"),
}

ARRAY_CASES: dict[str, tuple[str, Callable[[Arrays], None], str, str]] = {
    "means-all-nan": ("control.npz", _array("means", lambda x: np.full_like(x, np.nan)),
                      "control.npz/means", "non-finite"),
    "means-one-inf": ("control.npz", _array("means", lambda x: np.where(x == x.flat[0], np.inf, x)),
                      "control.npz/means", "non-finite"),
    "means-integers": ("control.npz", _array("means", lambda x: x.astype(np.int64)),
                       "control.npz/means", "floating-point"),
    "means-missing": ("control.npz", _drop("means"), "control.npz/means", "missing: needed by every system"),
    "means-one-parameter-short": ("control.npz", _array("means", lambda x: x[..., :-3]),
                                  "control.npz/means", "3D=18"),
    "variances-negative": ("control.npz", _array("variances", lambda x: -np.ones_like(x)),
                           "control.npz/variances", "positive"),
    "variances-nan": ("control.npz", _array("variances", _nan_first), "control.npz/variances", "non-finite"),
    "variances-zero": ("control.npz", _array("variances", lambda x: np.where(x == x.min(), 0.0, x)),
                       "control.npz/variances", "positive"),
    "duration-variance-zero": ("control.npz", _array("dur_var", np.zeros_like), "control.npz/dur_var",
                               "positive"),
    "lags-nan": ("control.npz", _array("lags", _nan_first), "control.npz/lags", "non-finite"),
    "store-missing": ("control.npz", _drop("store"), "control.npz/store", "conc and tda"),
    "store-nan": ("control.npz", _array("store", _nan_first), "control.npz/store", "non-finite"),
    "scale-nan": ("control.npz", _array("scale", _nan_first), "control.npz/scale", "non-finite"),
    "conc-units-missing": ("control.npz", _drop(*[f"conc_{k}" for k in ("a", "b", "prev", "next", "start",
                                                                          "join", "end", "lo", "hi",
                                                                          "utt_key", "left", "right")]),
                           "control.npz/conc_a", "system conc"),
    "conc-phone-out-of-range": ("control.npz", _array("conc_a", lambda x: x + 1000), "control.npz/conc_a",
                                "outside"),
    "tda-store-range": ("control.npz", _array("tda_hi", lambda x: x + 10**6), "control.npz/tda_hi",
                        "outside"),
    "tda-units-cut": ("control.npz", _array("tda_left", lambda x: x[:-1]), "control.npz/tda_left", "U_tda"),
    "baseline-sigma-missing": ("control.npz", _drop("base_sigma"), "control.npz/base_sigma", "baseline"),
    "phmm-iterations-missing": ("control.npz", _first_iteration_only, "control.npz/means", "PHMM iteration"),
    "shape-triangles": ("shape.npz", _array("triangles", lambda x: x * 0 - 1), "shape.npz/triangles",
                        "outside"),
    "shape-basis-nan": ("shape.npz", _array("basis", _nan_first), "shape.npz/basis", "non-finite"),
    "shape-region-missing": ("shape.npz", _drop("region_lips"), "shape.npz/region_lips", "region 'lips'"),
    "appearance-scale-zero": ("appearance.npz", _array("scale", np.zeros_like), "appearance.npz/scale",
                              "positive"),
    "appearance-mouth-mesh": ("appearance.npz", _array("mouth_loop", lambda x: x + 10**4),
                              "appearance.npz/mouth_loop", "V = 840"),
    "appearance-mean-missing": ("appearance.npz", _drop("mean"), "appearance.npz/mean", "appearance model"),
    "rigs-nan": ("rigs.npz", _array("arkit_matrix", _nan_first), "rigs.npz/arkit_matrix", "non-finite"),
}


def _assert_reported(faults: list[Any], field: str, word: str) -> None:
    hits = [f for f in faults if f.field == field]
    assert hits, f"{field} not among {[f.field for f in faults]}"
    assert any(word in f.reason for f in hits), [f.reason for f in hits]


def _assert_refused_everywhere(root: Path, field: str, word: str) -> None:
    """``check_clone``, ``load_clone`` and the service all refuse the clone, naming the field."""
    _assert_reported(check_clone(root), field, word)
    with pytest.raises(CloneError) as loading:
        load_clone(root)
    _assert_reported(list(loading.value.errors), field, word)
    with pytest.raises(CloneError) as starting:
        LipsyncService(Settings(models=root.parent, workers=0), start_renderer=False)
    # the service prefixes each field with the speaker id
    unprefixed = [type(f)(f.field.removeprefix(f"{root.name}/"), f.reason) for f in starting.value.errors]
    _assert_reported(unprefixed, field, word)


@pytest.mark.parametrize("case", sorted(MANIFEST_CASES))
def test_manifest_faults_are_reported_and_refused(copy: Path, case: str) -> None:
    change, field, word = MANIFEST_CASES[case]
    _edit_manifest(copy, change)
    _assert_refused_everywhere(copy, field, word)


@pytest.mark.parametrize("case", sorted(ARRAY_CASES))
def test_array_faults_are_reported_and_refused(copy: Path, case: str) -> None:
    fname, change, field, word = ARRAY_CASES[case]
    _edit_arrays(copy, fname, change)
    assert check_bundle(copy) == []  # only the semantic checks can catch it
    _assert_refused_everywhere(copy, field, word)


def test_cli_check_reports_a_malformed_manifest_without_a_traceback(copy: Path) -> None:
    _edit_manifest(copy, _files_entry("shape.npz", "abc"))
    _edit_manifest(copy, _set("control", [1, 2]))
    result = CliRunner().invoke(app, ["clone", "check", str(copy)])
    assert result.exit_code == 1 and isinstance(result.exception, SystemExit)
    assert "manifest.json/files/shape.npz" in result.output and "manifest.json/control" in result.output


@pytest.fixture(scope="module")
def jd3_loaded() -> tuple[Manifest, dict[str, Arrays]]:
    manifest, files = read_bundle(JD3)
    return manifest, files


WRONG_VALUES: list[Any] = [None, 7, -1.5, "x", True, [], [1], {}, {"a": 1}]


def _keys(manifest: Manifest) -> list[tuple[str | None, str]]:
    out: list[tuple[str | None, str]] = [(None, k) for k in manifest]
    for section in ("control", "shape", "appearance", "rigs"):
        out += [(section, k) for k in manifest[section]]
    return out


def test_any_wrong_type_anywhere_is_a_fault_or_harmless_never_a_crash(
    jd3_loaded: tuple[Manifest, dict[str, Arrays]],
) -> None:
    """Every manifest key of models/jd3, top level and in each section, set to each value of the wrong
    type: the checks report it, or the clone still builds; nothing escapes (no AttributeError,
    TypeError...), and nothing is left for the component constructors to find. The checks run in
    memory on arrays read once; _build is what load_clone builds with."""
    manifest, files = jd3_loaded
    assert manifest_faults(manifest) == ([], True) and array_faults(manifest, files) == []
    late = []
    unchecked = []
    for section, key in _keys(manifest):
        accepted = 0
        for value in WRONG_VALUES:
            m = json.loads(json.dumps(manifest))
            (m if section is None else m[section])[key] = value
            faults, files_sound = manifest_faults(m)
            if files_sound:
                faults += array_faults(m, files)
            if not faults:
                accepted += 1
                try:
                    _build(JD3, m, files)
                except CloneError:  # check_clone's last stage: still reported, but not by the checks
                    late.append(f"{section}/{key}={value!r}")
        if accepted == len(WRONG_VALUES):
            unchecked.append(f"{section}/{key}")
    assert not late, late
    # only free-form fields take anything (a summary, a description): every other key is checked
    assert sorted(unchecked) == ["None/report", "None/source", "appearance/storage", "shape/units"]
