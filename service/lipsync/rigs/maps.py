"""Rig maps: the clone's articulatory parameters as measures of the reconstructed mesh, and the
clipped linear ARKit map fitted from them (:class:`RigMaps`, stored in a clone as ``rigs.npz``). The
targets of this package (``arkit``, ``oculus``) read them.

ARKit. Every ARKit weight is a clipped linear function of the parameters ``p`` (K,):
``w = clip(b + M p, 0, 1)`` (piecewise linear: one linear piece per direction of a movement, e.g.
``mouthStretchLeft`` is the positive part of the left corner's outward displacement). ``M`` and
``b`` are *fitted from the shape model*: parameter vectors are sampled in the clone's range, meshes
reconstructed, and the articulatory measures of :data:`MEASURES` (mouth opening, jaw drop,
protrusion, lip-corner displacement, lip heights, in mm on the reconstructed mesh) are regressed on
the parameters by least squares; a weight of 1 is the largest value the measure reaches inside the
parameter range. Shapes the lips and jaw do not move (eyes, brows, cheeks, nose, tongue) keep a zero
row. docs/avatars.md has the table; :attr:`RigMaps.report` the fit's R² and scales.

Oculus weights (:meth:`RigMaps.oculus`): each frame's phone activation
(:func:`lipsync.rigs.visemes.viseme_activation`) scaled by the articulation: the bilabial ``PP`` by the
lip closure, vowel visemes by ``0.25 + 0.75 x`` the mouth opening; the weight removed goes to ``sil``
(neutral), so the 15 weights sum to 1.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from ..segments import Segment
from .visemes import OCULUS_NAMES, OCULUS_VOWELS, viseme_activation

FloatArray = NDArray[np.float64]

#: The 52 ARKit blendshape locations (ARFaceAnchor.BlendShapeLocation), in Apple's documentation order.
ARKIT_NAMES: tuple[str, ...] = (
    "eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft",
    "eyeSquintLeft", "eyeWideLeft", "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight",
    "eyeLookOutRight", "eyeLookUpRight", "eyeSquintRight", "eyeWideRight",
    "jawForward", "jawLeft", "jawRight", "jawOpen",
    "mouthClose", "mouthFunnel", "mouthPucker", "mouthLeft", "mouthRight",
    "mouthSmileLeft", "mouthSmileRight", "mouthFrownLeft", "mouthFrownRight",
    "mouthDimpleLeft", "mouthDimpleRight", "mouthStretchLeft", "mouthStretchRight",
    "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper",
    "mouthPressLeft", "mouthPressRight", "mouthLowerDownLeft", "mouthLowerDownRight",
    "mouthUpperUpLeft", "mouthUpperUpRight",
    "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight",
    "cheekPuff", "cheekSquintLeft", "cheekSquintRight", "noseSneerLeft", "noseSneerRight",
    "tongueOut",
)


FORMAT = "lipsync-rigs/1"


class ShapeLike(Protocol):
    """What :func:`fit_rig_maps` needs of a shape model (:class:`lipsync.shape.ShapeModel`)."""

    parameters: Sequence[str]
    mean: FloatArray

    def reconstruct(self, params: FloatArray) -> FloatArray: ...


# --- landmarks and measures ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Landmarks:
    """Vertex index groups (int64 arrays) of the measured points, resolved from a mesh's regions."""

    upper_inner: NDArray[np.int64]
    lower_inner: NDArray[np.int64]
    upper_outer: NDArray[np.int64]
    lower_outer: NDArray[np.int64]
    upper_left: NDArray[np.int64]
    upper_right: NDArray[np.int64]
    lower_left: NDArray[np.int64]
    lower_right: NDArray[np.int64]
    corner_left: NDArray[np.int64]
    corner_right: NDArray[np.int64]
    chin: NDArray[np.int64]


