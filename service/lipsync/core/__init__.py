"""The service core, one module per job (docs/DESIGN.md has the map):

==============  =====================================================================
module          owns
==============  =====================================================================
``types``       request / result dataclasses, :class:`Prepared`
``prepare``     the one normaliser (:class:`Normaliser`): every check of a request
``cache``       the synthesis cache (LRU with a doorkeeper)
``pool``        the render pool: spawned worker processes and their supervisor
``metrics``     Prometheus metrics of one service
``audio``       base64 audio and the WAV check of render requests
``service``     :class:`LipsyncService`: the operations, wiring the parts above
==============  =====================================================================

This package re-exports the names callers use (``from lipsync.core import LipsyncService``).
"""

from ..clone.discovery import discover_clones, load_checked_clones
from .audio import check_wav, decode_base64_audio
from .metrics import Metrics
from .pool import RenderPool
from .prepare import MIN_MODEL_FRAMES, Normaliser, StreamPhones
from .service import LipsyncService, phone_gestures, resample_frames
from .types import (
    Boundaries,
    BoundaryRequest,
    LabelText,
    PhoneBoundary,
    PhoneLike,
    PhoneSpec,
    Prepared,
    RenderRequest,
    RenderResult,
    SpeakerInfo,
    TimedPhones,
    Trajectory,
    TrajectoryChunk,
    TrajectoryHeader,
    TrajectoryRequest,
    Utterance,
)

__all__ = [
    "MIN_MODEL_FRAMES",
    "Boundaries",
    "BoundaryRequest",
    "LabelText",
    "LipsyncService",
    "Metrics",
    "Normaliser",
    "PhoneBoundary",
    "PhoneLike",
    "PhoneSpec",
    "Prepared",
    "RenderPool",
    "RenderRequest",
    "RenderResult",
    "SpeakerInfo",
    "StreamPhones",
    "TimedPhones",
    "Trajectory",
    "TrajectoryChunk",
    "TrajectoryHeader",
    "TrajectoryRequest",
    "Utterance",
    "check_wav",
    "decode_base64_audio",
    "discover_clones",
    "load_checked_clones",
    "phone_gestures",
    "resample_frames",
]
