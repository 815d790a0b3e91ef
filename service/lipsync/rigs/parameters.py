"""The ``parameters`` target: the clone's own articulatory parameters, unchanged."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..segments import Segment
from .maps import RigMaps
from .registry import FloatArray, Target, TargetOutput, register


def convert(params: FloatArray, times: FloatArray, gestures: Sequence[Segment], parameters: Sequence[str],
            rigs: RigMaps | None) -> TargetOutput:
    return TargetOutput("parameters", list(parameters), times, np.asarray(params, dtype=np.float64))


TARGET = register(Target(
    name="parameters", description="parameters (the clone's own)", units="the clone's parameter units",
    columns=list, convert=convert,
))
