"""Articulatory measures of meshes: the measured points of a face mesh (:class:`Landmarks`,
:func:`find_landmarks`) and the measures (mm) taken on them (:data:`MEASURES`, :func:`measure`),
read by the rig maps (:mod:`.maps`) and the mesh geometry (:mod:`.geometry`)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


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

def measure(meshes: FloatArray, landmarks: Landmarks) -> FloatArray:
    """All :data:`MEASURES` of meshes (N, V, 3) -> (N, len(MEASURES)) mm, in :data:`MEASURES` order."""
    v = np.asarray(meshes, dtype=np.float64)
    return np.stack([f(v, landmarks) for f in MEASURES.values()], axis=1)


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
