"""Finding the clones a server serves: a models directory that is one clone, or whose
sub-directories are clones, each checked (``lipsync clone check``) before any is loaded."""

from __future__ import annotations

from pathlib import Path

from ..errors import CloneError, FieldError
from . import Clone, check_clone, load_clone


def discover_clones(models: Path) -> dict[str, Path]:
    """Speaker id (directory name) -> clone directory: ``models`` itself when it is a clone, else its
    sub-directories holding a ``manifest.json``."""
    if (models / "manifest.json").is_file():
        return {models.name: models}
    if not models.is_dir():
        raise CloneError(f"{models}: no such models directory", [FieldError(str(models), "not a directory")])
    # hidden directories are no speakers: an interrupted replace leaves a ".<name>.old-*" behind
    found = {p.name: p for p in sorted(models.iterdir())
             if not p.name.startswith(".") and (p / "manifest.json").is_file()}
    if not found:
        raise CloneError(
            f"{models}: no clone (no */manifest.json)", [FieldError(str(models), "no clone found")]
        )
    return found


def load_checked_clones(models: Path) -> dict[str, Clone]:
    """Every clone under ``models``, refusing (one :class:`CloneError` listing all faults) any that
    fails ``lipsync clone check``."""
    dirs = discover_clones(models)
    faults: list[FieldError] = []
    for sid, path in dirs.items():
        faults += [FieldError(f"{sid}/{f.field}", f.reason, f.line) for f in check_clone(path)]
    if faults:
        raise CloneError(f"{models}: {len(faults)} fault(s) in the clones; refusing to serve them", faults)
    return {sid: load_clone(path, verify=False) for sid, path in dirs.items()}

