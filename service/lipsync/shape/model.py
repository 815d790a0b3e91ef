"""The shape model: guided PCA of fleshpoint positions (Bailly et al. 2009, section 3.2; Badin et al.
2002, reference [16]: "we compute and iteratively subtract predictors using carefully chosen data
subsets").

Fitting. ``X`` (T, 3V) are the training frames minus their mean. For each component of the spec, in
order: the first principal component of the *residual* restricted to the component's marker subset
(and axes) gives a score ``c`` (T,); the residual of **all** markers is regressed on ``c``
(``b = R^T c / c^T c``), ``b`` becomes the component's basis vector and ``R <- R - c b^T`` before the
next component is taken. The spec (names, subsets, sign conventions) is data, stored in the clone.

Parameters are standardised: after fitting, the basis is rescaled so that the least-squares
parameters of the training frames have unit variance; :meth:`ShapeModel.invert` is that least-squares
inversion and :meth:`ShapeModel.reconstruct` its linear model ``x = mean + sum_k p_k B_k``.

Closure component (optional). A linear model cannot keep the lips from crossing: a bilabial's
compression drives the linear inner contours through each other. ``closure`` (V, 3) is a shape that
opens the inner lips (1 mm more midline gap per unit) and ``contact`` (C, 2) the inner-contour vertex
pairs (upper, lower) it keeps apart: :meth:`ShapeModel.reconstruct` adds ``w(p) closure`` with
``w(p) = max(0, max_i -gap_i(p) / c_i)``, ``gap_i`` the pair's vertical gap on the linear mesh and
``c_i`` the gap one unit of closure adds, the least weight for which no pair crosses. A morph-target
exporter sends ``w`` as one more weight (:meth:`ShapeModel.closure_weights`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: The paper's six components (section 3.2) as data: name, marker subset (face-mesh region names),
#: axes used for the subset's PCA, and the sign convention (positive parameter moves the subset's
#: mean along ``axis`` in ``direction``).
DEFAULT_SPEC: list[dict[str, Any]] = [
    {
        "name": "jaw1",
        "regions": ["chin", "jaw_line"],
        "axes": "xyz",
        "sign": {"axis": "y", "direction": -1},
        "description": "jaw opening/closing (rotation), with its influence on lips and face",
    },
    {
        "name": "lips1",
        "regions": ["lips"],
        "axes": "xyz",
        "sign": {"axis": "z", "direction": 1},
        "description": "protrusion/spreading common to both lips (/i/ vs /y/)",
    },
    {
        "name": "lips2",
        "regions": ["upper_lip"],
        "axes": "y",
        "sign": {"axis": "y", "direction": 1},
        "description": "upper lip raising/lowering (/f/)",
    },
    {
        "name": "lips3",
        "regions": ["lower_lip"],
        "axes": "y",
        "sign": {"axis": "y", "direction": -1},
        "description": "lower lip lowering/raising with the jaw held high",
    },
    {
        "name": "jaw2",
        "regions": ["chin", "jaw_line"],
        "axes": "xyz",
        "sign": {"axis": "z", "direction": 1},
        "description": "jaw advance/retraction (labio-dentals)",
    },
    {
        "name": "lar1",
        "regions": ["larynx"],
        "axes": "xyz",
        "sign": {"axis": "y", "direction": 1},
        "description": "larynx height",
    },
]

_AXES = {"x": 0, "y": 1, "z": 2}


@dataclass
class ShapeModel:
    """Linear shape model. ``mean`` (V, 3) mm; ``basis`` (K, V, 3) mm per unit (standard deviation)
    of each parameter; ``triangles`` (F, 3) int32, ``uv`` (V, 2), ``regions`` name -> vertex indices,
    ``mouth_opening`` (L,) the inner lip loop (see :class:`lipsync.shape.facemesh.FaceMesh`);
    ``spec`` the guided-PCA components; ``ranges`` name -> [1st, 99th] percentile of the training
    parameters; ``variance_explained`` cumulative fraction after each component (training data)."""

    parameters: list[str]
    mean: np.ndarray
    basis: np.ndarray
    triangles: np.ndarray
    uv: np.ndarray
    regions: dict[str, np.ndarray] = field(default_factory=dict)
    mouth_opening: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    spec: list[dict[str, Any]] = field(default_factory=list)
    ranges: dict[str, list[float]] = field(default_factory=dict)
    variance_explained: list[float] = field(default_factory=list)
    closure: np.ndarray | None = None
    contact: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    anatomy: dict[str, Any] = field(default_factory=dict)
    _pinv: np.ndarray | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.mean = np.asarray(self.mean, dtype=np.float64)
        self.basis = np.asarray(self.basis, dtype=np.float64)
        v = self.mean.shape[0]
        if self.mean.ndim != 2 or self.mean.shape[1] != 3:
            raise ValueError(f"mean has shape {self.mean.shape}, expected (V, 3)")
        if self.basis.shape != (len(self.parameters), v, 3):
            raise ValueError(f"basis has shape {self.basis.shape}, expected ({len(self.parameters)}, {v}, 3)")
        if self.uv.shape != (v, 2):
            raise ValueError(f"uv has shape {self.uv.shape}, expected ({v}, 2)")
        if self.triangles.ndim != 2 or self.triangles.shape[1] != 3:
            raise ValueError(f"triangles has shape {self.triangles.shape}, expected (F, 3)")
        if self.triangles.size and (self.triangles.min() < 0 or self.triangles.max() >= v):
            raise ValueError("triangles index vertices out of range")
        if not (np.all(np.isfinite(self.mean)) and np.all(np.isfinite(self.basis))):
            raise ValueError("mean or basis holds non-finite values")
        for name, idx in self.regions.items():
            if idx.size and (idx.min() < 0 or idx.max() >= v):
                raise ValueError(f"region {name!r} indexes vertices out of range")
        self.contact = np.asarray(self.contact, dtype=np.int64).reshape(-1, 2)
        if self.closure is not None:
            self.closure = np.asarray(self.closure, dtype=np.float64)
            if self.closure.shape != (v, 3) or not np.all(np.isfinite(self.closure)):
                raise ValueError(f"closure has shape {self.closure.shape}, expected ({v}, 3), finite")
            if self.contact.size and (self.contact.min() < 0 or self.contact.max() >= v):
                raise ValueError("contact indexes vertices out of range")
            if self.contact.size and not np.all(self._closure_gain() > 0):
                raise ValueError("the closure shape must open every contact pair")

    def _closure_gain(self) -> np.ndarray:
        """Gap (C,) mm that one unit of closure adds to each contact pair."""
        assert self.closure is not None
        return self.closure[self.contact[:, 0], 1] - self.closure[self.contact[:, 1], 1]

    def closure_weights(self, linear: np.ndarray) -> np.ndarray:
        """Closure weights (T,) >= 0 of linear meshes (T, V, 3): the least that keeps every contact
        pair from crossing (zeros without a closure component)."""
        v = np.asarray(linear)
        if self.closure is None or not self.contact.size:
            return np.zeros(len(v))
        gap = v[:, self.contact[:, 0], 1] - v[:, self.contact[:, 1], 1]
        return np.maximum(0.0, np.max(-gap / self._closure_gain()[None, :], axis=1))

    @property
    def n_vertices(self) -> int:
        return int(self.mean.shape[0])

    def reconstruct(self, params: np.ndarray) -> np.ndarray:
        """Vertices (T, V, 3) from parameters (T, K) (or (K,) -> (V, 3)): ``mean + sum_k p_k B_k``."""
        p = np.asarray(params, dtype=np.float64)
        single = p.ndim == 1
        p2 = p[None] if single else p
        if p2.shape[1] != len(self.parameters):
            raise ValueError(f"params have {p2.shape[1]} columns, expected {len(self.parameters)}")
        out = self.mean[None] + np.einsum("tk,kvd->tvd", p2, self.basis)
        if self.closure is not None and self.contact.size:
            out = out + self.closure_weights(out)[:, None, None] * self.closure[None]
        return out[0] if single else out

    def invert(self, markers: np.ndarray, indices: np.ndarray | None = None) -> np.ndarray:
        """Least-squares parameters (T, K) of marker positions (T, V, 3); with ``indices`` (M,) the
        markers are (T, M, 3), a subset of the vertices (tracking with fewer beads, section 5)."""
        m = np.asarray(markers, dtype=np.float64)
        if m.ndim == 2:
            m = m[None]
        if indices is None:
            if m.shape[1:] != self.mean.shape:
                raise ValueError(f"markers have shape {m.shape[1:]}, expected {self.mean.shape}")
            if self._pinv is None:
                self._pinv = np.linalg.pinv(self.basis.reshape(len(self.parameters), -1))
            pinv = self._pinv
            mean = self.mean
        else:
            idx = np.asarray(indices)
            mean = self.mean[idx]
            pinv = np.linalg.pinv(self.basis[:, idx].reshape(len(self.parameters), -1))
        return (m - mean[None]).reshape(len(m), -1) @ pinv

    def evaluate(self, markers: np.ndarray) -> dict[str, float]:
        """Fit of the model on frames (T, V, 3): ``rmse_mm`` (root mean square 3D distance over all
        fleshpoints and frames), ``max_error_mm`` and ``variance_explained`` (about these frames' own
        mean)."""
        m = np.asarray(markers, dtype=np.float64)
        rec = self.reconstruct(self.invert(m))
        err = np.linalg.norm(m - rec, axis=2)
        centred = m - m.mean(axis=0, keepdims=True)
        resid = (m - rec) - (m - rec).mean(axis=0, keepdims=True)
        return {
            "rmse_mm": float(np.sqrt(np.mean(err**2))),
            "max_error_mm": float(err.max()),
            "variance_explained": float(1.0 - np.sum(resid**2) / max(np.sum(centred**2), 1e-300)),
            "frames": int(len(m)),
        }

    def to_bundle(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        section = {
            "parameters": list(self.parameters),
            "spec": self.spec,
            "ranges": self.ranges,
            "variance_explained": list(self.variance_explained),
            "units": {"vertices": "mm", "parameters": "standard deviations of the training data"},
            "regions": sorted(self.regions),
        }
        if self.closure is not None:
            section["closure"] = {"pairs": int(len(self.contact)), "units": "mm of midline gap per unit"}
        if self.anatomy:
            section["anatomy"] = self.anatomy
        arrays: dict[str, np.ndarray] = {
            "mean": self.mean.astype(np.float32),
            "basis": self.basis.astype(np.float32),
            "triangles": self.triangles.astype(np.int32),
            "uv": self.uv.astype(np.float32),
            "mouth_opening": self.mouth_opening.astype(np.int32),
        }
        for name, idx in self.regions.items():
            arrays[f"region_{name}"] = idx.astype(np.int32)
        if self.closure is not None:
            arrays["closure"] = self.closure.astype(np.float32)
            arrays["contact"] = self.contact.astype(np.int32)
        return section, arrays

    @classmethod
    def from_bundle(cls, section: dict[str, Any], arrays: dict[str, np.ndarray]) -> ShapeModel:
        regions = {
            name: np.asarray(arrays[f"region_{name}"], dtype=np.int64) for name in section.get("regions", [])
        }
        return cls(
            parameters=list(section["parameters"]),
            mean=arrays["mean"],
            basis=arrays["basis"],
            triangles=np.asarray(arrays["triangles"], dtype=np.int32),
            uv=np.asarray(arrays["uv"], dtype=np.float64),
            regions=regions,
            mouth_opening=np.asarray(arrays["mouth_opening"], dtype=np.int64),
            spec=list(section.get("spec", [])),
            ranges={k: list(v) for k, v in section.get("ranges", {}).items()},
            variance_explained=list(section.get("variance_explained", [])),
            closure=arrays["closure"] if "closure" in section else None,
            contact=(np.asarray(arrays["contact"], np.int64) if "closure" in section
                     else np.zeros((0, 2), np.int64)),
            anatomy=dict(section.get("anatomy", {})),
        )


def subset_columns(indices: np.ndarray, axes: str, n_vertices: int) -> np.ndarray:
    """Column indices into a flattened (V*3,) frame for vertices ``indices`` and ``axes`` ('xyz')."""
    del n_vertices
    ax = np.array([_AXES[a] for a in axes])
    return (np.asarray(indices)[:, None] * 3 + ax[None, :]).ravel()


def first_pc(data: np.ndarray) -> np.ndarray:
    """Unit first principal direction (D,) of centred data (T, D) (the top right singular vector).
    For tall data (T > D, every corpus) the top eigenvector of the (D, D) Gram matrix: the same
    direction (up to sign, which the spec's convention fixes), many times faster than an SVD."""
    if data.shape[0] > data.shape[1]:
        _, vecs = np.linalg.eigh(data.T @ data)
        return vecs[:, -1]
    _, _, vt = np.linalg.svd(data, full_matrices=False)
    return vt[0]


def fit_guided_pca(
    markers: np.ndarray,
    spec: list[dict[str, Any]] | None = None,
    mesh: Any = None,
    regions: dict[str, np.ndarray] | None = None,
) -> tuple[ShapeModel, dict[str, Any]]:
    """Fit a :class:`ShapeModel` on training frames ``markers`` (T, V, 3) mm, following ``spec``
    (default :data:`DEFAULT_SPEC`); vertex subsets come from ``regions`` (default ``mesh.regions``).
    Returns the model and a report: cumulative and per-component variance explained, training RMSE."""
    spec = [dict(s) for s in (spec if spec is not None else DEFAULT_SPEC)]
    if mesh is None:
        from .facemesh import build_face_mesh

        mesh = build_face_mesh()
    regions = regions if regions is not None else mesh.regions
    m = np.asarray(markers, dtype=np.float64)
    t, v, _ = m.shape
    if v != mesh.vertices.shape[0]:
        raise ValueError(f"markers have {v} points, the mesh {mesh.vertices.shape[0]}")
    mean = m.mean(axis=0)
    x = (m - mean).reshape(t, -1)
    total = float(np.sum(x**2))
    resid = x.copy()
    basis = []
    per_component = []
    for comp in spec:
        missing = [r for r in comp["regions"] if r not in regions]
        if missing:
            raise ValueError(f"component {comp['name']}: unknown regions {missing}")
        idx = np.unique(np.concatenate([regions[r] for r in comp["regions"]]))
        cols = subset_columns(idx, comp.get("axes", "xyz"), v)
        u = first_pc(resid[:, cols])
        c = resid[:, cols] @ u
        c = c / max(float(c.std()), 1e-12)
        b = resid.T @ c / float(c @ c)
        before = float(np.sum(resid**2))
        resid -= np.outer(c, b)
        per_component.append((before - float(np.sum(resid**2))) / total)
        bv = b.reshape(v, 3)
        sign = comp.get("sign")
        if sign:
            if float(bv[idx, _AXES[sign["axis"]]].mean()) * sign["direction"] < 0:
                bv = -bv
        basis.append(bv)
    basis_arr = np.stack(basis)
    model = ShapeModel(
        parameters=[c["name"] for c in spec],
        mean=mean,
        basis=basis_arr,
        triangles=mesh.triangles,
        uv=mesh.uv,
        regions=dict(regions),
        mouth_opening=getattr(mesh, "mouth_opening", np.zeros(0, np.int64)),
        spec=spec,
    )
    # Standardise: unit variance of the least-squares parameters on the training frames.
    p = model.invert(m)
    sd = p.std(axis=0)
    sd[sd < 1e-12] = 1.0
    model.basis = model.basis * sd[:, None, None]
    model._pinv = None
    p = model.invert(m)
    cumulative = []
    for k in range(len(spec)):
        rec = np.einsum("tk,kvd->tvd", p[:, : k + 1], model.basis[: k + 1]).reshape(t, -1)
        cumulative.append(float(1.0 - np.sum((x - rec) ** 2) / total))
    model.variance_explained = cumulative
    lo, hi = np.percentile(p, [1, 99], axis=0)
    model.ranges = {n: [float(a), float(b)] for n, a, b in zip(model.parameters, lo, hi, strict=True)}
    fit = model.evaluate(m)
    report = {
        "components": model.parameters,
        "variance_explained_cumulative": cumulative,
        "variance_explained_sequential": per_component,
        "variance_explained_total": cumulative[-1],
        "train_rmse_mm": fit["rmse_mm"],
        "train_frames": int(t),
        "ranges": model.ranges,
    }
    return model, report
