"""Headless rendering of a clone's face and MP4 encoding.

``Renderer(size, framing, background)`` owns one GL context (pyrender over OSMesa or EGL, see
:mod:`lipsync.render.gl`); :func:`render_mp4` turns a synthesis (trajectories (T, K) at the clone's
frame rate) into an H.264 MP4, with the caller's WAV as AAC. Importing this package loads no GL:
pyrender is imported when the first renderer draws.
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from ..avatar import Avatar, avatar_weights
from ..errors import FieldError, InvalidInput
from ..idle import IdleTrack, idle_track
from ..resample import frame_count, resample
from ..rigs import rigs_for
from .encode import (
    DEFAULT_PRESET,
    AudioSource,
    MediaInfo,
    check_wav,
    finish,
    open_writer,
    probe,
    temp_target,
    wav_bytes,
)
from .gl import Renderer
from .options import (
    DEFAULT_BACKGROUND,
    DEFAULT_FRAMING,
    DEFAULT_SIZE,
    FPS_CHOICES,
    MAX_SIZE,
    MIN_SIZE,
    RenderOptions,
    validate_options,
)

__all__ = [
    "DEFAULT_BACKGROUND", "DEFAULT_FRAMING", "DEFAULT_SIZE", "FPS_CHOICES", "MAX_SIZE", "MIN_SIZE",
    "MediaInfo", "RenderOptions",
    "RenderResult", "Renderer", "check_wav", "probe", "render_mp4",
    "shared_renderer", "validate_options", "warm_up", "wav_bytes",
]

def drive_avatar(avatar: Avatar, clone: Any, params: np.ndarray, fps: float, gestures: Sequence[Any],
                 track: IdleTrack | None) -> np.ndarray:
    """Morph weights (N, K) of ``avatar`` for the clone's trajectories ``params`` (N, P) at ``fps``:
    the clone's ARKit (or, for viseme-only avatars, Oculus; ``gestures`` are the phone segments)
    output, plus the idle ``track``'s blinks and gaze."""
    rigs = rigs_for(clone)
    if rigs is None:
        raise InvalidInput("the clone cannot drive an avatar: it has no shape model",
                           [FieldError("clone/shape", "missing")])
    arkit = rigs.arkit(params)
    oculus = None
    if avatar.drives_mouth_with == "oculus":
        times = np.arange(len(params)) / fps
        oculus = rigs.oculus(params, times, list(gestures)) if gestures else None
        if oculus is None:
            # No phone segments: the open vowel scaled by the inner-lip aperture (mm over the open
            # vowel's calibrated span), the rest silence.
            from ..rigs.calibration import SPAN_MM

            aperture = rigs.articulation(params).aperture
            opening = np.clip(aperture / SPAN_MM["open_vowel"], 0.0, 1.0)
            oculus = np.zeros((len(params), 15))
            oculus[:, 10], oculus[:, 0] = opening, 1 - opening
    return avatar_weights(avatar, arkit, oculus, None if track is None else track.blink[: len(params)],
                          None if track is None else track.gaze[: len(params)])


_shared: Renderer | None = None
_shared_lock = threading.Lock()


def shared_renderer() -> Renderer:
    """The process's renderer (created on first use, reused by every later request)."""
    global _shared
    with _shared_lock:
        if _shared is None or _shared._closed:
            _shared = Renderer()
            # Free the context before interpreter shutdown tears PyOpenGL down under it.
            atexit.register(_shared.close)
        return _shared


def warm_up(size: int | None = None, framing: str | None = None,
            background: Sequence[int] | None = None) -> None:
    """Create this process's renderer and its GL context ahead of the first request (called by
    the service's render workers once they are spawned). None keeps the defaults."""
    r = shared_renderer()
    bg = None if background is None else (int(background[0]), int(background[1]), int(background[2]))
    r.configure(size=size, framing=framing, background=bg)
    r.warm_up()


@dataclass(frozen=True)
class RenderResult:
    """``frames`` written at ``fps``; ``duration`` = frames / fps (s); ``seconds`` wall time spent."""

    path: Path | None
    frames: int
    fps: int
    size: int
    duration: float
    audio: bool
    seconds: float


