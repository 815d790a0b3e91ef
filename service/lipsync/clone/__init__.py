"""A trained speaker clone: one bundle (:mod:`lipsync.bundle`) holding up to four components.

=============  ==========================================  ====================
component      class (``from_bundle`` / ``to_bundle``)      file
=============  ==========================================  ====================
control        :class:`lipsync.control.ControlModel`        ``control.npz``
shape          :class:`lipsync.shape.ShapeModel`            ``shape.npz``
appearance     :class:`lipsync.appearance.AppearanceModel`  ``appearance.npz``
rigs           :class:`lipsync.rigs.RigMaps`                ``rigs.npz``
=============  ==========================================  ====================

Only ``control`` is required (``lipsync train`` writes a control-only bundle). Each component class
offers ``to_bundle() -> (manifest_section: dict, arrays: dict[str, ndarray])`` and
``from_bundle(section: dict, arrays: dict[str, ndarray]) -> component``; its section is stored under
the manifest key of the same name.
"""

from __future__ import annotations

import importlib
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..bundle import check_bundle, read_bundle, write_bundle
from ..errors import CloneError, FieldError

#: component name -> "module:Class"; imported only when a clone has that component.
COMPONENTS: dict[str, str] = {
    "control": "lipsync.control:ControlModel",
    "shape": "lipsync.shape:ShapeModel",
    "appearance": "lipsync.appearance:AppearanceModel",
    "rigs": "lipsync.rigs:RigMaps",
}


def _component_class(name: str) -> Any:
    module, cls = COMPONENTS[name].split(":")
    return getattr(importlib.import_module(module), cls)


@dataclass
class Clone:
    """A loaded clone. ``meta`` is the manifest's speaker-level part: ``name``, ``frame_rate``,
    ``parameters``, ``units``, ``ranges``, ``phone_set``, ``report`` (summary), ...; ``path`` is
    where it was loaded from."""

    meta: dict[str, Any]
    control: Any
    shape: Any = None
    appearance: Any = None
    rigs: Any = None
    path: Path | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return str(self.meta.get("name", self.path.name if self.path else "clone"))

    @property
    def parameters(self) -> list[str]:
        return list(self.meta["parameters"])

    @property
    def frame_rate(self) -> float:
        return float(self.meta["frame_rate"])


def save_clone(directory: str | os.PathLike[str], clone: Clone) -> Path:
    """Write ``clone`` atomically as a bundle."""
    manifest: dict[str, Any] = dict(clone.meta)
    files: dict[str, dict[str, Any]] = {}
    for name in COMPONENTS:
        comp = getattr(clone, name)
        if comp is None:
            continue
        section, arrays = comp.to_bundle()
        manifest[name] = section
        files[name] = arrays
    return write_bundle(directory, manifest, files)


def check_clone(directory: str | os.PathLike[str]) -> list[FieldError]:
    """Every fault of the clone at ``directory``: bundle faults (manifest, checksums, shapes, dtypes,
    missing files), then faults found when building each component. Empty when sound."""
    faults = check_bundle(directory)
    if faults:
        return faults
    try:
        load_clone(directory, verify=False)
    except CloneError as exc:
        return list(exc.errors) or [FieldError(str(directory), exc.detail)]
    return []


def load_clone(directory: str | os.PathLike[str], verify: bool = True) -> Clone:
    """Load and (with ``verify``) check a clone; any fault raises :class:`CloneError`."""
    root = Path(directory)
    manifest, files = read_bundle(root, verify=verify)
    for key in ("name", "frame_rate", "parameters"):
        if key not in manifest:
            raise CloneError(
                f"{root}: manifest lacks {key!r}", [FieldError(f"manifest.json/{key}", "missing")]
            )
    if "control" not in manifest:
        raise CloneError(f"{root}: no control model", [FieldError("manifest.json/control", "missing")])
    comps: dict[str, Any] = {}
    for name in COMPONENTS:
        if name not in manifest:
            continue
        try:
            comps[name] = _component_class(name).from_bundle(manifest[name], files.get(name, {}))
        except (KeyError, ValueError, TypeError) as exc:
            raise CloneError(
                f"{root}: the {name} component cannot be built: {exc}", [FieldError(f"{name}.npz", str(exc))]
            ) from exc
    meta = {k: v for k, v in manifest.items() if k not in COMPONENTS and k != "files"}
    return Clone(meta=meta, path=root, **comps)
