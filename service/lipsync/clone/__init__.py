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

import numpy as np

from ..bundle import check_bundle, read_manifest, write_bundle
from ..errors import CloneError, FieldError
from .checks import array_faults, manifest_faults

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


def _inspect(root: Path, verify: bool) -> tuple[list[FieldError], dict[str, Any], dict[str, dict[str, Any]]]:
    """Every fault found without building a component, with the manifest and the arrays (stem ->
    name -> array; empty when the files could not be read). ``verify`` adds the bundle's checksum,
    shape and dtype checks (:func:`lipsync.bundle.check_bundle`)."""
    try:
        manifest = read_manifest(root)
    except CloneError as exc:
        return list(exc.errors) or [FieldError(str(root / "manifest.json"), exc.detail)], {}, {}
    faults, files_sound = manifest_faults(manifest)
    if not files_sound:  # check_bundle and the loader walk that table: nothing more can be checked
        return faults, manifest, {}
    if verify:
        seen = {f.field for f in faults}
        bundle = [f for f in check_bundle(root) if f.field not in seen]
        if bundle:
            return faults + bundle, manifest, {}
    arrays: dict[str, dict[str, Any]] = {}
    for fname in manifest["files"]:
        try:
            with np.load(root / fname, allow_pickle=False) as npz:
                arrays[Path(fname).stem] = {k: npz[k] for k in npz.files}
        except (OSError, ValueError, EOFError) as exc:
            faults.append(FieldError(fname, f"cannot be read as npz without pickle: {exc}"))
    if len(arrays) == len(manifest["files"]):
        faults += array_faults(manifest, arrays)
    return faults, manifest, arrays


def _build(root: Path, manifest: dict[str, Any], arrays: dict[str, dict[str, Any]]) -> Clone:
    """The clone from a manifest and arrays that passed :func:`_inspect`."""
    comps: dict[str, Any] = {}
    for name in COMPONENTS:
        if name not in manifest:
            continue
        cls = _component_class(name)  # outside the try: a broken install is not a broken clone
        try:
            comps[name] = cls.from_bundle(manifest[name], arrays.get(name, {}))
        except Exception as exc:  # whatever a component finds wrong is a fault of this clone
            reason = f"missing {exc}" if isinstance(exc, KeyError) else str(exc)
            raise CloneError(
                f"{root}: the {name} component cannot be built: {reason}", [FieldError(f"{name}.npz", reason)]
            ) from exc
    meta = {k: v for k, v in manifest.items() if k not in COMPONENTS and k != "files"}
    return Clone(meta=meta, path=root, **comps)


def check_clone(directory: str | os.PathLike[str]) -> list[FieldError]:
    """Every fault of the clone at ``directory``: the manifest's fields and types, bundle faults
    (checksums, shapes, dtypes, missing files), what each component and system needs of its arrays
    (:mod:`lipsync.clone.checks`), then faults found when building each component. Empty when sound;
    never raises on a malformed clone."""
    root = Path(directory)
    faults, manifest, arrays = _inspect(root, verify=True)
    if faults:
        return faults
    try:
        _build(root, manifest, arrays)
    except CloneError as exc:
        return list(exc.errors) or [FieldError(str(root), exc.detail)]
    return []


def load_clone(directory: str | os.PathLike[str], verify: bool = True) -> Clone:
    """Load a clone; any fault of :func:`check_clone` raises one :class:`CloneError` listing them all.
    ``verify=False`` skips only the checksums and the manifest's shape and dtype tables (for a clone
    that has just passed :func:`check_clone`); the semantic checks always run."""
    root = Path(directory)
    faults, manifest, arrays = _inspect(root, verify)
    if faults:
        raise CloneError(f"{root}: the clone fails its check ({len(faults)} fault(s))", faults)
    return _build(root, manifest, arrays)
