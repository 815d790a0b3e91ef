"""Trajectory resampling to the caller's frame rate, on the audio clock, offline or incrementally.

The clock. Frame ``i`` of a trajectory at ``rate`` frames per second describes the face at audio time
``i / rate`` seconds (the audio's first sample is time 0); a trajectory covering ``duration`` seconds
has ``T = round(duration * rate)`` frames, as :meth:`lipsync.control.ControlModel.synthesize`
produces (docs/DESIGN.md, "Control"). Resampling keeps that clock: output frame ``j`` is the
trajectory evaluated at ``j / fps``, so a frame and the audio sample it belongs with share one
timestamp whatever the two rates.

Method. Both steps are *local* so that the streaming path (:class:`Resampler` fed chunk by chunk)
gives exactly the offline result (:func:`resample`, the same class fed once) away from nothing at
all: every output frame depends on a fixed, small neighbourhood of source frames.

1. When ``fps < rate``, an anti-aliasing low-pass: a linear-phase FIR (Hamming-windowed sinc,
   cut-off 0.9 x the output Nyquist frequency, ``scipy.signal.firwin``) with the end frames
   replicated (Oppenheim & Schafer, *Discrete-Time Signal Processing*, 3rd ed., sections 4.6 and
   7.5: decimation and the window method).
2. Catmull-Rom cubic interpolation (Catmull & Rom 1974; Keys 1981, eq. 15 with a = -1/2): C1,
   passes through every source frame, needs the two frames either side of the output time; the
   end frames are replicated, and times past the last source frame hold its value.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import FieldError, InvalidInput

#: The frame rates a caller may ask for (frames per second).
MIN_FPS = 24.0
MAX_FPS = 120.0


def check_fps(fps: float, field: str = "fps") -> float:
    """``fps`` as a float, or :class:`InvalidInput` (naming ``field``) when it is not a finite
    number in [:data:`MIN_FPS`, :data:`MAX_FPS`]."""
    try:
        value = float(fps)
    except (TypeError, ValueError):
        raise InvalidInput("the frame rate is not a number",
                           [FieldError(field, f"{fps!r} is not a number")]) from None
    if not math.isfinite(value) or not MIN_FPS <= value <= MAX_FPS:
        raise InvalidInput(
            f"frame rate {fps} is outside {MIN_FPS:g}-{MAX_FPS:g} fps",
            [FieldError(field, f"must be between {MIN_FPS:g} and {MAX_FPS:g} frames per second")],
        )
    return value


def frame_count(duration: float, rate: float) -> int:
    """Number of frames ``floor(duration * rate + 0.5)`` covering ``duration`` seconds at ``rate``
    fps: halves round up, as the control model counts them (not Python's round-half-even)."""
    return int(math.floor(duration * rate + 0.5))


def frame_times(n_frames: int, rate: float, start_frame: int = 0) -> np.ndarray:
    """Audio-clock timestamps (n_frames,) float64, seconds, of frames ``start_frame ..
    start_frame + n_frames - 1`` at ``rate`` fps: ``i / rate``."""
    return (start_frame + np.arange(n_frames, dtype=np.float64)) / float(rate)


def antialias_taps(rate: float, fps: float) -> np.ndarray:
    """FIR taps (N,) (odd N, unit DC gain) of the anti-aliasing low-pass for ``rate`` -> ``fps``;
    ``[1.0]`` when no filtering is needed (``fps >= rate``)."""
    if fps >= rate:
        return np.ones(1)
    # Imported here: scipy.signal takes about a second to import, and only down-sampling needs it.
    from scipy.signal import firwin

    half = int(math.ceil(4.0 * rate / fps))
    return np.asarray(firwin(2 * half + 1, 0.9 * fps / 2.0, fs=rate), dtype=np.float64)


def catmull_rom(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray, p3: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Catmull-Rom value between ``p1`` and ``p2`` at fraction ``u`` (M,) in [0, 1); ``p*`` (M, D).
    Keys (1981) eq. 15 with a = -1/2. Returns (M, D)."""
    u = u[:, None]
    return 0.5 * (2.0 * p1 + (p2 - p0) * u + (2.0 * p0 - 5.0 * p1 + 4.0 * p2 - p3) * u ** 2
                  + (3.0 * (p1 - p2) + p3 - p0) * u ** 3)


class Resampler:
    """Incremental resampler from ``rate`` to ``fps`` (checked by :func:`check_fps` unless
    ``check=False``: the caller enforces its own range) on the audio clock. :meth:`push` source
    frames (n, D) in order, get every output frame that they determine; :meth:`finish` gives the
    rest. Output frame ``j`` has timestamp ``j / fps``."""

    def __init__(self, rate: float, fps: float, check: bool = True) -> None:
        self.rate = float(rate)
        self.fps = check_fps(fps) if check else float(fps)
        self.taps = antialias_taps(self.rate, self.fps)
        self._half = (len(self.taps) - 1) // 2
        self._src: list[np.ndarray] = []
        self._n_src = 0
        self._n_out = 0
        self._dim: int | None = None

    @property
    def latency_frames(self) -> int:
        """Source frames past an output time that must have arrived before it is emitted."""
        return self._half + 2

    def push(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Add source frames (n, D); returns ``(times (M,), frames (M, D))`` newly determined."""
        x = np.asarray(frames, dtype=np.float64)
        if x.ndim != 2:
            raise ValueError(f"frames must be (n, D), got shape {x.shape}")
        if self._dim is None:
            self._dim = x.shape[1]
        elif x.shape[1] != self._dim:
            raise ValueError(f"frames have {x.shape[1]} columns, expected {self._dim}")
        if len(x):
            self._src.append(x)
            self._n_src += len(x)
        # Output j needs filtered frames up to floor(j * rate / fps) + 2, each needing `half` more.
        last_ok = self._n_src - 1 - self.latency_frames
        n_ready = int(math.floor(last_ok * self.fps / self.rate)) + 1 if last_ok >= 0 else 0
        return self._emit(max(n_ready, self._n_out))

    def finish(self, duration: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The remaining output frames up to ``round(duration * fps)`` (default duration: source
        frames / rate), replicating the last source frame past its time."""
        if duration is None:
            duration = self._n_src / self.rate
        return self._emit(max(frame_count(duration, self.fps), self._n_out))

    def _emit(self, n_total: int) -> tuple[np.ndarray, np.ndarray]:
        dim = self._dim or 0
        start = self._n_out
        times = frame_times(n_total - start, self.fps, start)
        if n_total <= start or self._n_src == 0:
            return times, np.zeros((len(times), dim))
        src = np.concatenate(self._src, axis=0) if len(self._src) > 1 else self._src[0]
        self._src = [src]
        s = times * (self.rate)
        s = np.minimum(s, self._n_src - 1)
        i1 = np.floor(s).astype(np.int64)
        u = s - i1
        idx = np.stack([i1 - 1, i1, i1 + 1, i1 + 2])  # (4, M) source frames of the cubic
        lo = int(idx.min()) - self._half
        hi = int(idx.max()) + self._half
        pad = np.clip(np.arange(lo, hi + 1), 0, self._n_src - 1)
        seg = src[pad]
        if self._half:
            filt = np.stack([np.convolve(seg[:, d], self.taps, mode="valid") for d in range(dim)], axis=1)
        else:
            filt = seg
        # filt[k] is the filtered source frame lo + half + k; clamp each index like the padding did.
        base = lo + self._half
        f = lambda k: filt[np.clip(k, 0, self._n_src - 1) - base]  # noqa: E731
        out = catmull_rom(f(idx[0]), f(idx[1]), f(idx[2]), f(idx[3]), u)
        self._n_out = n_total
        return times, out


def resample(frames: np.ndarray, rate: float, fps: float, duration: float | None = None,
             check: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Resample a trajectory to ``fps`` on the audio clock (see the module docstring).

    ``frames`` (T, D) at ``rate`` fps, frame ``i`` at ``i / rate`` s; ``duration`` (seconds, default
    ``T / rate``) sets the output length ``T' = round(duration * fps)``. Returns ``(times (T',),
    frames (T', D))`` with ``times[j] = j / fps``. Equal rates return the frames unchanged."""
    r = Resampler(rate, fps, check)
    t1, y1 = r.push(frames)
    t2, y2 = r.finish(duration)
    t, y = np.concatenate([t1, t2]), np.concatenate([y1, y2], axis=0)
    if duration is not None:  # a stream never takes back a frame it gave; a whole utterance can
        n = frame_count(duration, fps)
        t, y = t[:n], y[:n]
    return t, y
