"""Physical articulation measured on the clone's reconstructed mesh: what every rig target of this
package is computed from (:class:`FaceGeometry`, :class:`Articulation`), and the named feature
points of the ``landmarks`` target (:data:`LANDMARKS`).

Every measure is taken on the mesh the shape model reconstructs from the parameters
(``shape.reconstruct``, its closure component included where it has one), in millimetres in the
mesh frame of :mod:`lipsync.shape.facemesh` (``x`` to the speaker's left, ``y`` up, ``z`` towards the
camera), so the figures are the clone's real movement and mean the same on any clone: nothing is
normalised to a clone's own range.

- ``aperture``: inner-lip midline gap, :data:`lipsync.rigs.measures.MEASURES` ``aperture`` (upper minus
  lower inner-lip midline height);
- ``width``: corner to corner (``MEASURES`` ``width``);
- ``protrusion``: forward movement of the lips relative to the rest posture, the mean of the upper
  lip's (relative to the head) and the lower lip's (relative to the chin: the lower lip rides the
  mandible) (``MEASURES`` ``protrusion`` minus its rest value);
- ``jaw_opening``: the lower incisors' drop below closed teeth: the chin's drop scaled by the ratio
  of the incisors' and the chin's distances to the condyle (opening is a rotation about it), plus the
  mean face's own opening (the shape model's ``anatomy``: ``condyle_mm``, ``jaw_lever_mm``,
  ``jaw_mean_mm``; without it the condyle 100 mm behind the mouth and the teeth closed on the mean
  face, as :func:`lipsync.appearance.mouth.build_mouth` draws them);
- ``jaw_forward``: the chin's advance not explained by the rotation (the jaw's translation),
  relative to rest;
- ``compression``: how far the lips press past contact, ``max(0, -gap)`` of the inner-lip midline
  gap on the *linear* mesh (before the closure component keeps the lips apart; Löfqvist & Gracco
  1997: bilabial gestures aim beyond contact); > 0 only when the lips touch;
- ``lip_teeth``: distance from the upper incisors' edge to the nearest lower-lip vertex within 10 mm
  of the midline (labiodentals put it near 0);
- ``corner_out_left/right``: each lip corner's outward movement relative to rest (spreading > 0);
- ``upper_raise_left/right``: the upper lip's outer contour, each half, raised relative to rest;
- ``lower_down_left/right``: the lower lip's outer contour, each half, lowered relative to the
  chin, relative to rest; ``lower_raise``: the lower lip raised relative to the chin.

Rest = the clone's pause posture (the middle of a synthesized 1-s pause,
:func:`lipsync.rigs.rigs_for`), else the mean face.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .measures import MEASURES, Landmarks, find_landmarks

FloatArray = NDArray[np.float64]

#: Frames reconstructed at once (bounds the memory of a long utterance: 512 x V x 3 floats).
CHUNK = 512
#: Default condyle (mm, mesh frame) and distance of the lower incisors behind the inner lip contour
#: (mm) for a shape model without ``anatomy`` (as the recording recipe and the appearance model put them).
DEFAULT_CONDYLE = (0.0, 20.0, -100.0)
INCISOR_BEHIND_LIPS_MM = 4.0
#: Height of the upper incisal edge below the mouth centre (mm) without anatomy or appearance model
#: (:func:`lipsync.appearance.mouth.build_mouth`).
UPPER_EDGE_BELOW_CENTRE_MM = 0.8

#: The ``landmarks`` target's points: name -> (MPEG-4 feature point, ISO/IEC 14496-2 annex C, what).
LANDMARKS: dict[str, tuple[str, str]] = {
    "upper_lip_inner": ("2.2", "middle of the inner upper-lip contour"),
    "lower_lip_inner": ("2.3", "middle of the inner lower-lip contour"),
    "lip_corner_inner_left": ("2.4", "left corner of the inner lip contour"),
    "lip_corner_inner_right": ("2.5", "right corner of the inner lip contour"),
    "upper_lip_inner_left": ("2.6", "inner upper-lip contour half-way to the left corner"),
    "upper_lip_inner_right": ("2.7", "inner upper-lip contour half-way to the right corner"),
    "lower_lip_inner_left": ("2.8", "inner lower-lip contour half-way to the left corner"),
    "lower_lip_inner_right": ("2.9", "inner lower-lip contour half-way to the right corner"),
    "upper_lip_outer": ("8.1", "middle of the outer upper-lip contour"),
    "lower_lip_outer": ("8.2", "middle of the outer lower-lip contour"),
    "lip_corner_left": ("8.3", "left corner of the outer lip contour"),
    "lip_corner_right": ("8.4", "right corner of the outer lip contour"),
    "upper_lip_outer_left": ("8.5", "outer upper-lip contour half-way to the left corner"),
    "upper_lip_outer_right": ("8.6", "outer upper-lip contour half-way to the right corner"),
    "lower_lip_outer_left": ("8.7", "outer lower-lip contour half-way to the left corner"),
    "lower_lip_outer_right": ("8.8", "outer lower-lip contour half-way to the right corner"),
    "chin_bottom": ("2.1", "bottom of the chin (lowest chin point near the midline)"),
    "chin": ("2.10", "chin boss (most prominent chin point)"),
    "jaw_left": ("2.13", "left corner of the jaw (outermost jaw-line point)"),
    "jaw_right": ("2.14", "right corner of the jaw"),
    "nose_tip": ("9.3", "nose tip (most prominent nose point)"),
}


@dataclass(frozen=True)
class Articulation:
    """Per-frame physical measures, each (T,) mm; see the module docstring."""

    aperture: FloatArray
    width: FloatArray
    protrusion: FloatArray
    jaw_opening: FloatArray
    jaw_forward: FloatArray
    compression: FloatArray
    lip_teeth: FloatArray
    corner_out_left: FloatArray
    corner_out_right: FloatArray
    upper_raise_left: FloatArray
    upper_raise_right: FloatArray
    lower_down_left: FloatArray
    lower_down_right: FloatArray
    lower_raise: FloatArray


#: The measures taken relative to the rest posture (rest subtracted).
RELATIVE = ("protrusion", "jaw_forward", "corner_out_left", "corner_out_right", "upper_raise_left",
            "upper_raise_right", "lower_down_left", "lower_down_right", "lower_raise")


def _region(regions: Mapping[str, Any], name: str) -> NDArray[np.int64]:
    idx = np.asarray(regions.get(name, []), dtype=np.int64)
    if idx.size == 0:
        raise ValueError(f"the shape model's mesh has no {name!r} region")
    return idx


def landmark_vertices(mean: FloatArray, regions: Mapping[str, Any]) -> dict[str, int]:
    """Vertex index of each :data:`LANDMARKS` point on a mesh (neutral ``mean`` (V, 3), its
    ``regions``): contour midpoints are the region's vertex nearest the midline, corners the
    ``lip_corners`` vertices nearest (inner) and farthest (outer) from it on each side, half-way
    points the contour vertex nearest half the corner's ``x``; chin boss / nose tip the most
    forward vertex of ``chin`` / ``nose``, chin bottom the lowest ``chin`` vertex within 5 mm of the
    midline, jaw corners the outermost ``jaw_line`` vertex on each side."""
    x, y, z = mean[:, 0], mean[:, 1], mean[:, 2]
    corners = _region(regions, "lip_corners")
    out: dict[str, int] = {}

    def nearest_x(idx: NDArray[np.int64], target: float) -> int:
        return int(idx[np.argmin(np.abs(x[idx] - target))])

    for side, sign in (("left", 1.0), ("right", -1.0)):
        own = corners[sign * x[corners] > 0]
        if own.size == 0:
            raise ValueError("the lip_corners region needs vertices on both sides of the midline")
        out[f"lip_corner_inner_{side}"] = int(own[np.argmin(np.abs(x[own]))])
        out[f"lip_corner_{side}"] = int(own[np.argmax(np.abs(x[own]))])
    for contour in ("upper_lip_inner", "lower_lip_inner", "upper_lip_outer", "lower_lip_outer"):
        idx = _region(regions, contour)
        out[contour] = nearest_x(idx, 0.0)
        kind = "inner" if contour.endswith("inner") else ""
        for side in ("left", "right"):
            corner = out[f"lip_corner_{kind}_{side}" if kind else f"lip_corner_{side}"]
            out[f"{contour}_{side}"] = nearest_x(idx, 0.5 * float(x[corner]))
    chin = _region(regions, "chin")
    out["chin"] = int(chin[np.argmax(z[chin])])
    mid = chin[np.abs(x[chin]) <= max(5.0, float(np.abs(x[chin]).min()))]
    out["chin_bottom"] = int(mid[np.argmin(y[mid])])
    jaw = _region(regions, "jaw_line")
    for side, sign in (("left", 1.0), ("right", -1.0)):
        own = jaw[sign * x[jaw] > 0]
        if own.size == 0:
            raise ValueError(f"the jaw_line region has no vertex on the {side} side")
        out[f"jaw_{side}"] = int(own[np.argmax(np.abs(x[own]))])
    nose = _region(regions, "nose")
    out["nose_tip"] = int(nose[np.argmax(z[nose])])
    return {name: out[name] for name in LANDMARKS}


def upper_incisor_default(mean: FloatArray, loop: NDArray[np.int64]) -> FloatArray:
    """The upper incisors' edge (3,) mm where :func:`lipsync.appearance.mouth.build_mouth` puts it
    on a neutral face ``mean`` with inner-lip loop ``loop``: below the loop's centre, behind it."""
    lv = mean[loop]
    centre = lv.mean(axis=0)
    return np.array([centre[0], centre[1] - UPPER_EDGE_BELOW_CENTRE_MM,
                     float(np.median(lv[:, 2])) - INCISOR_BEHIND_LIPS_MM])