def find_landmarks(vertices: FloatArray, regions: Mapping[str, NDArray[np.int64]]) -> Landmarks:
    """Measured points of a neutral mesh ``vertices`` (V, 3) (frame of :mod:`lipsync.shape.facemesh`:
    mm, ``x`` to the speaker's left, ``y`` up, ``z`` to the camera) from its ``regions``: midline lip
    points are the region vertices within 2.5 mm of the midline (at least the nearest one), side
    points those at 20-60 % of the mouth's half-width."""
    x = vertices[:, 0]

    def region(name: str) -> NDArray[np.int64]:
        if name not in regions or len(regions[name]) == 0:
            raise ValueError(f"the shape model's mesh has no {name!r} region")
        return np.asarray(regions[name], dtype=np.int64)

    def midline(name: str) -> NDArray[np.int64]:
        idx = region(name)
        ax = np.abs(x[idx])
        sel = idx[ax <= max(2.5, float(ax.min()) + 1e-9)]
        return sel

    corners = region("lip_corners")
    half = float(np.abs(x[corners]).max())

    def side(name: str, sign: float) -> NDArray[np.int64]:
        idx = region(name)
        sx = sign * x[idx]
        sel = idx[(sx >= 0.2 * half) & (sx <= 0.6 * half)]
        if len(sel) == 0:
            raise ValueError(f"region {name!r} has no vertex on the {'left' if sign > 0 else 'right'} side")
        return sel

    left = corners[x[corners] > 0]
    right = corners[x[corners] < 0]
    if len(left) == 0 or len(right) == 0:
        raise ValueError("the lip_corners region needs vertices on both sides of the midline")
    return Landmarks(
        upper_inner=midline("upper_lip_inner"), lower_inner=midline("lower_lip_inner"),
        upper_outer=midline("upper_lip_outer"), lower_outer=midline("lower_lip_outer"),
        upper_left=side("upper_lip_outer", 1.0), upper_right=side("upper_lip_outer", -1.0),
        lower_left=side("lower_lip_outer", 1.0), lower_right=side("lower_lip_outer", -1.0),
        corner_left=left, corner_right=right, chin=region("chin"),
    )


def _c(v: FloatArray, idx: NDArray[np.int64], axis: int) -> FloatArray:
    """Mean coordinate ``axis`` of vertex group ``idx`` for meshes ``v`` (N, V, 3) -> (N,)."""
    return np.asarray(v[:, idx, axis].mean(axis=1))


X, Y, Z = 0, 1, 2

#: Articulatory measures (mm) of meshes (N, V, 3), each -> (N,). All are linear in the vertex
#: coordinates, so with a linear shape model they are exactly linear in the parameters.
MEASURES: dict[str, Callable[[FloatArray, Landmarks], FloatArray]] = {
    "aperture": lambda v, L: _c(v, L.upper_inner, Y) - _c(v, L.lower_inner, Y),
    "jaw_drop": lambda v, L: -_c(v, L.chin, Y),
    "jaw_forward": lambda v, L: _c(v, L.chin, Z),
    # The lower lip rides the mandible: its protrusion is measured relative to the chin.
    "protrusion": lambda v, L: 0.5 * (_c(v, L.upper_outer, Z) + _c(v, L.lower_outer, Z) - _c(v, L.chin, Z)),
    "upper_forward": lambda v, L: _c(v, L.upper_outer, Z),
    "lower_forward_rel": lambda v, L: _c(v, L.lower_outer, Z) - _c(v, L.chin, Z),
    "width": lambda v, L: _c(v, L.corner_left, X) - _c(v, L.corner_right, X),
    "corner_left_out": lambda v, L: _c(v, L.corner_left, X),
    "corner_right_out": lambda v, L: -_c(v, L.corner_right, X),
    "upper_left_up": lambda v, L: _c(v, L.upper_left, Y),
    "upper_right_up": lambda v, L: _c(v, L.upper_right, Y),
    "lower_left_down_rel": lambda v, L: _c(v, L.chin, Y) - _c(v, L.lower_left, Y),
    "lower_right_down_rel": lambda v, L: _c(v, L.chin, Y) - _c(v, L.lower_right, Y),
    "lower_up_rel": lambda v, L: 0.5 * (_c(v, L.lower_left, Y) + _c(v, L.lower_right, Y)) - _c(v, L.chin, Y),
    "lip_gap_vs_jaw": lambda v, L: -_c(v, L.chin, Y) - (_c(v, L.upper_inner, Y) - _c(v, L.lower_inner, Y)),
}

