"""Rig targets: the clone's articulatory parameters as other avatars' controls (ARKit blendshapes,
Oculus visemes, Azure viseme events, mouth distances in mm, 3D landmarks).

- :mod:`.registry` owns the target names (:class:`Target`, :func:`register`, :func:`get`);
- :mod:`.maps` the rig maps (:class:`RigMaps`, :func:`fit_rig_maps`), :mod:`.attach` those of a
  loaded clone (:func:`rigs_for`); :mod:`.visemes` the phone-driven viseme activation;
- :mod:`.measures` the measured points and measures of a mesh, :mod:`.geometry` the physical
  articulation on the reconstructed mesh, :mod:`.calibration` the rigs'
  physical spans;
- one module per target (:mod:`.parameters`, :mod:`.arkit`, :mod:`.oculus`, :mod:`.azure`,
  :mod:`.mouth`, :mod:`.landmarks`), each
  registering its :class:`Target` when imported. The imports below are the list of built-in targets:
  adding a target is one new module plus one import line here.

This module keeps the service's entry points (:func:`check_target`, :func:`target_output`,
:func:`convert_trajectory`) and ``python -m lipsync.rigs CLONE_DIR``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..segments import Segment

# isort: off
# The built-in targets, registered in this order (the order of TARGETS and of the error messages).
from . import parameters as parameters_target, arkit, oculus, azure, mouth, landmarks  # noqa: F401
# isort: on
from . import registry
from .attach import rest_params, rigs_for
from .azure import azure_events
from .calibration import describe
from .maps import (
    ARKIT_NAMES,
    ARKIT_RULES,
    CLOSED_AT_RANGE_END,
    FORMAT,
    NEUTRAL_SCALED,
    ORTHOGONAL,
    RigMaps,
    ShapeLike,
    fit_rig_maps,
    parameter_box,
)
from .measures import MEASURE_DOCS, MEASURES, Landmarks, find_landmarks, measure
from .registry import FloatArray, Target, TargetOutput, VisemeEvent
from .visemes import OCULUS_NAMES, OCULUS_VOWELS, viseme_activation, visible_segments

#: The built-in target names (:func:`registry.names` also lists the ones registered later).
TARGETS: tuple[str, ...] = registry.names()


def check_target(target: str | None, field_name: str = "target") -> str:
    """``target`` (default ``parameters``) or :class:`lipsync.errors.InvalidInput` naming the field
    and the registered targets."""
    return registry.get(target, field_name).name


def target_output(target: str, params: FloatArray, times: FloatArray, gestures: Sequence[Segment],
                  parameters: Sequence[str], rigs: RigMaps | None,
                  segments: Sequence[Segment] | None = None) -> TargetOutput:
    """Convert parameter frames ``params`` (T, K) at audio ``times`` (T,) to ``target``, using the
    (gestural) phone segments ``gestures`` for the phone-dependent rigs; with the acoustic
    ``segments`` too, the phones' viseme segments are the gestures kept near the acoustic boundaries
    (:func:`lipsync.rigs.visemes.visible_segments`). A target that requires rig maps (``arkit``)
    raises :class:`lipsync.errors.InvalidInput` without ``rigs``; ``oculus`` without ``rigs`` is the
    phone activation alone (no articulatory modulation)."""
    t = registry.get(target)
    registry.check_rigs(t, rigs)
    p = np.asarray(params, dtype=np.float64)
    tm = np.asarray(times, dtype=np.float64)
    shown = list(gestures) if segments is None else visible_segments(segments, gestures)
    return t.convert(p, tm, shown, list(parameters), rigs if t.rigs != "none" else None)


def convert_trajectory(clone: Any, target: str | None, frames: FloatArray, rate: float, fps: float,
                       duration: float, gestures: Sequence[Segment],
                       segments: Sequence[Segment] | None = None) -> TargetOutput:
    """A synthesis (``frames`` (T, K) at ``rate``, gestural segments; ``segments`` the acoustic
    phones, see :func:`target_output`) as ``target`` at ``fps`` on the audio clock:
    :func:`lipsync.resample.resample` (the caller checks ``fps``), then :func:`target_output` with
    the clone's rig maps (:func:`rigs_for`) where the target reads them."""
    from ..resample import frame_times, resample

    t = registry.get(target)
    x = np.asarray(frames, dtype=np.float64)
    if abs(float(rate) - float(fps)) < 1e-9:
        times = frame_times(len(x), rate)
    else:
        times, x = resample(x, rate, fps, duration, check=False)
    rigs = rigs_for(clone) if t.rigs != "none" else None
    return target_output(t.name, x, times, gestures, list(clone.parameters), rigs, segments)


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m lipsync.rigs CLONE_DIR``: print the ARKit calibration and the clone's rest
    posture (rigs fitted from its shape model when it stores none)."""
    import sys

    from ..clone import load_clone

    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 1:
        raise SystemExit("usage: python -m lipsync.rigs CLONE_DIR")
    clone = load_clone(args[0])
    rigs = rigs_for(clone)
    if rigs is None:
        raise SystemExit(f"{args[0]}: no rigs and no shape model")
    print(describe(rigs))


__all__ = [
    "ARKIT_NAMES", "ARKIT_RULES", "CLOSED_AT_RANGE_END", "FORMAT", "MEASURES", "MEASURE_DOCS",
    "NEUTRAL_SCALED", "OCULUS_NAMES", "OCULUS_VOWELS", "ORTHOGONAL", "TARGETS", "Landmarks", "RigMaps",
    "ShapeLike", "Target",
    "TargetOutput", "VisemeEvent", "azure_events", "check_target", "convert_trajectory", "describe",
    "find_landmarks", "fit_rig_maps", "main", "measure", "parameter_box", "registry",
    "rest_params", "rigs_for",
    "target_output", "viseme_activation", "visible_segments",
]
