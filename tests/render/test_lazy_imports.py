"""pyrender imported without trimesh's package and pyglet (lipsync.render.lazy), and both still
there, whole, for whoever asks for them. Each case runs in a fresh interpreter: the stand-ins are
process-wide and only go in before the first ``import pyrender``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _run(code: str) -> dict[str, object]:
    env = {**os.environ, "PYOPENGL_PLATFORM": "osmesa",
           "PYTHONPATH": os.pathsep.join([str(ROOT / "service"), str(ROOT / "clients")])}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_pyrender_imports_without_trimesh_and_pyglet_and_both_load_on_use() -> None:
    got = _run(
        "import json, sys, threading\n"
        "from lipsync.render.gl import import_pyrender\n"
        "pr = import_pyrender()\n"
        "before = {m: m in sys.modules for m in ('trimesh.base', 'scipy.spatial', 'pyglet')}\n"
        "import trimesh\n"
        "classes = []\n"
        "ts = [threading.Thread(target=lambda: classes.append(trimesh.Trimesh)) for _ in range(4)]\n"
        "[t.start() for t in ts]; [t.join() for t in ts]\n"
        "box = trimesh.creation.box()\n"
        "from lipsync.render.lazy import _real_viewer\n"
        "viewer = _real_viewer()\n"
        "print(json.dumps({'before': before, 'classes': sorted({c.__module__ for c in classes}),\n"
        "                  'faces': len(box.faces), 'module': type(trimesh).__name__,\n"
        "                  'viewer': viewer.__module__, 'exported': pr.Viewer is viewer,\n"
        "                  'scene': type(pr.Scene()).__name__}))\n")
    assert got["before"] == {"trimesh.base": False, "scipy.spatial": False, "pyglet": False}
    # Four threads racing for the first attribute all get the real class, loaded once.
    assert got["classes"] == ["trimesh.base"] and got["faces"] == 12 and got["module"] == "module"
    assert got["viewer"] == "pyrender.viewer" and got["exported"] is True and got["scene"] == "Scene"


def test_an_already_imported_trimesh_is_left_alone() -> None:
    got = _run(
        "import json, sys, trimesh\n"
        "real = sys.modules['trimesh']\n"
        "from lipsync.render.gl import import_pyrender\n"
        "pr = import_pyrender()\n"
        "print(json.dumps({'same': sys.modules['trimesh'] is real,\n"
        "                  'stand_in': type(real).__name__ != 'module'}))\n")
    assert got == {"same": True, "stand_in": False}


def test_a_package_whose_init_fails_says_so_at_each_use(tmp_path: Path) -> None:
    pkg = tmp_path / "brokenpkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("raise ImportError('broken on purpose')\n")
    (pkg / "part.py").write_text("VALUE = 7\n")
    got = _run(
        "import json, sys\n"
        f"sys.path.insert(0, {str(tmp_path)!r})\n"
        "from lipsync.render.lazy import _defer_package\n"
        "_defer_package('brokenpkg')\n"
        "import brokenpkg.part\n"
        "errors = []\n"
        "for _ in range(2):\n"
        "    try:\n"
        "        brokenpkg.anything\n"
        "    except ImportError as exc:\n"
        "        errors.append(str(exc))\n"
        "print(json.dumps({'part': brokenpkg.part.VALUE, 'errors': errors}))\n")
    assert got == {"part": 7, "errors": ["broken on purpose"] * 2}
