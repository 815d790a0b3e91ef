"""The ``arkit`` target: the 52 ARKit blendshape weights of :meth:`lipsync.rigs.maps.RigMaps.arkit`."""

from __future__ import annotations

from collections.abc import Sequence

from ..segments import Segment
from .maps import ARKIT_NAMES, RigMaps
from .registry import FloatArray, Target, TargetOutput, register


def convert(params: FloatArray, times: FloatArray, gestures: Sequence[Segment], parameters: Sequence[str],
            rigs: RigMaps | None) -> TargetOutput:
    assert rigs is not None  # the registry refuses a clone without rig maps (rigs="required")
    return TargetOutput("arkit", list(ARKIT_NAMES), times, rigs.arkit(params))


TARGET = register(Target(
    name="arkit", description="arkit (52 blendshape weights)", units="0-1 weights",
    columns=lambda _: list(ARKIT_NAMES), convert=convert, rigs="required",
))
