"""Render options and their validation, and resampling of trajectories to the video frame rate."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..appearance.camera import FRAMINGS
from ..errors import FieldError, InvalidInput

MIN_SIZE, MAX_SIZE, DEFAULT_SIZE = 256, 1080, 512
FPS_CHOICES = (25, 30, 50, 60)
DEFAULT_BACKGROUND = (40, 44, 52)
#: The whole head (lipsync.appearance.head), chin to crown.
DEFAULT_FRAMING = "head"


@dataclass(frozen=True)
class RenderOptions:
    """``size`` square frame side in px (even, 256..1080); ``fps`` one of :data:`FPS_CHOICES`;
    ``framing`` a key of :data:`lipsync.appearance.FRAMINGS`; ``background`` RGB 0..255."""

    size: int = DEFAULT_SIZE
    fps: int = 50
    framing: str = DEFAULT_FRAMING
    background: tuple[int, int, int] = DEFAULT_BACKGROUND


def validate_options(size: object = DEFAULT_SIZE, fps: object = 50, framing: object = DEFAULT_FRAMING,
                     background: object = DEFAULT_BACKGROUND) -> RenderOptions:
    """Check every option, raising one :class:`InvalidInput` that names each bad field."""
    errors: list[FieldError] = []
    size_i, fps_i = DEFAULT_SIZE, 50
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)):
        errors.append(FieldError("size", f"must be an integer number of pixels, got {size!r}"))
    elif not MIN_SIZE <= int(size) <= MAX_SIZE:
        errors.append(FieldError("size", f"{size} is outside {MIN_SIZE}..{MAX_SIZE} px"))
    elif int(size) % 2:
        errors.append(FieldError("size", f"{size} is odd: H.264 yuv420p needs even dimensions"))
    else:
        size_i = int(size)
    if isinstance(fps, bool) or not isinstance(fps, (int, float, np.integer, np.floating)) \
            or float(fps) not in FPS_CHOICES:
        errors.append(FieldError("fps", f"{fps!r} is not one of {', '.join(map(str, FPS_CHOICES))}"))
    else:
        fps_i = int(float(fps))
    if framing not in FRAMINGS:
        errors.append(FieldError("framing", f"{framing!r} is not one of {', '.join(sorted(FRAMINGS))}"))
    bg: tuple[int, int, int] = DEFAULT_BACKGROUND
    if not isinstance(background, Sequence) or isinstance(background, str) or len(background) != 3 or not all(
            isinstance(c, (int, np.integer)) and not isinstance(c, bool) and 0 <= int(c) <= 255
            for c in background):
        errors.append(FieldError("background", f"must be three integers 0..255 (r, g, b), "
                                               f"got {background!r}"))
    else:
        bg = (int(background[0]), int(background[1]), int(background[2]))
    if errors:
        raise InvalidInput(f"{len(errors)} invalid render option(s)", errors)
    return RenderOptions(size=size_i, fps=fps_i, framing=str(framing), background=bg)