#: ARKit shape -> (measure, sign): the weight is the positive part of ``sign x (measure - neutral)``,
#: scaled so that the largest value inside the parameter range is 1.
ARKIT_RULES: dict[str, tuple[str, float]] = {
    "jawOpen": ("jaw_drop", 1.0),
    "jawForward": ("jaw_forward", 1.0),  # made orthogonal to jaw_drop, see ORTHOGONAL
    # ARKit's mouthClose closes the lips against an open jaw: jaw drop not matched by lip opening.
    "mouthClose": ("lip_gap_vs_jaw", 1.0),
    "mouthFunnel": ("protrusion", 1.0),
    "mouthPucker": ("width", -1.0),
    "mouthStretchLeft": ("corner_left_out", 1.0),
    "mouthStretchRight": ("corner_right_out", 1.0),
    "mouthRollLower": ("lower_forward_rel", -1.0),
    "mouthRollUpper": ("upper_forward", -1.0),
    "mouthShrugLower": ("lower_up_rel", 1.0),
    "mouthPressLeft": ("aperture", -1.0),  # scaled by the neutral opening, see NEUTRAL_SCALED
    "mouthPressRight": ("aperture", -1.0),
    "mouthLowerDownLeft": ("lower_left_down_rel", 1.0),
    "mouthLowerDownRight": ("lower_right_down_rel", 1.0),
    "mouthUpperUpLeft": ("upper_left_up", 1.0),
    "mouthUpperUpRight": ("upper_right_up", 1.0),
}


#: Shapes whose weight 0 is the measure's lowest value in range rather than the mean face: the jaw
#: at rest is the most closed jaw, and avatars expect jawOpen = 0 with the teeth together.
CLOSED_AT_RANGE_END: frozenset[str] = frozenset({"jawOpen"})

#: Shapes whose weight 1 is the measure's *neutral* value rather than its range: the lips are
#: pressed (weight 1) once the neutral gap is closed; beyond that the mesh would interpenetrate.
NEUTRAL_SCALED: frozenset[str] = frozenset({"mouthPressLeft", "mouthPressRight"})

#: Measures made orthogonal to another before use: opening the jaw (a rotation) also moves the chin
#: back, which ARKit's jawOpen already contains; jawForward is the *translation* (guided PCA's jaw2,
#: Bailly et al. 2009 section 3.2), i.e. the part of the chin's advance not explained by its drop.
ORTHOGONAL: dict[str, str] = {"jaw_forward": "jaw_drop"}


def measure(meshes: FloatArray, landmarks: Landmarks) -> FloatArray:
    """All :data:`MEASURES` of meshes (N, V, 3) -> (N, len(MEASURES)) mm, in :data:`MEASURES` order."""
    v = np.asarray(meshes, dtype=np.float64)
    return np.stack([f(v, landmarks) for f in MEASURES.values()], axis=1)


# --- the component ------------------------------------------------------------------------------------

