"""The ``landmarks`` target: named 3D feature points (the MPEG-4 facial feature points of the lips,
jaw, chin and nose, :data:`lipsync.rigs.geometry.LANDMARKS`) in millimetres, columns ``<name>.x``,
``<name>.y``, ``<name>.z`` per point. Each point is a vertex of the clone's reconstructed mesh, in
the frame of the mesh ``/v1/export`` animates (glTF positions are these / 1000, metres)."""

from __future__ import annotations

from collections.abc import Sequence

from ..errors import FieldError, InvalidInput
from ..segments import Segment
from .geometry import LANDMARKS
from .maps import RigMaps
from .registry import FloatArray, Target, TargetOutput, register

#: The columns: ``x, y, z`` of each point, :data:`LANDMARKS` order.
COLUMNS: list[str] = [f"{name}.{axis}" for name in LANDMARKS for axis in "xyz"]


def convert(params: FloatArray, times: FloatArray, gestures: Sequence[Segment], parameters: Sequence[str],
            rigs: RigMaps | None) -> TargetOutput:
    if rigs is None or rigs.geometry is None:
        raise InvalidInput("this speaker's clone has no shape model to take landmarks from",
                           [FieldError("target", "landmarks needs a clone with a shape model")])
    pts = rigs.geometry.landmarks(params)  # (T, N, 3)
    return TargetOutput("landmarks", list(COLUMNS), times, pts.reshape(len(pts), -1))


TARGET = register(Target(
    name="landmarks", description="landmarks (MPEG-4 feature points, x y z in mm, mesh frame)",
    units="mm (glTF mesh frame x 1000)", columns=lambda _: list(COLUMNS), convert=convert, rigs="required",
))
