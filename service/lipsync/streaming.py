"""Incremental trajectory synthesis: phones in as the TTS front end produces them, frames out as soon
as they are fixed (MLPG over a sliding window with bounded look-ahead).

Why a sliding window is enough. MLPG solves ``R c = r`` with ``R = Wᵀ U⁻¹ W`` banded (Tokuda et al.
2000, eq. (16)); the inverse of a banded positive-definite matrix decays exponentially away from its
diagonal (Demko, Moss & Smith 1984), so frame ``t`` of the full solution depends on the statistics of
frame ``t + n`` only through a weight that shrinks geometrically in ``n``. Solving over the frames
received so far and keeping only the frames at least ``lookahead`` frames before the end of the
window gives the offline trajectory to within that weight; this is the low-latency HMM synthesis of
Astrinaki et al. 2012 (pHTS: a window of phones with a look-ahead) and the time-recursive generation of
Tokuda et al. 1995 (ICASSP, "Speech parameter generation from HMM using dynamic features", section 4,
a fixed-lag approximation). Frames already emitted are never changed: the next window starts at the
first free frame and is *conditioned* on the last ``u = 2L`` emitted frames (their values move to the
right-hand side), so the trajectory stays continuous and the left edge adds no error of its own.

Why a phone look-ahead too. The per-frame statistics (means, precisions) of a context-dependent
phone model depend on the next phone, and in PHMM (Bailly et al. 2009, section 4.3) a phone's
gestural boundaries are its acoustic boundaries shifted by the lag of its (context-dependent) model;
so the statistics of a frame are final only once the phone whose gesture covers it *and its right
context* have arrived. The engine treats frames before ``min(acoustic start, gestural start)`` of the
``lookahead_phones``-th last phone received as final, and fixes frames up to ``lookahead`` frames
before that limit. One more PHMM dependence on the future: every gesture keeps ``min_phone_s``, so a
prefix ending in a short phone has its last gestural boundaries pulled back from its end
(:func:`end_settled`); the gestures ending there, and their ML state durations, change once more
phones arrive, so the limit also stays before the first of them (:attr:`Statistics.settled`).
Latency = ``lookahead_phones`` phones + ``lookahead`` frames; docs/avatars.md gives the measured
trade-off.

One file (over 500 lines) because the math, the engine and the session share one frame layout and
one notion of a settled frame; it imports no protocol.

Pure math (:func:`mlpg_conditioned`) is separate from the engine (:class:`StreamingSynthesizer`),
which takes any ``statistics(segments) -> Statistics`` callable; :func:`control_statistics` adapts
the control model's.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import solveh_banded

from .control.features import WINDOWS, half_width
from .control.mlpg import build_band
from .errors import FieldError, InvalidInput
from .segments import Segment, validate_segments

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Statistics:
    """Per-frame observation statistics of a segment list: ``mean``, ``precision`` (T, K*D) (static,
    Δ, ΔΔ blocks, :mod:`lipsync.control.features` layout) at ``frame_rate``, and the gestural segments
    (one per phone, PHMM: acoustic boundaries shifted by the lags; may equal the acoustic ones).
    ``settled`` (s): the statistics before it do not depend on where the segment list ends (PHMM's
    end clip, :func:`end_settled`); ``inf`` = only the phone look-ahead limits them."""

    mean: FloatArray
    precision: FloatArray
    frame_rate: float
    gestures: Sequence[Segment] = ()
    settled: float = math.inf


@dataclass(frozen=True)
class FrameChunk:
    """Frames fixed by one call: frame indices ``start .. start + len(frames) - 1`` at
    ``frame_rate``; ``times`` (n,) seconds on the audio clock (``index / frame_rate``); ``frames``
    (n, D). ``final`` marks the last chunk of the utterance."""

    start: int
    times: FloatArray
    frames: FloatArray
    final: bool = False

    def __len__(self) -> int:
        return int(self.frames.shape[0])


# --- math ---------------------------------------------------------------------------------------------

def mlpg_conditioned(mean: FloatArray, precision: FloatArray, known: FloatArray,
                     windows: Sequence[FloatArray] = WINDOWS) -> FloatArray:
    """MLPG over a window whose first ``m = len(known)`` frames are fixed.

    ``mean``, ``precision``: (n, K*D) statistics of window frames ``0..n-1``; ``known``: (m, D) the
    values of frames ``0..m-1`` (at least ``u = 2L`` of them unless the window starts at the
    utterance's first frame, or the result is not the conditional optimum).
    Minimises Tokuda et al. 2000 eq. (14) over frames ``m..n-1`` with the known frames held, i.e.
    solves ``R_ff c_f = r_f - R_fk c_k`` with ``R``, ``r`` of eq. (16) built by
    :func:`lipsync.control.mlpg.build_band` (same boundary rule: a window row reaching outside the
    window is dropped, which at ``m >= 2L`` drops only rows that touch no free frame, and every frame
    keeps its static row, so the window's last frame has its static target as at the utterance's
    end). Returns (n - m, D).
    """
    mean = np.asarray(mean, dtype=np.float64)
    precision = np.asarray(precision, dtype=np.float64)
    known = np.asarray(known, dtype=np.float64).reshape(-1, mean.shape[1] // len(windows))
    u = 2 * max(half_width(w) for w in windows)
    m = known.shape[0]
    band, rhs = build_band(precision, mean, windows)
    u1, n, D = band.shape
    if m >= n:
        return np.zeros((0, D))
    # Move the known frames' couplings to the right-hand side: R[i, j] (i < m <= j) sits at
    # band[u + i - j, j] in solveh_banded's upper layout.
    for j in range(m, min(m + u, n)):
        for i in range(max(0, j - u), m):
            rhs[j] -= band[u + i - j, j] * known[i]
    free = band[:, m:, :]
    nf = n - m
    flat_band = free.transpose(0, 2, 1).reshape(u1, D * nf)
    # Zero the couplings between the end of one dimension's block and the start of the next.
    for d in range(1, D):
        for k in range(1, u1):
            flat_band[u1 - 1 - k, d * nf: d * nf + k] = 0.0
    flat_rhs = rhs[m:].T.reshape(D * nf)
    c = solveh_banded(flat_band, flat_rhs, lower=False, check_finite=False)
    return np.asarray(c.reshape(D, nf).T)


def sliding_mlpg(mean: FloatArray, precision: FloatArray, arrivals: Sequence[int], lookahead: int,
                 windows: Sequence[FloatArray] = WINDOWS) -> tuple[FloatArray, list[int]]:
    """Sliding-window MLPG on statistics that arrive in pieces (the math of the engine, for tests).

    ``mean``, ``precision`` (T, K*D); ``arrivals``: increasing frame counts available after each
    step (the last one ``T``). After each step frames up to ``available - lookahead`` are fixed,
    each window conditioned on the last ``2L`` fixed frames; the last step fixes everything.
    Returns the trajectory (T, D) and the number of frames fixed after each step."""
    T = mean.shape[0]
    u = 2 * max(half_width(w) for w in windows)
    D = mean.shape[1] // len(windows)
    out = np.zeros((T, D))
    n_fixed = 0
    fixed_after: list[int] = []
    for k, avail in enumerate(arrivals):
        final = k == len(arrivals) - 1
        target = T if final else max(0, min(avail, T) - lookahead)
        if target > n_fixed:
            a = n_fixed - u if n_fixed >= u else 0
            end = T if final else min(avail, T)
            c = mlpg_conditioned(mean[a:end], precision[a:end], out[a:n_fixed] if a < n_fixed else out[:0],
                                 windows)
            out[n_fixed:target] = c[: target - n_fixed]
            n_fixed = target
        fixed_after.append(n_fixed)
    return out, fixed_after


# --- the engine ---------------------------------------------------------------------------------------

StatisticsFn = Callable[[Sequence[Segment]], Statistics]


@dataclass
class StreamingSynthesizer:
    """Incremental synthesis of one utterance (a pure engine: no threads, no I/O).

    ``statistics(segments) -> Statistics`` gives the per-frame statistics of a segment list (the
    control model's, :func:`control_statistics`); ``lookahead_phones`` (>= 1) and ``lookahead_s``
    (seconds of frames kept unfixed at the end of each window, at least) set the latency; with
    ``tolerance`` (parameter units, ``None`` = off) a frame also waits until the window truncated at
    the stable limit and the window extended past it agree there to within ``tolerance``, at most
    ``max_lookahead_s`` before the stable limit. Call :meth:`feed`
    with each new batch of phones (acoustic times, in order), then :meth:`finish`; each returns a
    :class:`FrameChunk` of the frames fixed by that call (possibly empty). The concatenated chunks
    have ``round(end_of_last_phone * frame_rate)`` frames, like ``ControlModel.synthesize``.
    """

    statistics: StatisticsFn
    frame_rate: float
    lookahead_phones: int = 1
    lookahead_s: float = 0.2
    tolerance: float | None = 1e-3
    max_lookahead_s: float = 1.0
    windows: Sequence[FloatArray] = WINDOWS
    segments: list[Segment] = field(default_factory=list)
    _fixed: list[FloatArray] = field(default_factory=list)
    _n_fixed: int = 0
    _finished: bool = False
    _last: Statistics | None = None

    def __post_init__(self) -> None:
        if self.lookahead_phones < 1:
            raise ValueError("lookahead_phones must be at least 1 (a phone's model depends on the next)")
        self._u = 2 * max(half_width(w) for w in self.windows)

    @property
    def lookahead_frames(self) -> int:
        return int(math.ceil(self.lookahead_s * self.frame_rate))

    @property
    def n_fixed(self) -> int:
        return self._n_fixed

    @property
    def gestures(self) -> Sequence[Segment]:
        """Gestural segments of the last statistics computed (final ones after :meth:`finish`)."""
        return self._last.gestures if self._last is not None else ()

    def feed(self, new: Iterable[Segment]) -> FrameChunk:
        """Add phones (continuing the previous ones in time) and return the frames now fixed."""
        if self._finished:
            raise InvalidInput("the utterance is already finished",
                               [FieldError("phones", "sent after the end")])
        new = list(new)
        if not new:
            return self._chunk(self._n_fixed, np.zeros((0, self._dim())), final=False)
        offset = len(self.segments)
        everything = self.segments + new
        try:
            validate_segments(everything)
        except InvalidInput as exc:
            # Re-raise naming only the faults of the new phones, indexed in the whole stream.
            mine = [e for e in exc.errors if (_index(e.field) or offset) >= offset] or list(exc.errors)
            raise InvalidInput(exc.detail, mine) from None
        self.segments = everything
        return self._advance(final=False)

    def finish(self) -> FrameChunk:
        """Fix every remaining frame (the end of the utterance is known now)."""
        if self._finished:
            raise InvalidInput("the utterance is already finished",
                               [FieldError("phones", "finished twice")])
        if not self.segments:
            raise InvalidInput("no phones were given",
                               [FieldError("phones", "at least one phone is required")])
        self._finished = True
        return self._advance(final=True)

    # -- internals

    def _dim(self) -> int:
        if self._last is not None:
            return self._last.mean.shape[1] // len(self.windows)
        return 0

    def _chunk(self, start: int, frames: FloatArray, final: bool) -> FrameChunk:
        times = (start + np.arange(frames.shape[0], dtype=np.float64)) / self.frame_rate
        return FrameChunk(start=start, times=times, frames=frames, final=final)

    def stable_frames(self, stats: Statistics) -> int:
        """Frames whose statistics no later phone can change: those before the acoustic and the
        gestural start of the ``lookahead_phones``-th last phone received (0 if too few) and before
        ``stats.settled`` (the gestures the end clip moved)."""
        n = len(self.segments)
        k = n - self.lookahead_phones
        if k <= 0:
            return 0
        t = min(self.segments[k].start, stats.settled)
        j = gesture_index(self.segments, k, len(stats.gestures))
        if j is not None:
            t = min(t, stats.gestures[j].start)
        return max(0, int(math.floor(t * self.frame_rate + 1e-9)))

    def _advance(self, final: bool) -> FrameChunk:
        stats = self.statistics(self.segments)
        if abs(stats.frame_rate - self.frame_rate) > 1e-9:
            raise ValueError(f"statistics at {stats.frame_rate} fps, engine at {self.frame_rate}")
        self._last = stats
        T = stats.mean.shape[0]
        D = stats.mean.shape[1] // len(self.windows)
        start = self._n_fixed
        stable = T if final else min(self.stable_frames(stats), T)
        # At least `lookahead_s` of frames before the stable limit stay unfixed.
        hi = T if final else max(0, stable - self.lookahead_frames)
        if hi <= start:
            return self._chunk(start, np.zeros((0, D)), final)
        a = start - self._u if start >= self._u else 0
        known = self._tail(start - a, D)
        # The provisional statistics after the stable limit are the best guess of what follows:
        # keep them in the window so the look-ahead frames are not truncated at `stable`.
        c = self._solve(stats, a, T, known, T)
        target = hi
        if not final and self.tolerance is not None:
            # Adaptive look-ahead: a frame is fixed only once the solution there no longer depends
            # on what follows the stable limit, i.e. the window truncated at `stable` agrees with
            # the window extended by the provisional statistics to within `tolerance`. Long,
            # strongly smoothed segments (a pause's rest posture, whose prephonatory gesture
            # anticipates the next phones) need more than `lookahead_s`; `max_lookahead_s` caps it.
            n = min(hi, stable) - start
            try:
                trunc = mlpg_conditioned(stats.mean[a:stable], stats.precision[a:stable], known, self.windows)
                diff = np.abs(c[:n] - trunc[:n]).max(axis=1)
                bad = np.flatnonzero(diff > self.tolerance)
                ok = int(bad[0]) if len(bad) else n
            except np.linalg.LinAlgError:
                ok = 0  # too few frames before the limit to tell: wait for more
            cap = stable - int(math.ceil(self.max_lookahead_s * self.frame_rate))
            target = max(start + ok, min(hi, cap))
        if target <= start:
            return self._chunk(start, np.zeros((0, D)), final)
        frames = np.ascontiguousarray(c[: target - start])
        self._fixed.append(frames)
        self._n_fixed = target
        return self._chunk(start, frames, final)

    def _solve(self, stats: Statistics, a: int, end: int, known: FloatArray, T: int) -> FloatArray:
        try:
            return mlpg_conditioned(stats.mean[a:end], stats.precision[a:end], known, self.windows)
        except np.linalg.LinAlgError as exc:
            # no solution (a degenerate model): a fault of the request as offline, never a 500
            raise InvalidInput(f"the utterance cannot be synthesized ({T} frames): {exc}",
                               [FieldError("phones", f"no solution for the control model: {exc}")]) from exc

    def _tail(self, m: int, D: int) -> FloatArray:
        if m == 0 or not self._fixed:
            return np.zeros((0, D))
        if len(self._fixed) > 1:
            self._fixed = [np.concatenate(self._fixed, axis=0)]
        return self._fixed[0][-m:]

    def trajectory(self) -> FloatArray:
        """All frames fixed so far (n_fixed, D)."""
        if not self._fixed:
            return np.zeros((0, self._dim()))
        return np.concatenate(self._fixed, axis=0)


def gesture_index(segments: Sequence[Segment], k: int, n_gestures: int) -> int | None:
    """Index of segment ``k``'s gesture in a gesture list of ``n_gestures``: the same index when
    there is one gesture per segment, shifted by the pauses that fill the gaps before it when the
    control model completed the list (``lipsync.control.model.complete_segments``); ``None`` when
    the list matches neither."""
    if n_gestures == len(segments):
        return k
    gaps_before = 0
    total_gaps = 0
    prev = 0.0
    for i, s in enumerate(segments):
        if s.start > prev + 1e-6:
            total_gaps += 1
            if i <= k:
                gaps_before += 1
        prev = max(prev, s.end)
    if n_gestures == len(segments) + total_gaps:
        return k + gaps_before
    return None


def end_settled(boundaries: FloatArray, min_dur: float) -> float:
    """Time (s) before which the PHMM gestural ``boundaries`` (N+1,) of a phone prefix are those of
    every continuation of it: the start of the gesture that ends at the first boundary pinned by the
    end clip of :func:`lipsync.control.phmm.shift_boundaries`; ``inf`` if none is pinned.

    ``shift_boundaries`` keeps each phone at least ``m = min(min_dur, (b_N - b_0) / N)`` long by
    clipping ``c_i = b_i - i m`` to at most ``c_N`` (Bailly et al. 2009, sec. 4.3, step (4)): a
    boundary it pulled back sits exactly at ``b_N - (N - i) m``, and the boundaries after it too (``c``
    is non-decreasing). With more phones it returns to its lag-shifted place, so the frame counts,
    hence the ML state durations (sec. 4.1), of the gestures on both sides change. The boundaries
    before it depend only on earlier ones (the running maximum) and stay. Boundary ``N`` (the end)
    is the last phone's, which the phone look-ahead covers; a prefix shorter than ``N * min_dur``
    (``m < min_dur``: all its boundaries depend on its end) settles nothing (``b_0``).

    A boundary not pinned yet is not safe either when its slack ``b_N - b_i - (N - i) min_dur`` is
    under ``2 min_dur``: one or two more phones shorter than ``min_dur`` would pin it (a 35-ms and a
    5-ms phone at the end moved an earlier gesture by 0.4 sd after its frames were sent). So the
    first boundary with less slack than that counts as pinned (two short phones covered, not more).
    """
    b = np.asarray(boundaries, dtype=np.float64)
    N = len(b) - 1
    if N < 2:
        return math.inf  # shift_boundaries leaves one phone as it is
    m = (b[-1] - b[0]) / N
    if m < min_dur:
        return float(b[0])
    # pinned by the clip, or close enough to it that two more short phones would pin it (1e-9 s:
    # rounding); a boundary there by chance only costs latency
    slack = b[-1] - b[:-1] - (N - np.arange(N)) * min_dur
    pinned = np.flatnonzero(slack < 2 * min_dur + 1e-9)
    if not len(pinned):
        return math.inf
    return float(b[max(int(pinned[0]) - 1, 0)])


def control_statistics(model: Any, system: str = "phmm") -> StatisticsFn:
    """The control model's per-frame statistics (``ControlModel.frame_statistics``) as a
    :data:`StatisticsFn` for :class:`StreamingSynthesizer`; for a PHMM system, ``settled`` by
    :func:`end_settled` of its gestures with the model's ``min_phone_s``."""
    rate = float(model.frame_rate)
    min_dur = getattr(model, "min_phone_s", None) if system != "hmm" else None

    def stats(segments: Sequence[Segment]) -> Statistics:
        mean, precision, gestures = model.frame_statistics(segments, system)
        gestures = list(gestures)
        settled = math.inf
        if min_dur is not None and gestures:
            bounds = np.array([g.start for g in gestures] + [gestures[-1].end])
            settled = end_settled(bounds, float(min_dur))
        return Statistics(mean=np.asarray(mean, np.float64), precision=np.asarray(precision, np.float64),
                          frame_rate=rate, gestures=gestures, settled=settled)

    return stats


def _index(field_path: str) -> int | None:
    parts = field_path.split("/")
    if len(parts) >= 2 and parts[1].isdigit():
        return int(parts[1])
    return None


# --- a session: engine + resampling + rig target ------------------------------------------------------

@dataclass(frozen=True)
class StreamChunk:
    """What one :meth:`StreamSession.feed` / :meth:`StreamSession.finish` call fixed: output frames
    ``first_frame ..`` at ``fps`` (``output.times`` on the audio clock, ``output.frames`` (n, C) in
    the session's target), the Azure events now known, and ``final`` on the last chunk."""

    first_frame: int
    output: Any  # lipsync.rigs.TargetOutput
    final: bool
    #: input symbols of the phones just fed that were approximated (lipsync.phones.Approximation)
    warnings: tuple[Any, ...] = ()
    #: arkit with idle behaviour: the head rotation (n, 3) (yaw, pitch, roll) in radians of these
    #: frames, as the offline ``Trajectory.head`` rows ``first_frame ..``; ``None`` otherwise
    head: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.output.frames.shape[0])


class StreamSession:
    """Incremental synthesis of one utterance into a rig target at ``fps``: a
    :class:`StreamingSynthesizer` over ``control``'s ``system`` statistics, a
    :class:`lipsync.resample.Resampler` from the model's rate to ``fps`` (default: the model's
    rate) and :func:`lipsync.rigs.target_output`. Frames come out in order, each once."""

    def __init__(self, control: Any, system: str = "phmm", *, target: str = "parameters",
                 fps: float | None = None, rigs: Any = None, lookahead_phones: int = 1,
                 lookahead_s: float = 0.2) -> None:
        from .resample import Resampler
        from .rigs import registry as targets

        self._target = targets.get(target)
        self.target = self._target.name
        self.parameters = list(control.parameters)
        self.rigs = rigs
        rate = float(control.frame_rate)
        self.fps = rate if fps is None else float(fps)
        self.engine = StreamingSynthesizer(control_statistics(control, system), rate,
                                           lookahead_phones=lookahead_phones, lookahead_s=lookahead_s)
        # The caller (the service) checks the rate against its own limits.
        self._resampler = None if abs(self.fps - rate) < 1e-9 else Resampler(rate, self.fps, check=False)
        self._n_out = 0
        self._events_sent = 0

    @property
    def segments(self) -> list[Segment]:
        return self.engine.segments

    def feed(self, segments: Iterable[Segment]) -> StreamChunk:
        """Add phones (in order, audio-clock seconds); returns the frames they fix."""
        return self._convert(self.engine.feed(segments), final=False)

    def finish(self) -> StreamChunk:
        """End of the utterance: every remaining frame and event."""
        return self._convert(self.engine.finish(), final=True)

    def _convert(self, chunk: FrameChunk, final: bool) -> StreamChunk:
        from .rigs import target_output

        if self._resampler is None:
            times, frames = chunk.times, chunk.frames
        else:
            times, frames = self._resampler.push(chunk.frames) if len(chunk) else (np.zeros(0), np.zeros(
                (0, len(self.parameters))))
            if final:
                t2, f2 = self._resampler.finish(self.engine.segments[-1].end)
                times, frames = np.concatenate([times, t2]), np.concatenate([frames.reshape(-1, len(
                    self.parameters)), f2], axis=0)
        frames = np.asarray(frames, dtype=np.float64).reshape(-1, len(self.parameters))
        gestures = list(self.engine.gestures)
        out = target_output(self.target, frames, times, gestures, self.parameters, self.rigs,
                            self.engine.segments)
        if self._target.events:
            events = out.events
            if not final:
                horizon = float(times[-1]) if len(times) else -1.0
                # An event is sent once the frames up to its onset are out: gestures before the
                # stable limit no longer move, and a later phone can only merge into it.
                ready = [e for e in events if e.offset <= horizon]
                events = events[: max(len(ready), self._events_sent)]
            new = events[self._events_sent:]
            self._events_sent = len(events)
            out = type(out)(out.target, out.names, out.times, out.frames, new)
        first = self._n_out
        self._n_out += len(times)
        return StreamChunk(first, out, final)


class LiveStream:
    """A :class:`StreamSession` fed with raw phones, as a service receives them: each batch goes
    through ``phones`` (the service's normaliser, :class:`lipsync.core.prepare.StreamPhones`:
    symbols, times or durations, the stream's limits), then to the session."""

    def __init__(self, session: StreamSession, phones: Callable[[Sequence[Any], int, float],
                                                                 tuple[list[Segment], float]],
                 *, speaker: str = "", system: str = "phmm", idle: bool = True, seed: int = 0) -> None:
        self.session = session
        self.normalise = phones
        self.speaker = speaker
        self.system = system
        #: arkit: the idle blinks, gaze and head rotation of :mod:`lipsync.idle` (as the offline
        #: output, same seed)
        self.idle = idle and session.target == "arkit"
        self.seed = seed
        self._n_raw = 0
        self._end = 0.0

    @property
    def names(self) -> list[str]:
        from .rigs import registry as targets

        return targets.get(self.session.target).columns(self.session.parameters)

    def feed(self, phones: Sequence[Any]) -> StreamChunk:
        """Add phones (objects with ``phone`` and ``start``/``end`` or ``duration``, e.g.
        :class:`lipsync.core.PhoneSpec`); returns the frames they fix."""
        segs, end = self.normalise(phones, self._n_raw, self._end)
        chunk = self.session.feed(segs)
        self._n_raw += len(phones)
        self._end = end
        chunk = self._with_idle(chunk)
        warnings = tuple(getattr(self.normalise, "last_warnings", ()))
        return dataclasses.replace(chunk, warnings=warnings) if warnings else chunk

    def finish(self) -> StreamChunk:
        return self._with_idle(self.session.finish())

    def _with_idle(self, chunk: StreamChunk) -> StreamChunk:
        """The chunk's ARKit frames with the idle track's blinks and gaze, and its ``head``
        rotation: a longer track starts with the shorter one, so frame i gets what the whole
        utterance's output gives it."""
        out = chunk.output
        n = len(out.frames)
        if not self.idle:
            return chunk
        if n == 0:
            return dataclasses.replace(chunk, head=np.zeros((0, 3)))
        from .idle import arkit_idle, idle_track

        rate = self.session.fps
        end = chunk.first_frame + n
        track = idle_track(end / rate, rate, self.seed, n_frames=end)
        part = type(track)(track.rate, track.blink[chunk.first_frame:], track.head[chunk.first_frame:],
                           track.gaze[chunk.first_frame:], track.blinks)
        frames = arkit_idle(out.names, out.frames, part)
        output = type(out)(out.target, out.names, out.times, frames, out.events)
        return dataclasses.replace(chunk, output=output, head=part.head)


@dataclass(frozen=True)
class StreamOptions:
    """Options of a live stream (the first message of a streaming call): as a trajectory request,
    without the phones; ``lookahead_s`` ``None`` = the engine's default."""

    speaker: str | None = None
    #: None: the clone's ``default_system`` where it can stream, else ``phmm`` (offline's rule)
    system: str | None = None
    phone_set: str | None = None
    frame_rate: float | None = None
    target: str = "parameters"
    lookahead_s: float | None = None
    #: BCP-47 tag for reading the symbols (as an offline request's ``language``)
    language: str | None = None
    #: map symbols outside the phone table by features (each chunk lists them in ``warnings``)
    approximate: bool = True
    #: arkit: idle blinks, gaze and head rotation (on unless False) and their seed, as an offline
    #: request's ``idle`` and ``seed`` (the service checks the seed)
    idle: bool = True
    seed: int | None = None


def open_live_stream(clone: Any, opts: StreamOptions, *, speaker: str, frame_rate: float,
                     phones: Callable[..., Any]) -> LiveStream:
    """A :class:`LiveStream` on ``clone`` (a :class:`lipsync.clone.Clone`) for validated
    ``speaker`` and output ``frame_rate``; checks the system (an HMM system: ``hmm``, ``phmm``,
    ``phmm_iterK``), the target and the look-ahead, raising :class:`lipsync.errors.InvalidInput`
    naming the field; ``phones(phone_set, language, approximate)`` gives the stream's phone
    normaliser (and checks the set: :meth:`lipsync.core.prepare.Normaliser.stream_phones`)."""
    from .control import systems as control_systems
    from .rigs import registry as targets
    from .rigs import rigs_for

    systems = [s for s in getattr(clone.control, "systems", ["phmm"])
               if (cls := control_systems.find(s)) is not None and cls.streaming]
    system = opts.system
    if system is None:
        default = str(getattr(clone, "meta", {}).get("default_system") or "phmm")
        system = default if default in systems else "phmm"
    if system not in systems:
        raise InvalidInput(f"system {system!r} cannot stream for speaker {speaker!r}",
                           [FieldError("system", f"streaming needs one of {', '.join(systems)}")])
    target = targets.get(opts.target)
    if not target.streaming:
        live = ", ".join(targets.streaming_names())
        raise InvalidInput(f"target {target.name!r} cannot stream",
                           [FieldError("target", f"streaming needs one of {live}")])
    lookahead = 0.2 if opts.lookahead_s is None else float(opts.lookahead_s)
    if not (math.isfinite(lookahead) and 0.0 <= lookahead <= 2.0):
        raise InvalidInput("bad look-ahead", [FieldError("lookahead_s", "must lie in [0, 2] seconds")])
    normalise = phones(opts.phone_set, opts.language, opts.approximate)
    rigs = rigs_for(clone) if target.rigs != "none" else None
    targets.check_rigs(target, rigs)
    session = StreamSession(clone.control, system, target=target.name, fps=frame_rate, rigs=rigs,
                            lookahead_s=lookahead)
    return LiveStream(session, normalise, speaker=speaker, system=system, idle=opts.idle is not False,
                      seed=int(opts.seed or 0))
