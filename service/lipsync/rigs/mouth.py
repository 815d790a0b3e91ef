"""The ``mouth`` target: four articulatory distances in millimetres per frame, for 2D avatars,
Live2D models and robots (and to check the geometry): ``lip_aperture`` (inner-lip midline gap),
``mouth_width`` (corner to corner), ``lip_protrusion`` (relative to the rest posture) and
``jaw_opening`` (the lower incisors' drop below closed teeth), measured on the clone's reconstructed
mesh (:class:`lipsync.rigs.geometry.Articulation`)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..errors import FieldError, InvalidInput
from ..segments import Segment
from .maps import RigMaps
from .registry import FloatArray, Target, TargetOutput, register

#: Column -> :class:`lipsync.rigs.geometry.Articulation` field.
COLUMNS: dict[str, str] = {
    "lip_aperture": "aperture",
    "mouth_width": "width",
    "lip_protrusion": "protrusion",
    "jaw_opening": "jaw_opening",
}


def convert(params: FloatArray, times: FloatArray, gestures: Sequence[Segment], parameters: Sequence[str],
            rigs: RigMaps | None) -> TargetOutput:
    if rigs is None or rigs.geometry is None:
        raise InvalidInput("this speaker's clone has no shape model to measure the mouth on",
                           [FieldError("target", "mouth needs a clone with a shape model")])
    a = rigs.articulation(params)
    frames = np.stack([np.asarray(getattr(a, f), dtype=np.float64) for f in COLUMNS.values()], axis=1)
    return TargetOutput("mouth", list(COLUMNS), times, frames.reshape(len(times), len(COLUMNS)))


TARGET = register(Target(
    name="mouth", description="mouth (aperture, width, protrusion, jaw opening in mm)", units="mm",
    columns=lambda _: list(COLUMNS), convert=convert, rigs="required",
))
