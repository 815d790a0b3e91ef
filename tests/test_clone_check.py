"""The shipped default clone (models/jd3) passes ``lipsync clone check``; broken copies fail it with
messages naming the file and the fault."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from lipsync.bundle import sha256_file
from lipsync.cli import app
from lipsync.clone import check_clone, load_clone
from lipsync.segments import Segment
from typer.testing import CliRunner

JD3 = Path(os.environ.get("LIPSYNC_TEST_CLONE", Path(__file__).resolve().parents[1] / "models" / "jd3"))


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
    assert len(faults) == 1 and faults[0].field == "shape.npz"
    assert "basis" in faults[0].reason


def test_cli_check(copy: Path) -> None:
    runner = CliRunner()
    ok = runner.invoke(app, ["clone", "check", str(copy)])
    assert ok.exit_code == 0 and "ok" in ok.output
    (copy / "appearance.npz").unlink()
    bad = runner.invoke(app, ["clone", "check", str(copy)])
    assert bad.exit_code == 1
    assert "appearance.npz" in bad.output and "missing" in bad.output
