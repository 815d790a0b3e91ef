"""The ``oculus`` target: the 15 Oculus (Meta) Lipsync viseme weights; without rig maps the phone
activation alone (:func:`lipsync.rigs.visemes.viseme_activation`, no articulatory modulation)."""

from __future__ import annotations

from collections.abc import Sequence

from ..segments import Segment
from .maps import RigMaps
from .registry import FloatArray, Target, TargetOutput, register
from .visemes import OCULUS_NAMES, viseme_activation


def convert(params: FloatArray, times: FloatArray, gestures: Sequence[Segment], parameters: Sequence[str],
            rigs: RigMaps | None) -> TargetOutput:
    if rigs is None:
        return TargetOutput("oculus", list(OCULUS_NAMES), times, viseme_activation(times, gestures))
    return TargetOutput("oculus", list(OCULUS_NAMES), times, rigs.oculus(params, times, gestures))


TARGET = register(Target(
    name="oculus", description="oculus (15 viseme weights)", units="0-1 weights, summing to 1",
    columns=lambda _: list(OCULUS_NAMES), convert=convert, rigs="optional",
))
