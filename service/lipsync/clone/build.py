"""``lipsync clone build``: a corpus (with its shape model) -> a clone bundle.

Components: the shape model fitted at recording time (``<corpus>/shape_model``), the control model
trained here (:func:`lipsync.control.train`, PHMM and the other systems), the appearance model
(:func:`lipsync.appearance.speaker.build_default_appearance`) and rig maps
(:func:`lipsync.rigs.fit_rig_maps`) where those modules exist.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from . import Clone, save_clone


def load_shape_model(corpus_dir: str | os.PathLike[str]) -> Any:
    """The shape model stored with a corpus (``<corpus>/shape_model``, a bundle)."""
    from ..bundle import read_bundle
    from ..shape.model import ShapeModel

    manifest, files = read_bundle(Path(corpus_dir) / "shape_model")
    return ShapeModel.from_bundle(manifest["shape"], files["shape"])


def allophone_samples(corpus: Any, max_samples: int = 600) -> np.ndarray:
    """One parameter vector (K,) per phone occurrence, at the middle of its segment; at most
    ``max_samples`` of them, evenly spaced over the corpus. Returns (N, K)."""
    rows = []
    for u in corpus.utterances:
        for s in u.segments:
            k = min(len(u.frames) - 1, int(round(0.5 * (s.start + s.end) * corpus.frame_rate)))
            rows.append(u.frames[k])
    arr = np.asarray(rows)
    if len(arr) > max_samples:
        arr = arr[np.linspace(0, len(arr) - 1, max_samples).round().astype(int)]
    return arr


def choose_training(corpus: Any, config: Any, select: str, folds: int, progress: bool
                    ) -> tuple[dict[str, Any] | None, Any]:
    """``(selection report or None, training config)``: with ``select == "auto"`` the config that
    :func:`lipsync.control.select.select_training` chose on ``corpus``; else ``config`` unchanged."""
    if select == "none":
        return None, config
    if select != "auto":
        from ..errors import FieldError, InvalidInput

        raise InvalidInput(f"unknown selection {select!r}", [FieldError("select", "auto or none")])
    from ..control.select import apply_selection, select_training

    if not 2 <= folds <= len(corpus.utterances):
        from ..errors import FieldError, InvalidInput

        raise InvalidInput(f"{folds} folds for {len(corpus.utterances)} utterances",
                           [FieldError("folds", f"need 2 <= folds <= {len(corpus.utterances)} (the training "
                                                "utterances)")])
    selection = select_training(corpus, config, k=folds, progress=progress)
    return selection, apply_selection(config, selection)


def pick_default_system(systems: list[str], selection: dict[str, Any] | None, override: str | None) -> str:
    """The clone's default system: ``override``, else the cross-validated winner, else ``phmm`` (else
    the first system); an ``override`` the clone does not have raises ``InvalidInput``."""
    from ..errors import FieldError, InvalidInput

    if override:
        if override not in systems:
            raise InvalidInput(f"default system {override!r} is not trained",
                               [FieldError("default_system", f"choose from {systems}")])
        return override
    if selection is not None and selection.get("default_system") in systems:
        return str(selection["default_system"])
    return "phmm" if "phmm" in systems else systems[0]


def build_clone(
    corpus_dir: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    name: str = "jd3",
    appearance: bool = True,
    rigs: bool = True,
    iterations: int = 4,
    tolerance_frames: float = 0.0,
    min_context_count: int = 10,
    progress: bool = True,
    select: str = "none",
    folds: int = 5,
    default_system: str | None = None,
) -> Path:
    """Train and write the clone at ``out`` (atomically, :func:`lipsync.clone.save_clone`).

    ``select="auto"``: the phasing settings and iterations, and the default system, chosen by
    ``folds``-fold cross-validation on the training sentences (:func:`lipsync.control.select.
    select_training`; ``iterations`` is then the most tried); the choice is recorded in the manifest
    (``report.selection``). ``default_system`` overrides the chosen default (else ``phmm``)."""
    from ..control import TrainConfig, train
    from ..corpus import load_corpus

    root = Path(corpus_dir)
    corpus = load_corpus(root)
    shape = load_shape_model(root)
    if list(shape.parameters) != list(corpus.parameters):
        raise ValueError(
            f"corpus parameters {corpus.parameters} differ from the shape model's {shape.parameters}"
        )
    # tolerance 0: every phasing iteration runs, so the report can show each one (they converge
    # within one or two, as in the paper's Figure 9).
    config = TrainConfig(n_iterations=iterations, tolerance_frames=tolerance_frames,
                         min_context_count=min_context_count)
    selection, config = choose_training(corpus, config, select, folds, progress)
    control = train(corpus, config, progress=progress)
    default = pick_default_system(control.systems, selection, default_system)
    app = None
    if appearance:
        from ..appearance.speaker import build_default_appearance

        app = build_default_appearance(shape, allophone_samples(corpus))
    rig = None
    if rigs:
        try:
            from ..rigs import fit_rig_maps
        except ImportError:
            rig = None
        else:
            rig = fit_rig_maps(shape)
    recording: dict[str, Any] = {}
    if (root / "recording.json").is_file():
        recording = json.loads((root / "recording.json").read_text())
    meta = {
        "name": name,
        "frame_rate": float(corpus.frame_rate),
        "parameters": list(corpus.parameters),
        "units": dict(corpus.units),
        "ranges": shape.ranges,
        "phone_set": "internal",
        "source": recording.get("speaker", corpus.name),
        "default_system": default,
        "report": {
            "corpus": corpus.name,
            "train_utterances": len(corpus.utterances),
            "min_context_count": min_context_count,
            "selection": selection,
            "shape_model": {
                k: recording.get("shape_model", {}).get(k) for k in ("variance_explained_total", "held_out")
            },
        },
    }
    return save_clone(out, Clone(meta=meta, control=control, shape=shape, appearance=app, rigs=rig))
