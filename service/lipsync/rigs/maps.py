"""Rig maps: the clone's articulatory parameters as measures of the reconstructed mesh, and the
avatar rigs computed from them (:class:`RigMaps`, stored in a clone as ``rigs.npz``). The targets of
this package (``arkit``, ``oculus``, ``mouth``, ``landmarks``) read them.

Physical units. :meth:`RigMaps.articulation` gives the clone's movement in millimetres
(:class:`lipsync.rigs.geometry.Articulation`): measured on the mesh the shape model reconstructs
when the maps carry the clone's :class:`~lipsync.rigs.geometry.FaceGeometry` (:func:`rigs_for`
attaches it), else from the stored linear fit of :data:`MEASURES` on the parameters (no lip-teeth
distance then). ARKit weights and the Oculus visemes' articulatory gains are fixed physical spans of
those millimetres (:mod:`lipsync.rigs.calibration`; docs/avatars.md has the table), never the
clone's own range.

The stored fit (format ``lipsync-rigs/1``): parameter vectors are sampled in the clone's range,
meshes reconstructed, and the measures of :data:`MEASURES` (mm) regressed on the parameters by least
squares (R² in :attr:`RigMaps.report`). The format's ``arkit_matrix`` / ``arkit_bias`` (a linear
ARKit map normalised to the clone's range, :data:`ARKIT_RULES`) are still written and read so that
clones stay interchangeable, but no output uses them.

Oculus weights (:meth:`RigMaps.oculus`): each frame's phone activation
(:func:`lipsync.rigs.visemes.viseme_activation`) times ``0.6 + 0.4 d`` for the visemes whose degree
``d`` the articulation gives (:func:`lipsync.rigs.calibration.viseme_degrees`: closure for ``PP``,
lip-teeth contact for ``FF``, opening for ``aa E``, spreading for ``ih``, rounding for ``oh ou``);
the weight removed goes to ``sil`` (neutral), so the 15 weights sum to 1.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray

from ..segments import Segment
from .measures import MEASURES, find_landmarks, measure
from .visemes import OCULUS_NAMES, viseme_activation

if TYPE_CHECKING:
    from .geometry import Articulation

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
    #: The clone's mesh geometry (not stored: :func:`rigs_for` attaches it from the shape model).
    geometry: Any = field(default=None, repr=False, compare=False)

    # -- outputs

    def measures(self, params: FloatArray) -> FloatArray:
        """Fitted measures (T, F) mm of ``params`` (T, K)."""
        p = self._check(params)
        return np.asarray(self.measure_bias + p @ self.measure_matrix.T)

    def articulation(self, params: FloatArray) -> Articulation:
        """The physical movement (:class:`Articulation`, mm) of ``params`` (T, K): on the mesh of
        :attr:`geometry` when attached, else from the fitted linear measures."""
        p = self._check(params)
        if self.geometry is not None:
            return self.geometry.articulation(p)  # type: ignore[no-any-return]
        return self._linear_articulation(p)

    @property
    def rest_width(self) -> float:
        """The rest posture's mouth width (mm)."""
        if self.geometry is not None:
            return float(self.geometry.rest_width)
        return float(self.measures(np.zeros((1, len(self.parameters))))[0, self.measure_names.index("width")])

    def arkit(self, params: FloatArray) -> FloatArray:
        """ARKit weights (T, 52) in [0, 1] of ``params`` (T, K), columns in :data:`ARKIT_NAMES`
        order, from the physical movement (:func:`lipsync.rigs.calibration.arkit_weights`)."""
        from .calibration import arkit_weights

        return arkit_weights(self.articulation(params), self.rest_width, ARKIT_NAMES)

    def oculus(self, params: FloatArray, times: FloatArray, segments: Sequence[Segment]) -> FloatArray:
        """Oculus viseme weights (T, 15) (:data:`OCULUS_NAMES` order, rows sum to 1) for frames
        ``params`` (T, K) at audio times ``times`` (T,), given the (gestural) phone ``segments``."""
        from .calibration import VISEME_FLOOR, viseme_degrees

        act = viseme_activation(np.asarray(times, dtype=np.float64), segments, self.crossfade_s)
        degrees = viseme_degrees(self.articulation(params), self.rest_width)
        gain = np.ones((len(act), len(OCULUS_NAMES)))
        for v, d in degrees.items():
            gain[:, OCULUS_NAMES.index(v)] = VISEME_FLOOR + (1.0 - VISEME_FLOOR) * d
        w = act * gain
        w[:, 0] = 0.0
        w[:, 0] = np.clip(1.0 - w.sum(axis=1), 0.0, 1.0)
        return w

    def _linear_articulation(self, p: FloatArray) -> Articulation:
        """:class:`Articulation` from the fitted linear measures, relative to the mean face (the
        rest and the closed teeth of a clone without a mesh); no lip-teeth distance (infinite)."""
        from .geometry import Articulation

        m = self.measures(p)
        m0 = self.measures(np.zeros((1, len(self.parameters))))[0]

        def g(name: str, rel: bool = True) -> FloatArray:
            i = self.measure_names.index(name)
            return np.asarray(m[:, i] - (m0[i] if rel else 0.0))

        ap = g("aperture", rel=False)
        return Articulation(
            aperture=ap, width=g("width", rel=False), protrusion=g("protrusion"), jaw_opening=g("jaw_drop"),
            jaw_forward=g("jaw_forward"), compression=np.maximum(0.0, -ap), lip_teeth=np.full(len(p), np.inf),
            corner_out_left=g("corner_left_out"), corner_out_right=g("corner_right_out"),
            upper_raise_left=g("upper_left_up"), upper_raise_right=g("upper_right_up"),
            lower_down_left=g("lower_left_down_rel"), lower_down_right=g("lower_right_down_rel"),
            lower_raise=g("lower_up_rel"),
        )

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
                   report=report, geometry=geometry_of(shape_model, regs))


def geometry_of(shape_model: Any, regions: Mapping[str, Any], **kw: Any) -> Any:
    """The :class:`~lipsync.rigs.geometry.FaceGeometry` of a shape model (``kw``: its options), or
    ``None`` where its mesh lacks a region the measures need."""
    from types import SimpleNamespace

    from .geometry import FaceGeometry

    shape = shape_model
    if not getattr(shape_model, "regions", None):
        shape = SimpleNamespace(**{k: getattr(shape_model, k) for k in ("parameters", "mean", "reconstruct")},
                                regions=regions, basis=getattr(shape_model, "basis", None))
    try:
        return FaceGeometry(shape, **kw)
    except ValueError:
        return None


def _corners(box: FloatArray) -> FloatArray:
    K = box.shape[0]
    bits = (np.arange(2 ** K)[:, None] >> np.arange(K)[None, :]) & 1
    return np.where(bits == 1, box[:, 1], box[:, 0])
