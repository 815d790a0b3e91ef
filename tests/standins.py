"""Test-only stand-ins (tests and benchmarks, never the product): a small procedural shape model on the
default face mesh, a clone assembled in memory, and syllable-like trajectories.

The stand-in shape model is *not* the product's guided-PCA model (:mod:`lipsync.shape`); it only has
the same interface (``parameters``, ``mean`` (V, 3), ``basis`` (K, V, 3), ``triangles``, ``uv``,
``reconstruct(params (T, K)) -> (T, V, 3)``) and plausible directions for the six parameters of
Bailly et al. (2009, section 3.2): jaw1 opens the jaw, lips1 protrudes and rounds the lips, lips2
raises the upper lip, lips3 lowers the lower lip, jaw2 advances the jaw, lar1 raises the larynx.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

PARAMETERS = ["jaw1", "lips1", "lips2", "lips3", "jaw2", "lar1"]


@dataclass
class StandInShape:
    """Linear shape model ``X(p) = mean + sum_k p_k basis_k`` (mean (V, 3), basis (K, V, 3))."""

    parameters: list[str]
    mean: np.ndarray
    basis: np.ndarray
    triangles: np.ndarray
    uv: np.ndarray
    mesh: Any = None

    def reconstruct(self, params: np.ndarray) -> np.ndarray:
        """(T, V, 3) vertices for params (T, K)."""
        p = np.atleast_2d(np.asarray(params, np.float64))
        return self.mean[None] + np.tensordot(p, self.basis, axes=1)


def _smooth(values: np.ndarray, points: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing (V,) of per-vertex ``values`` (V,) over vertex distances (points (V, 3))."""
    d2 = ((points[:, None, :2] - points[None, :, :2]) ** 2).sum(-1)
    k = np.exp(-d2 / (2 * sigma**2))
    return (k @ values) / k.sum(axis=1)


def standin_shape_model() -> StandInShape:
    """The stand-in model on :func:`lipsync.shape.facemesh.build_face_mesh` (see module docstring)."""
    from lipsync.shape.facemesh import build_face_mesh

    mesh = build_face_mesh()
    v = mesh.vertices
    n = len(v)
    reg = mesh.regions

    def mask(*names: str) -> np.ndarray:
        m = np.zeros(n)
        for name in names:
            m[reg[name]] = 1.0
        return m

    mandible = np.maximum(mask("jaw", "chin", "lower_lip"), mask("neck") * 0.6)
    upper = _smooth(mask("upper_lip"), v, 4.0)
    # The upper lip rides on the maxilla, not the mandible: keep the smoothing from dragging it.
    mandible = np.maximum(_smooth(mandible, v, 6.0) * (1 - mask("upper_lip")), mask("lower_lip"))
    lower = _smooth(mask("lower_lip"), v, 4.0)
    lips = _smooth(mask("lips"), v, 5.0)
    larynx = _smooth(mask("larynx"), v, 10.0)
    basis = np.zeros((6, n, 3))
    basis[0, :, 1] = -5.0 * mandible           # jaw1: open (mm per unit)
    basis[0, :, 2] = -1.2 * mandible
    basis[1, :, 2] = 2.5 * lips                # lips1: protrude and round
    basis[1, :, 0] = -0.08 * v[:, 0] * lips
    basis[2, :, 1] = 1.8 * upper               # lips2: raise the upper lip
    basis[3, :, 1] = -2.0 * lower              # lips3: lower the lower lip
    basis[4, :, 2] = 2.0 * mandible            # jaw2: advance the jaw
    basis[5, :, 1] = 4.0 * larynx              # lar1: raise the larynx
    return StandInShape(parameters=list(PARAMETERS), mean=v.copy(), basis=basis,
                        triangles=mesh.triangles.astype(np.int32), uv=mesh.uv.copy(), mesh=mesh)


@dataclass
class Trajectories:
    """A synthesis-like result: ``frames`` (T, K) at ``frame_rate`` Hz (cf. ``control.Synthesis``)."""

    frames: np.ndarray
    frame_rate: float = 50.0
    gestures: list[Any] = field(default_factory=list)


def syllables(duration: float, frame_rate: float = 50.0, seed: int = 0) -> Trajectories:
    """Speech-like trajectories (round(duration * frame_rate), 6): the jaw opening and closing at
    ~4 syllables per second, smooth lip gestures, a slow larynx movement."""
    t_n = int(round(duration * frame_rate))
    t = np.arange(t_n) / frame_rate
    rng = np.random.default_rng(seed)
    ph = rng.uniform(0, 2 * np.pi, 6)
    f = np.array([4.1, 1.3, 2.2, 3.1, 0.9, 0.5])
    amp = np.array([1.3, 1.0, 0.8, 0.8, 0.6, 0.8])
    frames = amp * np.sin(2 * np.pi * f * t[:, None] + ph)
    frames[:, 0] = 0.9 + 1.1 * np.sin(2 * np.pi * f[0] * t + ph[0])  # mostly open while speaking
    return Trajectories(frames=frames, frame_rate=frame_rate)


def sample_params(n: int, k: int = 6, seed: int = 0) -> np.ndarray:
    """(n, k) parameter vectors spread over the articulatory space (stand-in for one per allophone)."""
    rng = np.random.default_rng(seed)
    p = rng.standard_normal((n, k))
    p[:, 0] = rng.uniform(-0.3, 3.0, n)  # jaw1: from closed to wide open
    return p


def demo_clone(texture_size: int = 256, n_images: int = 40, image_size: int | None = None,
               shape: Any = None) -> Any:
    """A clone assembled in memory (no control model): the stand-in shape model (or ``shape``) and
    an appearance model built from the virtual speaker."""
    from lipsync.appearance import build_default_appearance
    from lipsync.clone import Clone

    shape = shape or standin_shape_model()
    app = build_default_appearance(shape, sample_params(n_images, len(shape.parameters)),
                                   texture_size=texture_size, image_size=image_size or texture_size)
    meta = {"name": "demo", "frame_rate": 50.0, "parameters": list(shape.parameters)}
    return Clone(meta=meta, control=None, shape=shape, appearance=app)
