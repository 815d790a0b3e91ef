"""The rig maps of a loaded clone (:func:`rigs_for`): its stored :class:`~lipsync.rigs.maps.RigMaps`
(or maps fitted from its shape model) with the clone's :class:`~lipsync.rigs.geometry.FaceGeometry`
attached: the rest posture from its control model, the upper incisors from its appearance model."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from ..segments import Segment
from .maps import FloatArray, RigMaps, fit_rig_maps, geometry_of


def rigs_for(clone: Any) -> RigMaps | None:
    """The clone's rig maps with its mesh geometry attached: its ``rigs`` component (else maps fitted
    from its ``shape`` component), with the :class:`~lipsync.rigs.geometry.FaceGeometry` of its
    shape model (rest = its pause posture, upper incisors from its appearance model's teeth); kept
    in ``clone.extra["rigs"]``. ``None`` without either component."""
    extra = getattr(clone, "extra", None)
    if isinstance(extra, dict) and isinstance(extra.get("rigs"), RigMaps):
        return extra["rigs"]  # type: ignore[no-any-return]
    rigs = getattr(clone, "rigs", None)
    shape = getattr(clone, "shape", None)
    if shape is None:
        return rigs if isinstance(rigs, RigMaps) else None
    if not isinstance(rigs, RigMaps):
        rigs = fit_rig_maps(shape)
    geometry = geometry_of(shape, getattr(shape, "regions", {}) or {}, rest=rest_params(clone),
                         upper_incisor=_upper_incisor(clone))
    out = replace(rigs, geometry=geometry)
    if isinstance(extra, dict):
        extra["rigs"] = out
    return out


def rest_params(clone: Any, system: str = "phmm") -> FloatArray | None:
    """The clone's rest posture (K,): the middle frame of a 1-s pause its control model synthesizes
    (``system``, else its first), or ``None`` when it cannot."""
    control = getattr(clone, "control", None)
    if control is None:
        return None
    systems = list(getattr(control, "systems", []) or [])
    name = system if system in systems or not systems else systems[0]
    try:
        syn = control.synthesize([Segment("pau", 0.0, 1.0)], name)
    except Exception:  # noqa: BLE001 - a control model that cannot: the mean face is the rest
        return None
    frames = np.asarray(syn.frames, dtype=np.float64)
    return frames[len(frames) // 2] if len(frames) else None


def _upper_incisor(clone: Any) -> FloatArray | None:
    """The upper incisors' edge (3,) mm of the clone's appearance model (its inner mouth's lowest
    head-fixed vertex within 1.5 mm of the midline), or ``None``."""
    mouth = getattr(getattr(clone, "appearance", None), "mouth", None)
    if mouth is None:
        return None
    v = np.asarray(mouth.vertices, dtype=np.float64)
    idx = np.arange(len(v))
    cand = idx[(np.asarray(mouth.jaw_weight) == 0) & (idx >= len(mouth.loop)) & (np.abs(v[:, 0]) < 1.5)]
    return v[cand[np.argmin(v[cand, 1])]] if cand.size else None
