"""What keeps `lipsync render` / `lipsync say` start-up short (benchmarks/cli_startup.py measures it):
the HMM systems synthesized by the NumPy reference (no numba import, no compilation) with the same
trajectories as the service's compiled kernels, and none of the slow imports a render does not need
(numba, scipy.signal) on the command's path."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from lipsync.cli.render import _synthesize, default_model
from lipsync.segments import Segment

ROOT = Path(__file__).resolve().parents[2]
SEGS = [Segment("pau", 0.0, 0.2), Segment("m", 0.2, 0.28), Segment("aa", 0.28, 0.45),
        Segment("s", 0.45, 0.6), Segment("iy", 0.6, 0.8), Segment("pau", 0.8, 1.0)]


def _python(code: str, **env: str) -> subprocess.CompletedProcess[str]:
    """``code`` run by a fresh interpreter on this checkout's sources, with ``env`` added."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "service"), str(ROOT / "clients")]),
           **env}
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def control():  # type: ignore[no-untyped-def]
    from lipsync.clone import load_clone

    model = default_model()
    if not (model / "manifest.json").is_file():
        pytest.skip("models/jd3 is not built here")
    return load_clone(model).control


@pytest.mark.parametrize("system", ["hmm", "phmm", "conc"])
def test_the_cli_synthesis_equals_the_service_synthesis(control, system: str) -> None:  # type: ignore[no-untyped-def]
    if system not in control.systems:
        pytest.skip(f"the default clone has no {system}")
    got, want = _synthesize(control, SEGS, system), control.synthesize(SEGS, system)
    assert got.frames.shape == want.frames.shape and len(got.frames) == 50
    np.testing.assert_allclose(got.frames, want.frames, rtol=0, atol=1e-9)
    if system != "conc":  # CONC's units carry the gestural boundaries of their source sentences
        assert [g.phone for g in got.gestures] == [g.phone for g in want.gestures]
        np.testing.assert_allclose([(g.start, g.end) for g in got.gestures],
                                   [(g.start, g.end) for g in want.gestures], rtol=0, atol=1e-9)
    assert got.system == system


def test_an_unknown_system_is_refused_by_the_model(control) -> None:  # type: ignore[no-untyped-def]
    from lipsync.errors import InvalidInput

    with pytest.raises(InvalidInput, match="unknown system"):
        _synthesize(control, SEGS, "phmm_iter99")


#: Modules a render never runs, with their import time on the 2-core host (2026-12-25): numba (and
#: its compilation), scipy.signal 0.7 s, scipy.ndimage 0.16 s (the baselines' smoothing), trimesh's
#: package (scipy.spatial and more, 0.7 s) and pyglet (pyrender's viewer, 0.3 s): lipsync.render.lazy.
SLOW = ("numba", "scipy.signal", "scipy.ndimage", "scipy.spatial", "trimesh.base", "pyglet")


def test_the_render_path_imports_nothing_slow() -> None:
    if not (default_model() / "manifest.json").is_file():
        pytest.skip("models/jd3 is not built here")
    code = (
        "import sys\n"
        "from lipsync.cli.render import _synthesize, default_model\n"
        "from lipsync.clone import load_clone\n"
        "from lipsync.segments import Segment\n"
        "import lipsync.render, lipsync.render.gl\n"
        "lipsync.render.gl.import_pyrender()\n"
        "c = load_clone(default_model())\n"
        "segs = [Segment('pau', 0, .2), Segment('m', .2, .3), Segment('pau', .3, .5)]\n"
        "_synthesize(c.control, segs, 'phmm')\n"
        f"print(' '.join(m for m in {SLOW!r} if m in sys.modules))\n"
    )
    out = _python(code)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "", f"imported on the CLI's render path: {out.stdout.strip()}"


def test_the_numba_cache_is_seeded_only_when_empty(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from lipsync.cli.serve import seed_numba_cache

    seed, cache = tmp_path / "seed", tmp_path / "cache"
    (seed / "sub").mkdir(parents=True)
    (seed / "sub" / "k.nbi").write_bytes(b"index")
    monkeypatch.delenv("LIPSYNC_NUMBA_SEED", raising=False)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(cache))
    assert seed_numba_cache() is False and not cache.exists()
    monkeypatch.setenv("LIPSYNC_NUMBA_SEED", str(seed))
    assert seed_numba_cache() is True and (cache / "sub" / "k.nbi").read_bytes() == b"index"
    (cache / "sub" / "k.nbi").write_bytes(b"newer")
    assert seed_numba_cache() is False and (cache / "sub" / "k.nbi").read_bytes() == b"newer"


def test_phonology_loads_beside_the_listener_and_a_broken_one_is_said(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    from lipsync import phonology
    from lipsync.cli import serve

    frozen: list[int] = []
    monkeypatch.setattr(serve.gc, "freeze", lambda: frozen.append(1))
    serve.warm_phonology()
    assert phonology._references.cache_info().currsize == 1 and frozen == [1]

    def broken() -> None:
        raise RuntimeError("no features for 'a'")

    monkeypatch.setattr(phonology, "warm_up", broken)
    serve.warm_phonology()  # a thread's target: it says what failed and returns, it does not raise
    assert "PanPhon's tables did not load (RuntimeError: no features for 'a')" in capsys.readouterr().err
    assert frozen == [1]


@pytest.mark.parametrize("preset, status", [("ultrafast", 0), ("nope", 2)])
def test_a_finished_render_leaves_without_teardown_and_a_failed_one_with_it(
        tmp_path: Path, preset: str, status: int) -> None:
    """``lipsync render`` exits as soon as its MP4 is in place (lipsync.cli.main: 0.4-0.5 s of
    interpreter and GL teardown skipped), with its message and every frame written; a command that
    fails ends as usual. An ``atexit`` handler shows which way the process left."""
    from lipsync.labels import write_htk
    from lipsync.render import probe
    from lipsync.segments import from_durations

    if not (default_model() / "manifest.json").is_file():
        pytest.skip("models/jd3 is not built here")
    lab, out = tmp_path / "u.lab", tmp_path / "u.mp4"
    lab.write_text(write_htk(from_durations([("pau", 0.2), ("m", 0.1), ("aa", 0.2), ("pau", 0.3)])))
    argv = ["lipsync", "render", str(lab), "-o", str(out), "--size", "256", "--fps", "25",
            "--preset", preset]
    code = ("import atexit, sys\n"
            "atexit.register(lambda: print('teardown ran'))\n"
            "from lipsync.cli import main\n"
            f"sys.argv = {argv!r}\n"
            "print('started', end=' ')\n"  # buffered: main() must flush it before leaving
            "main()\n")
    res = _python(code, PYTHONUNBUFFERED="")
    assert res.returncode == status, res.stderr[-2000:]
    if status == 0:
        assert res.stdout == "started ", res.stdout
        assert "wrote" in res.stderr and probe(out).frames == 20
    else:
        assert res.stdout == "started teardown ran\n" and "preset" in res.stderr and not out.exists()