class FaceGeometry:
    """The measures of :class:`Articulation` and the :data:`LANDMARKS` points of a shape model.

    ``shape``: ``parameters``, ``mean`` (V, 3), ``regions``, ``reconstruct(params (T, K)) -> (T, V,
    3)``, optionally ``basis`` (K, V, 3) (the linear part, for ``compression``), ``mouth_opening``
    and ``anatomy``; ``upper_incisor`` (3,) mm: the upper incisors' edge (default: the anatomy's
    ``upper_incisor_mm``, else :func:`upper_incisor_default`); ``rest`` (K,): the rest posture's
    parameters (default: the mean face, zeros)."""

    def __init__(self, shape: Any, *, upper_incisor: Any = None, rest: Any = None) -> None:
        self.shape = shape
        self.parameters = [str(p) for p in shape.parameters]
        mean = np.asarray(shape.mean, dtype=np.float64)
        regions = getattr(shape, "regions", None) or {}
        self.lm: Landmarks = find_landmarks(mean, regions)
        self.points = landmark_vertices(mean, regions)
        anatomy = dict(getattr(shape, "anatomy", None) or {})
        loop = np.asarray(getattr(shape, "mouth_opening", np.zeros(0)), dtype=np.int64)
        if loop.size < 3:
            loop = np.concatenate([self.lm.upper_inner, self.lm.lower_inner])
        if upper_incisor is None:
            upper_incisor = anatomy.get("upper_incisor_mm")
        self.upper_incisor = (upper_incisor_default(mean, loop) if upper_incisor is None
                              else np.asarray(upper_incisor, dtype=np.float64).reshape(3))
        self.condyle = np.asarray(anatomy.get("condyle_mm", DEFAULT_CONDYLE), dtype=np.float64).reshape(3)
        inc_z = float(np.median(mean[loop, 2])) - INCISOR_BEHIND_LIPS_MM
        self.lever = float(anatomy.get("jaw_lever_mm", inc_z - self.condyle[2]))
        self.jaw_mean = float(anatomy.get("jaw_mean_mm", 0.0))
        self.chin_mean = mean[self.lm.chin].mean(axis=0)
        arm = self.chin_mean - self.condyle  # (3,) condyle -> chin
        if arm[2] <= 1e-6:
            raise ValueError("the chin must lie in front of the condyle")
        self.arm = arm
        near = self.lm.lower_inner.tolist() + _lower_lip_near_midline(mean, regions)
        self.lip_teeth_idx = np.unique(np.asarray(near, dtype=np.int64))
        self.ap_idx = np.concatenate([self.lm.upper_inner, self.lm.lower_inner])
        self.basis = getattr(shape, "basis", None)
        self.mean = mean
        k = len(self.parameters)
        self.rest_params = np.zeros(k) if rest is None else np.asarray(rest, dtype=np.float64).reshape(k)
        self._rest = self._absolute(self.rest_params[None])

    @property
    def rest_width(self) -> float:
        """Mouth width (mm) of the rest posture."""
        return float(self._rest["width"][0])

    # -- outputs

    def articulation(self, params: FloatArray) -> Articulation:
        """:class:`Articulation` of parameter frames ``params`` (T, K)."""
        a = self._absolute(params)
        for name in RELATIVE:
            a[name] = a[name] - self._rest[name][0]
        return Articulation(**a)

    def landmarks(self, params: FloatArray) -> FloatArray:
        """The :data:`LANDMARKS` points (T, N, 3) mm of ``params`` (T, K): vertices of the mesh
        ``shape.reconstruct`` gives (the mesh ``/v1/export`` animates), in :data:`LANDMARKS` order."""
        idx = np.fromiter(self.points.values(), dtype=np.int64)
        p = self._check(params)
        return np.concatenate([self._reconstruct(p[i:i + CHUNK])[:, idx]
                               for i in range(0, len(p), CHUNK)] or [np.zeros((0, len(idx), 3))])

    # -- internals

    def _check(self, params: FloatArray) -> FloatArray:
        p = np.asarray(params, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != len(self.parameters):
            raise ValueError(f"params must be (T, {len(self.parameters)}), got {p.shape}")
        return p

    def _reconstruct(self, p: FloatArray) -> FloatArray:
        return np.asarray(self.shape.reconstruct(p), dtype=np.float64)

    def _absolute(self, params: FloatArray) -> dict[str, FloatArray]:
        p = self._check(params)
        parts = [self._chunk(p[i:i + CHUNK]) for i in range(0, len(p), CHUNK)]
        if not parts:
            return {f.name: np.zeros(0) for f in fields(Articulation)}
        return {k: np.concatenate([d[k] for d in parts]) for k in parts[0]}

    def _chunk(self, p: FloatArray) -> dict[str, FloatArray]:
        v = self._reconstruct(p)
        L = self.lm

        def c(idx: NDArray[np.int64], axis: int) -> FloatArray:
            return np.asarray(v[:, idx, axis].mean(axis=1))

        chin_d = v[:, L.chin].mean(axis=1) - self.chin_mean  # (T, 3) chin displacement
        # Rotation about the condyle by a small angle a: the chin moves (dy, dz) = a (-arm_z, arm_y);
        # the incisors, arm `lever` ahead of the condyle, drop lever / arm_z as far as the chin.
        jaw = self.jaw_mean - chin_d[:, 1] * self.lever / self.arm[2]
        forward = chin_d[:, 2] + chin_d[:, 1] * self.arm[1] / self.arm[2]
        if self.basis is not None:
            basis = np.asarray(self.basis)[:, self.ap_idx]
            lin = self.mean[None, self.ap_idx] + np.einsum("tk,kvd->tvd", p, basis)
            n_up = len(L.upper_inner)
            gap_lin = lin[:, :n_up, 1].mean(axis=1) - lin[:, n_up:, 1].mean(axis=1)
        else:
            gap_lin = MEASURES["aperture"](v, L)
        teeth = np.linalg.norm(v[:, self.lip_teeth_idx] - self.upper_incisor[None, None], axis=2).min(axis=1)
        chin_y = c(L.chin, 1)
        return {
            "aperture": MEASURES["aperture"](v, L),
            "width": MEASURES["width"](v, L),
            "protrusion": MEASURES["protrusion"](v, L),
            "jaw_opening": jaw,
            "jaw_forward": forward,
            "compression": np.maximum(0.0, -gap_lin),
            "lip_teeth": teeth,
            "corner_out_left": c(L.corner_left, 0),
            "corner_out_right": -c(L.corner_right, 0),
            "upper_raise_left": c(L.upper_left, 1),
            "upper_raise_right": c(L.upper_right, 1),
            "lower_down_left": chin_y - c(L.lower_left, 1),
            "lower_down_right": chin_y - c(L.lower_right, 1),
            "lower_raise": MEASURES["lower_up_rel"](v, L),
        }


def _lower_lip_near_midline(mean: FloatArray, regions: Mapping[str, Any]) -> list[int]:
    idx = np.asarray(regions.get("lower_lip", []), dtype=np.int64)
    return idx[np.abs(mean[idx, 0]) < 10.0].tolist()