def render_mp4(clone: Any, synthesis: Any, out: str | os.PathLike[str] | IO[bytes], *,
               size: int = DEFAULT_SIZE,
               fps: int = 50, framing: str = DEFAULT_FRAMING,
               background: tuple[int, int, int] = DEFAULT_BACKGROUND,
               audio_wav: AudioSource | None = None, renderer: Renderer | None = None,
               preset: str = DEFAULT_PRESET, crf: int = 20,
               duration: float | None = None, idle: bool = True, seed: int = 0,
               avatar: Avatar | None = None) -> RenderResult:
    """Render ``synthesis`` (``frames`` (T, K) at ``frame_rate`` Hz) of ``clone`` to an MP4 at
    ``out`` (a path, written to a temporary sibling and renamed, or a binary file object).

    The video has ``round(duration * fps)`` frames, halves rounding up (trajectories resampled by
    :func:`lipsync.resample.resample`), so its
    duration equals the labels' within half a frame; ``duration`` is the labels' end (s), by
    default ``T / frame_rate`` (itself within half a trajectory frame of it, so pass the labels'
    end where known: at 60 fps the two roundings could add up to more than one video frame).
    ``audio_wav`` (path, bytes or file; a WAV within :data:`lipsync.render.encode.AUDIO_TOLERANCE`
    s of that duration, else :class:`lipsync.errors.BadAudio`) is muxed as AAC, padded/trimmed to
    the video; both start at 0.
    Bad options raise :class:`lipsync.errors.InvalidInput` naming the field. ``preset`` and ``crf``
    are x264's speed/size trade-off and quality (see docs/rendering.md for measured figures).
    ``idle`` adds the idle behaviour of :func:`lipsync.idle.idle_track` (blinks, gaze, head
    motion), the same for the same ``seed``. ``avatar`` (:func:`lipsync.avatar.load_avatar`) draws
    the caller's avatar instead of the clone's face, driven by the clone's ARKit (or Oculus) output."""
    t0 = time.perf_counter()
    opts = validate_options(size=size, fps=fps, framing=framing, background=background)
    frames = np.asarray(synthesis.frames, np.float64)
    rate = float(synthesis.frame_rate)
    if duration is not None and not (np.isfinite(duration) and 0 < duration <= len(frames) / rate + 1.0):
        raise InvalidInput("the duration does not fit the trajectories",
                           [FieldError("duration", f"{duration!r} s for {len(frames)} frames at {rate} Hz")])
    # One resampler for the whole product (lipsync.resample, the one the API's frame_rate uses), so a
    # rendered face and the trajectories a client asked at that rate move alike.
    labels_end = (len(frames) / rate if duration is None else float(duration)) if rate > 0 else 0.0
    n = frame_count(labels_end, opts.fps)
    if frames.ndim != 2 or n == 0 or not np.all(np.isfinite(frames)) or not rate > 0:
        raise InvalidInput("nothing to render: the trajectories are empty or not finite",
                           [FieldError("frames", f"shape {frames.shape} at {rate} Hz gives {n} video frames"
                                                 if frames.ndim == 2 and n == 0 else
                                                 "expected finite (T, K) values, T > 0")])
    work = Path(tempfile.mkdtemp(prefix="lipsync-render-"))
    try:
        audio = None if audio_wav is None else check_wav(audio_wav, labels_end, work)
        _, params = resample(frames, rate, opts.fps, labels_end, check=False)  # n frames
        r = renderer or shared_renderer()
        tmp, final = temp_target(out)
        try:
            writer = open_writer(tmp, opts.size, opts.fps, n, audio, preset=preset, crf=crf)
            try:
                track = idle_track(n / opts.fps, opts.fps, seed, n_frames=n) if idle else None
                if avatar is None:
                    frames_it = r.frames(clone, params, options=opts, idle=track)
                else:
                    gestures = getattr(synthesis, "gestures", [])
                    w = drive_avatar(avatar, clone, params, opts.fps, gestures, track)
                    head = None if track is None else track.head
                    frames_it = r.avatar_frames(avatar, w, head, options=opts)
                for frame in frames_it:
                    writer.send(frame)
            finally:
                writer.close()
            finish(tmp, final, out)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return RenderResult(path=final, frames=n, fps=opts.fps, size=opts.size, duration=n / opts.fps,
                        audio=audio is not None, seconds=time.perf_counter() - t0)
