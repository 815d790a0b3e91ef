"""Importing pyrender without the two dependencies a headless renderer never runs at import time.

``import pyrender`` imports trimesh whole (its ``mesh``, ``scene`` and ``node`` modules do) and its
pyglet viewer (``pyrender/__init__`` imports ``Viewer``). On the 2-core host of 2026-12-25 that was
1.0 of pyrender's 1.6 s import: trimesh's package ``__init__`` pulls scipy.spatial, networkx's
algorithms and trimesh's mesh creation, and pyglet its window system, none of which drawing a clone
calls. pyrender itself needs only ``trimesh.transformations`` (numpy only) while it imports, and the
viewer never in a headless process. That second is on the critical path of every one-shot
``lipsync render`` / ``say`` and of a render worker's readiness.

:func:`defer_heavy_imports` (call it before ``import pyrender``) puts two stand-ins in
``sys.modules``:

- ``trimesh``: a package object whose ``__init__`` has not run yet. Its submodules import as usual
  (the import system needs only its ``__path__``); the first attribute it lacks (``trimesh.Trimesh``,
  ``trimesh.bounds``, ...) runs the real ``__init__`` into the same object, once, under a lock. So
  ``import trimesh`` elsewhere in the process still gets all of trimesh, a little later.
- ``pyrender.viewer``: a module whose ``Viewer`` imports the real viewer when first constructed.

Both are skipped where the real module is already imported. Tests:
``tests/render/test_lazy_imports.py``.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import threading
import types
from typing import Any

_LOCK = threading.RLock()


class _DeferredPackage(types.ModuleType):
    """A package whose ``__init__`` runs at the first attribute it lacks (module docstring)."""

    def __getattr__(self, name: str) -> Any:
        with _LOCK:
            # Re-entrant: a lookup made by the package's own __init__ while it runs finds the
            # flag set and gets the plain AttributeError of a partly initialised module.
            if not self.__dict__.get("_lipsync_loading"):
                self.__dict__["_lipsync_loading"] = True
                spec = self.__spec__
                assert spec is not None and spec.loader is not None
                try:
                    spec.loader.exec_module(self)
                finally:  # a failed __init__ raises here, and the next lookup tries it again
                    del self.__dict__["_lipsync_loading"]
                object.__setattr__(self, "__class__", types.ModuleType)  # a plain module from now
        return types.ModuleType.__getattribute__(self, name)


def _defer_package(name: str) -> None:
    if name in sys.modules:
        return
    spec = importlib.util.find_spec(name)
    if spec is None or spec.loader is None or spec.submodule_search_locations is None:
        return  # not installed (pyrender's own import will say so) or not a package
    module = _DeferredPackage(name)
    module.__spec__ = spec
    module.__loader__ = spec.loader
    module.__file__ = spec.origin
    module.__path__ = list(spec.submodule_search_locations)
    module.__package__ = name
    sys.modules[name] = module


def _real_viewer() -> Any:
    with _LOCK:
        if getattr(sys.modules.get("pyrender.viewer"), "_lipsync_stand_in", False):
            del sys.modules["pyrender.viewer"]
        viewer = importlib.import_module("pyrender.viewer").Viewer
        pyrender = sys.modules.get("pyrender")
        if pyrender is not None:
            setattr(pyrender, "Viewer", viewer)  # noqa: B010 (not an attribute mypy knows)
        return viewer


class _Viewer:
    """Stands in for ``pyrender.Viewer``: constructing one imports the real viewer (and pyglet)."""

    def __new__(cls, *args: Any, **kwargs: Any) -> Any:
        return _real_viewer()(*args, **kwargs)


def defer_heavy_imports() -> None:
    """Install the stand-ins (module docstring); a no-op once pyrender is imported."""
    if "pyrender" in sys.modules:
        return
    _defer_package("trimesh")
    if "pyrender.viewer" not in sys.modules:
        viewer = types.ModuleType("pyrender.viewer", "stand-in: the real viewer loads on first use")
        viewer._lipsync_stand_in = True  # type: ignore[attr-defined]
        viewer.Viewer = _Viewer  # type: ignore[attr-defined]
        sys.modules["pyrender.viewer"] = viewer