@dataclass
class RigMaps:
    """Maps from the clone's parameters (K names, :attr:`parameters`) to avatar rigs.

    ``arkit_matrix`` (52, K) and ``arkit_bias`` (52,): ``weights = clip(bias + params @ matrix.T,
    0, 1)``. ``measure_matrix`` (F, K) and ``measure_bias`` (F,): the fitted measures (mm) of
    :data:`MEASURES` (row order ``measure_names``). ``open_ref`` (mm): the largest mouth opening in
    range; ``close_ref`` (mm): the opening below which the lips count as closing. ``report``: per
    measure R² of the fit and the scale (mm) of each ARKit row."""

    parameters: list[str]
    arkit_matrix: FloatArray
    arkit_bias: FloatArray
    measure_names: list[str]
    measure_matrix: FloatArray
    measure_bias: FloatArray
    open_ref: float
    close_ref: float
    crossfade_s: float = 0.06
    report: dict[str, Any] = field(default_factory=dict)

    # -- outputs

    def measures(self, params: FloatArray) -> FloatArray:
        """Fitted measures (T, F) mm of ``params`` (T, K)."""
        p = self._check(params)
        return np.asarray(self.measure_bias + p @ self.measure_matrix.T)

    def arkit(self, params: FloatArray) -> FloatArray:
        """ARKit weights (T, 52) in [0, 1] of ``params`` (T, K), columns in :data:`ARKIT_NAMES` order."""
        p = self._check(params)
        return np.clip(self.arkit_bias + p @ self.arkit_matrix.T, 0.0, 1.0)

    def openness(self, params: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(opening, closure) (T,) each in [0, 1]: the inner-lip aperture over :attr:`open_ref`, and
        how far it is below :attr:`close_ref` (1 = lips together)."""
        ap = self.measures(params)[:, self.measure_names.index("aperture")]
        opening = np.clip(ap / self.open_ref, 0.0, 1.0)
        closure = np.clip(1.0 - ap / self.close_ref, 0.0, 1.0)
        return opening, closure

    def oculus(self, params: FloatArray, times: FloatArray, segments: Sequence[Segment]) -> FloatArray:
        """Oculus viseme weights (T, 15) (:data:`OCULUS_NAMES` order, rows sum to 1) for frames
        ``params`` (T, K) at audio times ``times`` (T,), given the (gestural) phone ``segments``."""
        act = viseme_activation(np.asarray(times, dtype=np.float64), segments, self.crossfade_s)
        opening, closure = self.openness(params)
        gain = np.ones((len(opening), len(OCULUS_NAMES)))
        gain[:, OCULUS_NAMES.index("PP")] = closure
        for v in OCULUS_VOWELS:
            gain[:, OCULUS_NAMES.index(v)] = 0.25 + 0.75 * opening
        w = act * gain
        w[:, 0] = 0.0
        w[:, 0] = np.clip(1.0 - w.sum(axis=1), 0.0, 1.0)
        return w

    def _check(self, params: FloatArray) -> FloatArray:
        p = np.asarray(params, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != len(self.parameters):
            raise ValueError(f"params must be (T, {len(self.parameters)}), got {p.shape}")
        return p

    # -- bundle

    def to_bundle(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """(manifest section, arrays) for :func:`lipsync.clone.save_clone`."""
        section: dict[str, Any] = {
            "format": FORMAT,
            "parameters": list(self.parameters),
            "arkit": list(ARKIT_NAMES),
            "measures": list(self.measure_names),
            "open_ref_mm": float(self.open_ref),
            "close_ref_mm": float(self.close_ref),
            "crossfade_s": float(self.crossfade_s),
            "report": self.report,
        }
        arrays = {
            "arkit_matrix": np.asarray(self.arkit_matrix, dtype=np.float64),
            "arkit_bias": np.asarray(self.arkit_bias, dtype=np.float64),
            "measure_matrix": np.asarray(self.measure_matrix, dtype=np.float64),
            "measure_bias": np.asarray(self.measure_bias, dtype=np.float64),
        }
        return section, arrays

    @classmethod
    def from_bundle(cls, section: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> RigMaps:
        """Inverse of :meth:`to_bundle`; a wrong format, name list or shape raises ``ValueError``
        (``KeyError`` for a missing array), which :func:`lipsync.clone.load_clone` reports."""
        if section.get("format") != FORMAT:
            raise ValueError(f"rigs: format {section.get('format')!r}, expected {FORMAT!r}")
        params = [str(p) for p in section["parameters"]]
        if list(section["arkit"]) != list(ARKIT_NAMES):
            raise ValueError("rigs: the ARKit name list differs from the 52 ARKit blendshapes")
        names = [str(m) for m in section["measures"]]
        K, F = len(params), len(names)
        want = {"arkit_matrix": (len(ARKIT_NAMES), K), "arkit_bias": (len(ARKIT_NAMES),),
                "measure_matrix": (F, K), "measure_bias": (F,)}
        for key, shape in want.items():
            arr = arrays[key]
            if tuple(arr.shape) != shape:
                raise ValueError(f"rigs.npz/{key}: shape {tuple(arr.shape)}, expected {shape}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"rigs.npz/{key}: non-finite values")
        if "aperture" not in names:
            raise ValueError("rigs: the measures must include 'aperture'")
        open_ref, close_ref = float(section["open_ref_mm"]), float(section["close_ref_mm"])
        if not (open_ref > 0 and close_ref > 0):
            raise ValueError("rigs: open_ref_mm and close_ref_mm must be positive")
        return cls(parameters=params, arkit_matrix=np.asarray(arrays["arkit_matrix"], np.float64),
                   arkit_bias=np.asarray(arrays["arkit_bias"], np.float64), measure_names=names,
                   measure_matrix=np.asarray(arrays["measure_matrix"], np.float64),
                   measure_bias=np.asarray(arrays["measure_bias"], np.float64),
                   open_ref=open_ref, close_ref=close_ref,
                   crossfade_s=float(section.get("crossfade_s", 0.06)),
                   report=dict(section.get("report", {})))


# --- fitting ------------------------------------------------------------------------------------------

def parameter_box(shape_model: Any, ranges: Any = None, n_sd: float = 2.5) -> FloatArray:
    """(K, 2) lower/upper parameter bounds: ``ranges`` ((K, 2) or name -> [lo, hi]) if given, else
    the model's own ``ranges`` (``ShapeModel.ranges``: 1st-99th percentiles), else ``±n_sd``
    times its ``std`` (or ``±n_sd`` when it has none: unit-variance guided-PCA scores)."""
    names = [str(p) for p in shape_model.parameters]
    K = len(names)
    for cand in (ranges, getattr(shape_model, "ranges", None)):
        if isinstance(cand, Mapping):
            # lipsync.shape.ShapeModel.ranges: name -> [1st, 99th percentile] of the training data
            if not cand or any(n not in cand for n in names):
                continue
            cand = [cand[n] for n in names]
        if cand is not None:
            box = np.sort(np.asarray(cand, dtype=np.float64).reshape(K, 2), axis=1)
            if np.all(box[:, 1] > box[:, 0]):
                return box
    std = getattr(shape_model, "std", None)
    s = np.ones(K) if std is None else np.asarray(std, dtype=np.float64).reshape(K)
    return np.stack([-n_sd * s, n_sd * s], axis=1)


def fit_rig_maps(shape_model: Any, ranges: Any = None, *,
                 regions: Mapping[str, Any] | None = None, n_samples: int = 400, seed: int = 0) -> RigMaps:
    """Fit :class:`RigMaps` from a shape model (``parameters``, ``mean`` (V, 3),
    ``reconstruct(params (N, K)) -> (N, V, 3)``, ``regions``).

    Samples ``n_samples`` parameter vectors uniformly in the box of :func:`parameter_box` (plus
    its 2**K corners when K <= 8 and the neutral), measures :data:`MEASURES` on the reconstructed
    meshes, fits each measure as ``m ≈ m0 + g·p`` by least squares (R² in ``report``) and builds
    each ARKit row of :data:`ARKIT_RULES` as ``sign (g·p + m0 - m_neutral) / scale`` where
    ``scale`` is the largest value one parameter gives it at an end of its range (see
    :data:`NEUTRAL_SCALED` and :data:`CLOSED_AT_RANGE_END` for the exceptions). The neutral is the
    shape model's mean (``p = 0``). Rows of shapes no measure drives stay 0."""
    params = [str(p) for p in shape_model.parameters]
    K = len(params)
    box = parameter_box(shape_model, ranges)
    regs = regions if regions is not None else getattr(shape_model, "regions", None)
    if regs is None:
        raise ValueError("the shape model has no regions: pass regions= (e.g. build_face_mesh().regions)")
    mean = np.asarray(shape_model.mean, dtype=np.float64)
    lm = find_landmarks(mean, regs)
    rng = np.random.default_rng(seed)
    samples = [np.zeros((1, K)), box[:, 0] + rng.random((n_samples, K)) * (box[:, 1] - box[:, 0])]
    corners = _corners(box) if K <= 8 else np.zeros((0, K))
    samples.append(corners)
    P = np.concatenate(samples, axis=0)
    meas = measure(shape_model.reconstruct(P), lm)  # (N, F)
    A = np.concatenate([np.ones((len(P), 1)), P], axis=1)
    coef, *_ = np.linalg.lstsq(A, meas, rcond=None)  # (K+1, F)
    pred = A @ coef
    ss_res = ((meas - pred) ** 2).sum(axis=0)
    ss_tot = ((meas - meas.mean(axis=0)) ** 2).sum(axis=0)
    r2 = 1.0 - ss_res / np.maximum(ss_tot, 1e-12)
    m0, G = coef[0], coef[1:].T  # (F,), (F, K)
    names = list(MEASURES)
    half = 0.5 * (box[:, 1] - box[:, 0])
    for mname, other in ORTHOGONAL.items():
        # Project out `other` in range-scaled parameter space (each parameter over its half-range).
        a, b = G[names.index(mname)] * half, G[names.index(other)] * half
        if float(b @ b) > 1e-12:
            G[names.index(mname)] = (a - (a @ b) / (b @ b) * b) / half
    neutral = meas[0]
    ark_M = np.zeros((len(ARKIT_NAMES), K))
    ark_b = np.zeros(len(ARKIT_NAMES))
    scales: dict[str, float] = {}
    for shape, (mname, sign) in ARKIT_RULES.items():
        f = names.index(mname)
        row = sign * G[f]
        bias = sign * (m0[f] - neutral[f])
        ends = np.stack([row * box[:, 0], row * box[:, 1]], axis=1)  # (K, 2) one parameter at an end
        if shape in CLOSED_AT_RANGE_END:
            bias -= bias + float(ends.min())
        # Weight 1 = the largest value one parameter reaches at an end of its range, the others at
        # rest (guided-PCA components are single articulations); combined moves clip at 1.
        peak = bias + float(ends.max())
        if shape in NEUTRAL_SCALED:
            peak = min(peak, abs(float(neutral[f]))) if abs(float(neutral[f])) > 1e-3 else peak
        if peak <= 1e-6 or not math.isfinite(peak):
            continue  # the model cannot move this shape in its range: leave the row at 0
        i = ARKIT_NAMES.index(shape)
        ark_M[i] = row / peak
        ark_b[i] = bias / peak
        scales[shape] = round(peak, 4)
    ap = names.index("aperture")
    ap_lo = m0[ap] + float(np.sum(np.minimum(G[ap] * box[:, 0], G[ap] * box[:, 1])))
    ap_hi = m0[ap] + float(np.sum(np.maximum(G[ap] * box[:, 0], G[ap] * box[:, 1])))
    # "Wide open": the 90th percentile of the openings sampled over the range (its maximum needs
    # every parameter at its extreme at once, which speech never does).
    open_ref = max(float(np.percentile(meas[:, ap], 90.0)), float(neutral[ap]) + 1.0, 1.0)
    # The lips count as closing below the neutral opening (or a tenth of the range when the neutral
    # mesh has them together).
    close_ref = max(float(neutral[ap]), 0.1 * (ap_hi - ap_lo), 0.5)
    report = {
        "r2": {n: round(float(v), 6) for n, v in zip(names, r2, strict=True)},
        "arkit_scale_mm": scales,
        "box": box.tolist(),
        "aperture_range_mm": [round(ap_lo, 3), round(ap_hi, 3)],
        "samples": int(len(P)),
    }
    return RigMaps(parameters=params, arkit_matrix=ark_M, arkit_bias=ark_b, measure_names=names,
                   measure_matrix=G, measure_bias=m0, open_ref=float(open_ref), close_ref=float(close_ref),
                   report=report)


def _corners(box: FloatArray) -> FloatArray:
    K = box.shape[0]
    bits = (np.arange(2 ** K)[:, None] >> np.arange(K)[None, :]) & 1
    return np.where(bits == 1, box[:, 1], box[:, 0])


def rigs_for(clone: Any) -> RigMaps | None:
    """The clone's rig maps: its ``rigs`` component, else fitted once from its ``shape`` component
    (kept in ``clone.extra["rigs"]``), else ``None``."""
    rigs = getattr(clone, "rigs", None)
    if isinstance(rigs, RigMaps):
        return rigs
    shape = getattr(clone, "shape", None)
    if shape is None:
        return None
    extra = getattr(clone, "extra", None)
    if isinstance(extra, dict) and isinstance(extra.get("rigs"), RigMaps):
        return extra["rigs"]  # type: ignore[no-any-return]
    fitted = fit_rig_maps(shape)
    if isinstance(extra, dict):
        extra["rigs"] = fitted
    return fitted


#: One-line definitions of :data:`MEASURES` for the docs table (mm on the reconstructed mesh).
MEASURE_DOCS: dict[str, str] = {
    "aperture": "inner-lip opening at the midline (upper inner lip y - lower inner lip y)",
    "jaw_drop": "chin lowering (-y of the chin region)",
    "jaw_forward": "chin advance (z), minus the part explained by jaw_drop",
    "protrusion": "lip advance: mean of upper-lip z and lower-lip z relative to the chin",
    "upper_forward": "upper-lip advance (z, midline)",
    "lower_forward_rel": "lower-lip advance relative to the chin (z)",
    "width": "lip-corner distance (x)",
    "corner_left_out": "left corner outward (x)",
    "corner_right_out": "right corner outward (-x)",
    "upper_left_up": "upper lip raise, left half (y)",
    "upper_right_up": "upper lip raise, right half (y)",
    "lower_left_down_rel": "lower lip lowering relative to the chin, left half (-y)",
    "lower_right_down_rel": "lower lip lowering relative to the chin, right half (-y)",
    "lower_up_rel": "lower lip raise relative to the chin (y)",
    "lip_gap_vs_jaw": "jaw drop not matched by lip opening (jaw_drop - aperture)",
}


def describe(rigs: RigMaps) -> str:
    """The ARKit map as a Markdown table: shape, measure, sign, scale (mm for weight 1), R² of the
    measure's fit, and the row's coefficients per parameter (weight per unit parameter)."""
    head = "| ARKit shape | measure | sign | 1.0 = (mm) | R² | " + " | ".join(rigs.parameters) + " |"
    lines = [head, "|" + "---|" * (5 + len(rigs.parameters))]
    for shape, (mname, sign) in ARKIT_RULES.items():
        i = ARKIT_NAMES.index(shape)
        scale = rigs.report.get("arkit_scale_mm", {}).get(shape)
        r2 = rigs.report.get("r2", {}).get(mname)
        coefs = " | ".join(f"{c:+.3f}" for c in rigs.arkit_matrix[i])
        scale_s = "-" if scale is None else f"{scale:.2f}"
        r2_s = "-" if r2 is None else f"{r2:.4f}"
        lines.append(f"| {shape} | {mname} | {'+' if sign > 0 else '-'} | {scale_s} | {r2_s} | {coefs} |")
    return "\n".join(lines)

