"""Helpers of the avatar-output tests (test_rigs, test_gltf, test_streaming): a test double of the
guided-PCA shape model on the default mesh, and a clone with control + shape + rigs components."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

PARAMS = ["jaw1", "lips1", "lips2", "lips3", "jaw2", "lar1"]


def linear_shape_model() -> Any:
    """A test double of the guided-PCA shape model on the default mesh: each component a
    hand-made displacement field with the paper's meaning (Bailly et al. 2009, section 3.2)."""
    from lipsync.shape.facemesh import build_face_mesh

    mesh = build_face_mesh()
    v = mesh.vertices
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    reg = mesh.regions
    V = len(v)
    jaw_w = np.zeros(V)
    jaw_w[np.concatenate([reg["jaw"], reg["chin"], reg["lower_lip"]])] = 1.0
    jaw_w = np.maximum(jaw_w, np.clip((-y - 2.0) / 20.0, 0, 1) * (np.abs(x) < 60))
    lips_w = np.zeros(V)
    lips_w[reg["lips"]] = 1.0
    upper_w = np.zeros(V)
    upper_w[reg["upper_lip"]] = 1.0
    lower_w = np.zeros(V)
    lower_w[reg["lower_lip"]] = 1.0
    basis = np.zeros((6, V, 3))
    theta = 0.05  # rad per unit of jaw1: rotation about the condyles at (y, z) = (20, -80)
    basis[0, :, 1] = -theta * (z + 80.0) * jaw_w
    basis[0, :, 2] = theta * (y - 20.0) * jaw_w
    basis[1, :, 2] = 2.5 * lips_w  # lips1: protrusion with rounding (corners in)
    basis[1, :, 0] = -0.12 * x * lips_w
    basis[2, :, 1] = 1.5 * upper_w  # lips2: upper lip up
    basis[3, :, 1] = -1.5 * lower_w  # lips3: lower lip down
    basis[4, :, 2] = 1.5 * jaw_w  # jaw2: forward
    lar = np.zeros(V)
    lar[reg["larynx"]] = 1.0
    basis[5, :, 1] = 3.0 * lar

    def reconstruct(p: np.ndarray) -> np.ndarray:
        return v[None] + np.einsum("tk,kvc->tvc", np.asarray(p, dtype=np.float64), basis)

    return SimpleNamespace(parameters=PARAMS, mean=v, basis=basis, triangles=mesh.triangles, uv=mesh.uv,
                           regions=reg, reconstruct=reconstruct, mouth_opening=mesh.mouth_opening)


@lru_cache(maxsize=2)
def guided_pca_model(n_frames: int = 120, seed: int = 3) -> Any:
    """A real :class:`lipsync.shape.ShapeModel` fitted by guided PCA on frames of the double
    (cached: treat it as read-only)."""
    from lipsync.shape.model import fit_guided_pca

    double = linear_shape_model()
    rng = np.random.default_rng(seed)
    frames = double.reconstruct(rng.normal(size=(n_frames, 6)))
    frames = frames + rng.normal(scale=0.05, size=frames.shape)
    model, _ = fit_guided_pca(frames)
    return model


def build_face_clone(directory: Path, *, with_rigs: bool = True) -> Path:
    """A clone with a control model (synthetic corpus), the guided-PCA shape model and (optionally)
    rig maps fitted from it."""
    from lipsync.clone import Clone, save_clone
    from lipsync.control.synthetic import make_corpus
    from lipsync.rigs import fit_rig_maps

    corpus = make_corpus(30, seed=1)
    control = _control()
    shape = guided_pca_model()
    meta = {"name": directory.name, "frame_rate": corpus.frame_rate, "parameters": list(corpus.parameters),
            "units": list(corpus.units), "phone_set": "arpabet", "report": {}}
    clone = Clone(meta=meta, control=control, shape=shape, rigs=fit_rig_maps(shape) if with_rigs else None)
    return save_clone(directory, clone)


@lru_cache(maxsize=1)
def _control() -> Any:
    from lipsync.control import train
    from lipsync.control.synthetic import make_corpus

    return train(make_corpus(30, seed=1), progress=False)
