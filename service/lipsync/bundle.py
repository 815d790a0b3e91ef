"""Trained models are data: a directory with ``manifest.json`` and ``.npz`` array files.

Layout (format ``lipsync-clone/1``)::

    manifest.json        {"format": "lipsync-clone/1", ..., "files": {"control.npz": {
                            "sha256": hex, "arrays": {"means": {"shape": [..], "dtype": "float32"}, ...}}}}
    control.npz          np.savez arrays, loaded with allow_pickle=False
    shape.npz, appearance.npz, rigs.npz, ...

Each model component (control, shape, appearance, rigs) contributes a top-level manifest section and
one ``.npz`` file; this module only knows about files, checksums, shapes and dtypes. Writing is atomic:
the bundle is built in a sibling temporary directory and renamed into place, so a crash never leaves a
half-written clone. Only a bundle (or an empty directory) is ever replaced, and the files that are not
part of the old bundle (a report, figures) are kept. Directories and files are created like any other
(``0777`` / ``0666`` less the umask), so a service running as another user can read a fresh clone.
"""

from __future__ import annotations

import hashlib
import json
import os
import secrets
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .errors import CloneError, FieldError, InvalidInput

FORMAT = "lipsync-clone/1"
MANIFEST = "manifest.json"

Arrays = Mapping[str, np.ndarray]


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def umask() -> int:
    """This process's umask, read without setting it where Linux tells it (``/proc/self/status``;
    setting and restoring it would race with threads creating files)."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    old = os.umask(0o022)
    os.umask(old)
    return old


def new_file_mode() -> int:
    """The mode ``open`` gives a new file (0666 less the umask): for files written through
    ``tempfile.mkstemp``, which makes them 0600."""
    return 0o666 & ~umask()


def target_fault(directory: str | os.PathLike[str]) -> str | None:
    """Why a bundle must not be written at ``directory`` (a sentence), or None when it may: the path
    must end in a name (not ``.``, ``..`` or ``/``), must not be a file, must be absent, an empty
    directory or a bundle (a ``manifest.json`` of :data:`FORMAT`: anything else would be deleted by
    the replacement), and its nearest existing parent must be a directory this process can write."""
    target = Path(directory)
    if target.name in ("", ".", ".."):
        return f"{str(target)!r} names no directory of its own (give a path ending in the bundle's name)"
    if target.exists() and not target.is_dir():
        return f"{target} is a file, not a bundle directory"
    if target.is_dir():
        try:
            empty = next(target.iterdir(), None) is None
        except OSError as exc:
            return f"{target} cannot be listed: {exc.strerror or exc}"
        if not empty and _format_of(target) != FORMAT:
            return (f"{target} exists and is not a {FORMAT} bundle (no manifest.json of that format): "
                    "replacing it would delete its files")
    ancestor = target.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        return f"{ancestor} is a file, so {target} cannot be created"
    if not os.access(ancestor, os.W_OK | os.X_OK):
        return f"{ancestor} is not writable"
    return None


def _format_of(directory: Path) -> object:
    try:
        manifest = json.loads((directory / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return manifest.get("format") if isinstance(manifest, dict) else None


def _sibling_dir(target: Path, tag: str) -> Path:
    """A new empty directory next to ``target``. ``os.mkdir`` rather than ``tempfile.mkdtemp``: the
    latter makes it 0700, which a rename would keep (a clone that only its builder could read)."""
    for _ in range(100):
        path = target.with_name(f".{target.name}.{tag}-{secrets.token_hex(4)}")
        try:
            os.mkdir(path)  # 0o777 & ~umask
        except FileExistsError:
            continue
        return path
    raise FileExistsError(f"no free temporary name next to {target}")


def write_bundle(
    directory: str | os.PathLike[str], manifest: Mapping[str, Any], files: Mapping[str, Arrays]
) -> Path:
    """Write ``manifest`` plus one ``<stem>.npz`` per entry of ``files`` (stem -> {name: array}).

    The ``format`` and ``files`` keys of the manifest are filled in here. An existing bundle (or
    empty directory) is replaced only once the new one is complete; the old directory's entries that
    its manifest does not list (REPORT.md, figures...) move into the new one. Anything else at
    ``directory`` (see :func:`target_fault`) raises :class:`InvalidInput` before anything is written.
    """
    target = Path(directory)
    fault = target_fault(target)
    if fault is not None:
        raise InvalidInput(f"refusing to write a bundle at {target}", [FieldError(str(target), fault)])
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = _sibling_dir(target, "new")
    try:
        entries: dict[str, Any] = {}
        for stem, arrays in files.items():
            for name, arr in arrays.items():
                if arr.dtype == object:
                    raise ValueError(f"{stem}/{name}: object arrays cannot be stored without pickle")
            fname = f"{stem}.npz"
            contiguous: dict[str, Any] = {k: np.ascontiguousarray(v) for k, v in arrays.items()}
            np.savez(tmp / fname, **contiguous)
            entries[fname] = {
                "sha256": sha256_file(tmp / fname),
                "arrays": {k: {"shape": list(v.shape), "dtype": str(v.dtype)} for k, v in arrays.items()},
            }
        full = {
            "format": FORMAT,
            **{k: v for k, v in manifest.items() if k not in ("format", "files")},
            "files": entries,
        }
        (tmp / MANIFEST).write_text(json.dumps(full, indent=2, sort_keys=False) + "\n")
        if target.exists():
            old_files = _listed_files(target)
            # A fresh name: a leftover of an interrupted write may still hold someone's extra files.
            old = _sibling_dir(target, "old")
            os.rmdir(old)
            target.rename(old)
            try:
                tmp.rename(target)
            except BaseException:
                old.rename(target)
                raise
            keep = {MANIFEST, *old_files, *entries}
            for entry in sorted(old.iterdir()):
                if entry.name not in keep:
                    entry.rename(target / entry.name)
            shutil.rmtree(old)
        else:
            tmp.rename(target)
    except BaseException:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
        raise
    return target


def _listed_files(directory: Path) -> set[str]:
    try:
        files = json.loads((directory / MANIFEST).read_text(encoding="utf-8")).get("files", {})
    except (OSError, ValueError, AttributeError):
        return set()
    return {str(f) for f in files} if isinstance(files, dict) else set()


def read_manifest(directory: str | os.PathLike[str]) -> dict[str, Any]:
    path = Path(directory) / MANIFEST
    if not path.is_file():
        raise CloneError(f"{path}: missing manifest", [FieldError(str(path), "file not found")])
    try:
        manifest = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        line = getattr(exc, "lineno", None)
        raise CloneError(f"{path}: not valid JSON", [FieldError(str(path), str(exc), line)]) from exc
    if not isinstance(manifest, dict):
        raise CloneError(
            f"{path}: the manifest must be a JSON object", [FieldError(str(path), "not an object")]
        )
    return manifest


def check_bundle(directory: str | os.PathLike[str]) -> list[FieldError]:
    """Every fault of a bundle: manifest, format, missing or extra files, checksums, array names,
    shapes and dtypes. An empty list means the bundle is sound."""
    root = Path(directory)
    try:
        manifest = read_manifest(root)
    except CloneError as exc:
        return list(exc.errors)
    faults: list[FieldError] = []
    if manifest.get("format") != FORMAT:
        faults.append(
            FieldError("manifest.json/format", f"expected {FORMAT!r}, got {manifest.get('format')!r}")
        )
    files = manifest.get("files")
    if not isinstance(files, dict) or not files:
        faults.append(FieldError("manifest.json/files", "no array files are listed"))
        return faults
    for fname, entry in files.items():
        path = root / fname
        if not path.is_file():
            faults.append(FieldError(fname, "file listed in the manifest is missing"))
            continue
        if sha256_file(path) != entry.get("sha256"):
            faults.append(FieldError(fname, "sha256 does not match the manifest (corrupted or edited)"))
            continue
        try:
            with np.load(path, allow_pickle=False) as npz:
                names = set(npz.files)
                for name, spec in entry.get("arrays", {}).items():
                    if name not in names:
                        faults.append(
                            FieldError(f"{fname}/{name}", "array listed in the manifest is missing")
                        )
                        continue
                    arr = npz[name]
                    if list(arr.shape) != list(spec.get("shape", [])):
                        faults.append(
                            FieldError(
                                f"{fname}/{name}",
                                f"shape {list(arr.shape)} differs from manifest {spec.get('shape')}",
                            )
                        )
                    if str(arr.dtype) != spec.get("dtype"):
                        faults.append(
                            FieldError(
                                f"{fname}/{name}",
                                f"dtype {arr.dtype} differs from manifest {spec.get('dtype')}",
                            )
                        )
                for extra in sorted(names - set(entry.get("arrays", {}))):
                    faults.append(FieldError(f"{fname}/{extra}", "array not listed in the manifest"))
        except (OSError, ValueError) as exc:
            faults.append(FieldError(fname, f"cannot be read as npz without pickle: {exc}"))
    return faults


def read_bundle(
    directory: str | os.PathLike[str], verify: bool = True
) -> tuple[dict[str, Any], dict[str, dict[str, np.ndarray]]]:
    """Load a bundle: (manifest, {stem: {name: array}}). With ``verify`` every fault of
    :func:`check_bundle` raises one :class:`CloneError` that lists them all."""
    root = Path(directory)
    if verify:
        faults = check_bundle(root)
        if faults:
            raise CloneError(f"{root}: the clone fails its check ({len(faults)} fault(s))", faults)
    manifest = read_manifest(root)
    out: dict[str, dict[str, np.ndarray]] = {}
    for fname in manifest.get("files", {}):
        with np.load(root / fname, allow_pickle=False) as npz:
            out[Path(fname).stem] = {k: npz[k] for k in npz.files}
    return manifest, out
