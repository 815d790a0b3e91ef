"""The ``azure`` target: Azure viseme events, one per phone at its gestural onset (the time the face
starts the gesture, on the audio clock), consecutive equal ids merged; no frame columns."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..segments import Segment
from .maps import RigMaps
from .registry import FloatArray, Target, TargetOutput, VisemeEvent, register


def azure_events(segments: Sequence[Segment]) -> list[VisemeEvent]:
    """Azure viseme events of the (gestural) ``segments``: one per phone, id from
    ``lipsync.phones.info(phone).azure``, at the segment start clamped to >= 0, repeats merged."""
    from ..phones import info

    out: list[VisemeEvent] = []
    for s in segments:
        vid = int(info(s.phone).azure)
        t = max(0.0, float(s.start))
        if out and out[-1].viseme_id == vid:
            continue
        if out and t <= out[-1].offset:
            out[-1] = VisemeEvent(vid, out[-1].offset)  # a gesture that starts no later replaces it
            continue
        out.append(VisemeEvent(vid, t))
    return out


def convert(params: FloatArray, times: FloatArray, gestures: Sequence[Segment], parameters: Sequence[str],
            rigs: RigMaps | None) -> TargetOutput:
    return TargetOutput("azure", [], times, np.zeros((len(times), 0)), azure_events(gestures))


TARGET = register(Target(
    name="azure", description="azure (viseme id events)", units="viseme ids 0-21 at 100-ns ticks",
    columns=lambda _: [], convert=convert, events=True,
))
