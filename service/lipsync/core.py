"""The one service object behind REST, gRPC and streaming: :class:`LipsyncService`.

Handlers only convert wire <-> the domain dataclasses below; every check of a request (speaker,
system, phones or labels, phone set, limits, render size and fps, audio) happens here, and every fault
is a :mod:`lipsync.errors` class. The clones are loaded once, at construction; renders run in a
bounded pool of *spawned* worker processes, each of which loads the clones and creates its own GL
context once (forking after a GL context exists hangs the child: docs/service.md).

Extension points (engineer G): request dataclasses are plain dataclasses with defaults, so new options
(``target`` on :class:`TrajectoryRequest`, ...) are new fields with a default; :meth:`LipsyncService.prepare`
is the single normalisation step every operation (and a future bidirectional stream) goes through.
"""

from __future__ import annotations

import asyncio
import base64
import binascii
import functools
import math
import multiprocessing
import tempfile
import threading
from collections import OrderedDict
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import CancelledError, Executor, Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram

from .clone import Clone, check_clone, load_clone
from .control.model import load_kernels
from .errors import (
    BadAudio,
    CloneError,
    DeadlineExceeded,
    Disabled,
    FieldError,
    InvalidInput,
    LabelParseError,
    LipsyncError,
    NotFound,
    Overloaded,
    Unavailable,
    UnknownPhone,
)
from .segments import Segment, from_durations, validate_segments
from .settings import Settings

SYSTEMS = ("phmm", "hmm", "conc", "tda")
_F64 = np.dtype(np.float64)

#: Label formats and the phone set their symbols are read in when the request names none.
LABEL_FORMATS: dict[str, str] = {
    "htk": "arpabet",
    "hts": "arpabet",
    "mbrola": "xsampa",
    "textgrid": "arpabet",
    "festival": "festival",
    "espeak": "espeak",
}

#: Raw label bodies: content type -> label format (documented in docs/service.md and openapi.yaml).
LABEL_CONTENT_TYPES: dict[str, str] = {
    "text/x-htk-label": "htk",
    "text/x-hts-label": "hts",
    "application/x-mbrola-pho": "mbrola",
    "text/x-textgrid": "textgrid",
    "text/x-festival-segs": "festival",
    "application/x-espeak-events+json": "espeak",
}


# ---------------------------------------------------------------------------------------------------
# domain requests and responses


@dataclass(frozen=True)
class PhoneSpec:
    """One input phone: timed (``start``, ``end`` in seconds) or, in order, by ``duration``."""

    phone: str
    start: float | None = None
    end: float | None = None
    duration: float | None = None


class PhoneLike(Protocol):
    """What the core reads of an input phone (:class:`PhoneSpec`, or a wire model with the same
    attributes, which saves a copy per phone)."""

    @property
    def phone(self) -> str: ...
    @property
    def start(self) -> float | None: ...
    @property
    def end(self) -> float | None: ...
    @property
    def duration(self) -> float | None: ...


@dataclass(frozen=True)
class TimedPhones:
    """Phones that are all timed, as parallel sequences of symbols and ``start`` / ``end`` seconds:
    what a wire handler builds without an object per phone (the usual request; the checks run on
    whole arrays)."""

    phones: Sequence[str]
    start: Sequence[float]
    end: Sequence[float]

    def __len__(self) -> int:
        return len(self.phones)

    def specs(self) -> list[PhoneSpec]:
        """The same phones as :class:`PhoneSpec` objects."""
        return [PhoneSpec(p, a, b) for p, a, b in zip(self.phones, self.start, self.end, strict=True)]


@dataclass(frozen=True)
class LabelText:
    format: str
    text: str


@dataclass
class Utterance:
    """What every operation takes: exactly one of ``phones`` and ``labels``."""

    phones: Sequence[PhoneLike] | TimedPhones | None = None
    labels: LabelText | None = None
    speaker: str | None = None
    #: ``None``: the clone's default system (its manifest's ``default_system``, else ``phmm``)
    system: str | None = None
    phone_set: str | None = None
    frame_rate: float | None = None


@dataclass
class TrajectoryRequest(Utterance):
    """Room for output options (``target``: parameters|arkit|oculus|azure) as defaulted fields."""

    #: parameters (the clone's own) | arkit | oculus | azure (docs/avatars.md)
    target: str = "parameters"


@dataclass
class BoundaryRequest(Utterance):
    pass


@dataclass
class RenderRequest(Utterance):
    size: int | None = None
    fps: float | None = None
    #: WAV bytes to mux, or ``None`` for a silent video.
    audio: bytes | None = None


@dataclass(frozen=True)
class Prepared:
    """A request after validation: internal phones with their ``starts`` / ``ends`` (N,) seconds,
    ordered and non-overlapping, a served speaker, a system it offers."""

    speaker: str
    clone: Clone
    system: str
    phones: tuple[str, ...]
    starts: np.ndarray
    ends: np.ndarray
    frame_rate: float
    #: the request it came from (output options such as a future ``target`` are read from it)
    request: Utterance | None = None

    @classmethod
    def of_segments(cls, speaker: str, clone: Clone, system: str, segments: Sequence[Segment],
                    frame_rate: float, request: Utterance | None = None) -> Prepared:
        n = len(segments)
        return cls(speaker, clone, system, tuple(g.phone for g in segments),
                   np.fromiter((g.start for g in segments), np.float64, n),
                   np.fromiter((g.end for g in segments), np.float64, n), frame_rate, request)

    @functools.cached_property
    def segments(self) -> tuple[Segment, ...]:
        """The phones as :class:`Segment` objects (made on first use: trajectories never need them)."""
        return tuple(Segment(p, a, b) for p, a, b in
                     zip(self.phones, self.starts.tolist(), self.ends.tolist(), strict=True))

    @property
    def duration(self) -> float:
        return float(self.ends[-1])


@dataclass(frozen=True)
class Trajectory:
    """``frames`` (T, D): row t is the parameter vector at ``start + t / frame_rate`` seconds."""

    speaker: str
    system: str
    frame_rate: float
    parameters: list[str]
    start: float
    frames: np.ndarray
    #: wire encodings of ``frames`` kept with a cached synthesis (e.g. REST's JSON), so a repeated
    #: utterance is encoded once; shared by every Trajectory of that cache entry.
    memo: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)
    #: the request's target; ``parameters`` then names the columns (ARKit shapes, Oculus visemes)
    target: str = "parameters"
    #: Azure viseme events (``lipsync.rigs.VisemeEvent``) of the ``azure`` target
    events: list[Any] = field(default_factory=list)


@dataclass(frozen=True)
class TrajectoryHeader:
    speaker: str
    system: str
    frame_rate: float
    parameters: list[str]
    start: float
    target: str = "parameters"


@dataclass(frozen=True)
class TrajectoryChunk:
    """Frames ``first_frame .. first_frame + len(frames) - 1`` of a trajectory; ``frames`` (n, D);
    ``events``: the Azure viseme events this chunk makes known (target ``azure``: all of them with
    the first chunk, since the whole utterance is synthesised before the first chunk)."""

    header: TrajectoryHeader
    first_frame: int
    frames: np.ndarray
    last: bool
    events: list[Any] = field(default_factory=list)


@dataclass(frozen=True)
class PhoneBoundary:
    phone: str
    start: float
    end: float
    gesture_start: float
    gesture_end: float

    @property
    def lag(self) -> float:
        """Gestural minus acoustic onset (s); positive = the gesture starts after the sound."""
        return self.gesture_start - self.start


@dataclass(frozen=True)
class Boundaries:
    speaker: str
    system: str
    phones: list[PhoneBoundary]


@dataclass(frozen=True)
class RenderResult:
    mp4: bytes
    frames: int


@dataclass(frozen=True)
class SpeakerInfo:
    id: str
    name: str
    frame_rate: float
    parameters: list[str]
    units: list[str]
    phone_set: str
    systems: list[str]
    can_render: bool
    report: dict[str, Any] = field(default_factory=dict)


# ---------------------------------------------------------------------------------------------------
# pure helpers


def resample_frames(frames: np.ndarray, rate_in: float, rate_out: float, n_out: int) -> np.ndarray:
    """Linear resampling of a trajectory: ``frames`` (T, D) sampled at ``t / rate_in`` -> (n_out, D)
    sampled at ``t / rate_out``; times past the last input frame hold it."""
    if frames.shape[0] == 0 or n_out == 0:
        return np.zeros((n_out, frames.shape[1]), dtype=frames.dtype)
    pos = np.arange(n_out) * (rate_in / rate_out)
    pos = np.clip(pos, 0.0, frames.shape[0] - 1)
    i0 = np.floor(pos).astype(np.intp)
    i1 = np.minimum(i0 + 1, frames.shape[0] - 1)
    w = (pos - i0)[:, None]
    out: np.ndarray = frames[i0] * (1.0 - w) + frames[i1] * w
    return out


def phone_gestures(segments: Sequence[Segment], gestures: Sequence[Segment]) -> list[Segment]:
    """The gesture of each input phone. Control models fill a gap (before the first phone or between
    two) with a pause of their own, so ``gestures`` may hold more entries than ``segments``."""
    if len(gestures) == len(segments):
        return list(gestures)
    keep: list[int] = []
    end = 0.0
    for s in segments:
        if s.start > end + 1e-6:
            keep.append(-1)  # the model's gap pause
        keep.append(len(keep))
        end = max(s.end, end)
    index = [i for i in keep if i >= 0]
    if len(keep) != len(gestures):
        raise RuntimeError(f"control model returned {len(gestures)} gestures for {len(segments)} phones")
    return [gestures[i] for i in index]


def decode_base64_audio(text: str, field_name: str = "audio") -> bytes:
    try:
        return base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise BadAudio("the audio is not valid base64", [FieldError(field_name, str(exc))]) from exc


def check_wav(data: bytes, expected: float, field_name: str = "audio") -> float:
    """Duration (s) of a WAV given as bytes (PCM, float or extensible: :func:`lipsync.render.check_wav`,
    the renderer's own reader) that lasts ``expected`` seconds within the renderer's tolerance; anything
    else raises :class:`BadAudio`. Checked before a render is admitted, so a bad file is a quick 422."""
    from .render import check_wav as render_check_wav  # no GL is loaded by this import

    with tempfile.TemporaryDirectory(prefix="lipsync-wav-") as tmp:
        return float(render_check_wav(data, expected, Path(tmp), field=field_name).duration)


def discover_clones(models: Path) -> dict[str, Path]:
    """Speaker id (directory name) -> clone directory: ``models`` itself when it is a clone, else its
    sub-directories holding a ``manifest.json``."""
    if (models / "manifest.json").is_file():
        return {models.name: models}
    if not models.is_dir():
        raise CloneError(f"{models}: no such models directory", [FieldError(str(models), "not a directory")])
    # hidden directories are no speakers (an interrupted replace leaves a ".<name>.old-*" behind)
    found = {p.name: p for p in sorted(models.iterdir())
             if not p.name.startswith(".") and (p / "manifest.json").is_file()}
    if not found:
        raise CloneError(
            f"{models}: no clone (no */manifest.json)", [FieldError(str(models), "no clone found")]
        )
    return found


def load_checked_clones(models: Path) -> dict[str, Clone]:
    """Every clone under ``models``, refusing (one :class:`CloneError` listing all faults) any that
    fails ``lipsync clone check``."""
    dirs = discover_clones(models)
    faults: list[FieldError] = []
    for sid, path in dirs.items():
        faults += [FieldError(f"{sid}/{f.field}", f.reason, f.line) for f in check_clone(path)]
    if faults:
        raise CloneError(f"{models}: {len(faults)} fault(s) in the clones; refusing to serve them", faults)
    return {sid: load_clone(path, verify=False) for sid, path in dirs.items()}


@functools.lru_cache(maxsize=8192)
def _expansion(symbol: str, phone_set: str) -> tuple[str, ...] | None:
    """Internal phones of one symbol (cached: the same few dozen symbols arrive in every request)."""
    from .phones import expand

    return expand(symbol, phone_set)


#: the fewest frames of the control model an utterance must cover: every system synthesizes one
#: frame (MLPG keeps each frame's static row), none synthesizes zero
MIN_MODEL_FRAMES = 1


def _check_length(duration: float, model_rate: float, rate: float, field_name: str = "phones") -> None:
    """Refuse an utterance shorter than :data:`MIN_MODEL_FRAMES` frame of the control model, or than
    one frame at the output ``rate``: no trajectory exists for it (it used to come back as an empty
    or made-up one, or as a fault of the renderer or exporter)."""
    # lipsync.resample.frame_count's rule, written out: that module imports scipy.signal (1.3 s)
    n_model = math.floor(duration * model_rate + 0.5)
    n_out = math.floor(duration * rate + 0.5)
    if n_model < MIN_MODEL_FRAMES or n_out < 1:
        least = max((MIN_MODEL_FRAMES - 0.5) / model_rate, 0.5 / rate)
        raise InvalidInput(
            f"the utterance ({duration:.3f} s) is too short: {n_model} frame(s) of the control model at "
            f"{model_rate:g} Hz, {n_out} at {rate:g} Hz",
            [FieldError(field_name, f"the utterance must last at least {least:.3f} s")],
        )


def _units(units: Any, parameters: Sequence[str]) -> list[str]:
    """Each parameter's unit from a manifest's ``units``: ``{name: unit}`` (clone format 1) or a
    list in parameter order; ``""`` where none is given."""
    if isinstance(units, Mapping):
        return [str(units.get(p, "")) for p in parameters]
    if isinstance(units, Sequence) and not isinstance(units, str) and len(units) == len(parameters):
        return [str(u) for u in units]
    return [""] * len(parameters)


def _can_render(clone: Clone) -> bool:
    return clone.shape is not None and clone.appearance is not None


# ---------------------------------------------------------------------------------------------------
# metrics


class Metrics:
    """Prometheus metrics of one service (its own registry, so several services can live in a test)."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "lipsync_requests_total",
            "Requests by endpoint, protocol and status",
            ["endpoint", "protocol", "status"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "lipsync_request_seconds",
            "Request latency by endpoint and protocol",
            ["endpoint", "protocol"],
            registry=self.registry,
            buckets=(0.001, 0.0025, 0.005, 0.01, 0.02, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60),
        )
        self.render_queue = Gauge(
            "lipsync_render_queue_length", "Renders waiting or running", registry=self.registry
        )
        self.synthesis_cache = Counter(
            "lipsync_synthesis_cache_total", "Synthesis cache look-ups", ["result"], registry=self.registry
        )
        self.frames_rendered = Counter(
            "lipsync_frames_rendered_total", "Video frames rendered", registry=self.registry
        )

    def observe(self, endpoint: str, protocol: str, status: int | str, seconds: float) -> None:
        self.requests.labels(endpoint, protocol, str(status)).inc()
        self.latency.labels(endpoint, protocol).observe(seconds)


# ---------------------------------------------------------------------------------------------------
# render worker processes (spawned: nothing here runs in the parent)

_WORKER: dict[str, Any] = {}


@dataclass(frozen=True)
class _Frames:
    """The part of a synthesis the renderer reads: ``frames`` (T, K) at ``frame_rate`` Hz, and the
    labels' end ``duration`` (s), which fixes the video's frame count at any fps."""

    frames: np.ndarray
    frame_rate: float
    duration: float | None = None


@dataclass(frozen=True)
class _Failure:
    """A :class:`LipsyncError` raised in a worker, in a form that survives pickling (the error
    classes' constructors take more than ``args``)."""

    cls: str
    detail: str
    errors: tuple[tuple[str, str, int | None], ...]

    def error(self) -> LipsyncError:
        from . import errors as errors_mod

        cls = getattr(errors_mod, self.cls, LipsyncError)
        return cls(self.detail, errors=[FieldError(f, r, line) for f, r, line in self.errors])


def _render_options(options: Mapping[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in options.items() if k in ("framing", "background") and v is not None}


#: what a render still queued when the drain ran out is answered (cancelled, or refused by its worker)
_DRAINED = "the server is shutting down: the render was still queued; retry elsewhere"


def _worker_init(clone_dirs: dict[str, str], options: dict[str, Any], stop: Any = None) -> None:
    """Runs once per spawned worker: load the clones, then render two frames so that this process's
    GL context (lipsync.render.shared_renderer, reused by every later request) and the encoder are
    known to work before the parent reports the renderer ready. ``stop``: the pool's drain event."""
    _WORKER["clones"] = {sid: load_clone(p, verify=False) for sid, p in clone_dirs.items()}
    _WORKER["options"] = options
    _WORKER["stop"] = stop
    try:
        from .render import render_mp4

        sid, clone = next(iter(_WORKER["clones"].items()))
        warm = _Frames(np.zeros((2, len(clone.parameters))), clone.frame_rate)
        with tempfile.TemporaryDirectory(prefix="lipsync-warmup-") as tmp:
            render_mp4(clone, warm, Path(tmp) / "warm.mp4", size=256, fps=25, **_render_options(options))
        _WORKER["error"] = None
    except Exception as exc:  # the parent reports it through /readyz
        _WORKER["error"] = f"{type(exc).__name__}: {exc}"


def _worker_ping() -> str | None:
    """None when this worker can render, else why not."""
    return _WORKER.get("error")


def _worker_render(
    speaker: str, synthesis: _Frames, size: int, fps: int, audio: bytes | None
) -> RenderResult | _Failure:
    from .render import render_mp4

    stop = _WORKER.get("stop")
    if stop is not None and stop.is_set():
        # a job the executor had already handed to this worker's queue when the drain ran out
        # (such futures cannot be cancelled): refused like the cancelled ones
        return _Failure("Unavailable", _DRAINED, ())
    clone = _WORKER["clones"][speaker]
    try:
        with tempfile.TemporaryDirectory(prefix="lipsync-render-") as tmp:
            out = Path(tmp) / "out.mp4"
            result = render_mp4(
                clone,
                synthesis,
                out,
                size=size,
                fps=fps,
                audio_wav=audio,
                duration=synthesis.duration,
                **_render_options(_WORKER["options"]),
            )
            data = out.read_bytes()
    except LipsyncError as exc:
        return _Failure(
            type(exc).__name__, exc.detail, tuple((e.field, e.reason, e.line) for e in exc.errors)
        )
    return RenderResult(mp4=data, frames=int(result.frames))


class RenderPool:
    """A bounded pool of spawned render processes. At most ``workers + queue`` renders are admitted;
    one more raises :class:`Overloaded` at once instead of queueing without bound."""

    def __init__(
        self,
        clone_dirs: Mapping[str, Path],
        workers: int,
        queue: int,
        metrics: Metrics,
        options: dict[str, Any],
        retry_after: float,
    ) -> None:
        self.clone_dirs = {k: str(v) for k, v in clone_dirs.items()}
        self.workers = workers
        self.capacity = workers + queue
        self.metrics = metrics
        self.options = options
        self.retry_after = retry_after
        self._lock = threading.Lock()
        self._admitted = 0
        self._futures: set[Future[RenderResult | _Failure]] = set()  # admitted, not yet done
        self._stop: Any = None  # the workers' drain event (multiprocessing.Event), once started
        self._executor: ProcessPoolExecutor | None = None
        self.state = "disabled" if workers == 0 else "starting"
        self.error: str | None = None

    def start(self) -> None:
        if self.workers == 0:
            return
        ctx = multiprocessing.get_context("spawn")
        self._stop = ctx.Event()
        self._executor = ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=ctx,
            initializer=_worker_init,
            initargs=(self.clone_dirs, self.options, self._stop),
        )
        # One ping per worker makes every worker start and create its GL context now, not on the
        # first render; readiness waits for them.
        pings = [self._executor.submit(_worker_ping) for _ in range(self.workers)]
        threading.Thread(target=self._await_ready, args=(pings,), daemon=True, name="render-warmup").start()

    def _await_ready(self, pings: list[Future[str | None]]) -> None:
        try:
            errors = [e for e in (p.result() for p in pings) if e]
        except Exception as exc:
            errors = [f"{type(exc).__name__}: {exc}"]
        self.error = errors[0] if errors else None
        self.state = "failed" if errors else "ready"

    @property
    def in_flight(self) -> int:
        return self._admitted

    def submit(
        self, speaker: str, synthesis: _Frames, size: int, fps: int, audio: bytes | None
    ) -> Future[RenderResult | _Failure]:
        if self._executor is None:
            raise Disabled("rendering is disabled on this server (workers = 0)",
                           [FieldError("workers", "the server was started with no render workers")])
        if self.state == "failed":
            raise Unavailable(f"the renderer failed to start: {self.error}")
        with self._lock:
            if self._admitted >= self.capacity:
                raise Overloaded(
                    f"{self._admitted} renders are running or queued; retry later",
                    retry_after=self.retry_after,
                )
            self._admitted += 1
            self.metrics.render_queue.set(self._admitted)
        try:
            fut = self._executor.submit(_worker_render, speaker, synthesis, size, fps, audio)
        except (BrokenProcessPool, RuntimeError) as exc:
            self._release(None)
            self.restart()
            raise Unavailable(f"the render pool is restarting: {exc}") from exc
        with self._lock:
            self._futures.add(fut)
        fut.add_done_callback(self._release)
        return fut

    def cancel_queued(self) -> int:
        """Cancel the admitted renders no worker has started (a drain that is running out: their
        callers get :class:`Unavailable` and retry elsewhere); returns how many futures were
        cancelled. Those the executor already handed to a worker's queue cannot be cancelled: the
        drain event makes the worker answer them :class:`Unavailable` without rendering."""
        if self._stop is not None:
            self._stop.set()
        with self._lock:
            futures = list(self._futures)
        return sum(f.cancel() for f in futures)

    def _release(self, fut: Future[RenderResult | _Failure] | None) -> None:
        with self._lock:
            self._admitted -= 1
            self._futures.discard(fut)  # type: ignore[arg-type]
            self.metrics.render_queue.set(self._admitted)
        if fut is not None and not fut.cancelled() and fut.exception() is None:
            result = fut.result()
            if isinstance(result, RenderResult):
                self.metrics.frames_rendered.inc(result.frames)

    def restart(self) -> None:
        old = self._executor
        self.state = "starting"
        if old is not None:
            old.shutdown(wait=False, cancel_futures=True)
        self.start()

    def close(self, wait: bool = True) -> None:
        if self._executor is not None:
            # renders still queued are not started (their callers are gone or told to retry);
            # with ``wait`` the running ones finish
            self._executor.shutdown(wait=wait, cancel_futures=True)
            self._executor = None


# ---------------------------------------------------------------------------------------------------
# the service


class LipsyncService:
    """The one core object. ``clones`` (speaker id -> :class:`Clone`) replaces loading from
    ``settings.models`` (tests); a clone without ``path`` cannot be rendered by the worker pool."""

    def __init__(
        self,
        settings: Settings | None = None,
        *,
        clones: Mapping[str, Clone] | None = None,
        start_renderer: bool = True,
    ) -> None:
        self.settings = settings or Settings()
        self.metrics = Metrics()
        self.clones: dict[str, Clone] = (
            dict(clones) if clones is not None else load_checked_clones(Path(self.settings.models))
        )
        if not self.clones:
            raise CloneError("no clone to serve")
        s = self.settings.speaker
        if s is not None and s not in self.clones:
            raise CloneError(
                f"default speaker {s!r} is not among the clones {sorted(self.clones)}",
                [FieldError("speaker", "not served")],
            )
        self.default_speaker = s or ("jd3" if "jd3" in self.clones else sorted(self.clones)[0])
        render_dirs = {sid: c.path for sid, c in self.clones.items() if c.path is not None and _can_render(c)}
        options = {
            "size": self.settings.default_size,
            "framing": self.settings.framing,
            "background": self.settings.background,
        }
        workers = self.settings.workers if render_dirs else 0
        self.pool = RenderPool(
            render_dirs, workers, self.settings.render_queue, self.metrics, options, self.settings.retry_after
        )
        self.draining = False
        self._cache_size = self.settings.synthesis_cache
        self._cache_hits = self.metrics.synthesis_cache.labels("hit")  # bound once: a look-up per request
        self._cache_misses = self.metrics.synthesis_cache.labels("miss")
        self._cache: OrderedDict[tuple[Any, ...], tuple[Any, dict[str, Any]]] = OrderedDict()
        self._cache_lock = threading.Lock()
        self._seen: OrderedDict[int, None] = OrderedDict()  # hashes of utterances not (yet) cached
        self._systems_of: dict[int, list[str]] = {}  # id(clone) -> its systems; clones live as long
        #: phone set -> {symbol: internal phone} of the symbols seen that stand for one phone
        self._symbols: dict[str, dict[str, str]] = {}
        for clone in self.clones.values():  # compiled kernels and tables before the first request
            warm = getattr(clone.control, "warm_up", None)
            if warm is not None:
                warm()
        if start_renderer:
            self.pool.start()

    # -- lifecycle ---------------------------------------------------------------------------------

    def readiness(self) -> dict[str, Any]:
        """``ready`` is true once the clones are loaded and the renderer is ready (or disabled)."""
        renderer = self.pool.state
        ok = not self.draining and renderer in ("ready", "disabled")
        out: dict[str, Any] = {"ready": ok, "speakers": sorted(self.clones), "renderer": renderer}
        if self.pool.error:
            out["renderer_error"] = self.pool.error
        if self.draining:
            out["draining"] = True
        return out

    def close(self, wait: bool = True) -> None:
        self.draining = True
        self.pool.close(wait=wait)

    def begin_drain(self, grace: float) -> None:
        """SIGTERM: refuse new work from now on and, a second before the ``grace`` (s) the server
        gives requests in flight runs out, cancel the renders still queued, whose callers then get
        :class:`Unavailable` (503 + Retry-After, UNAVAILABLE) instead of being cut off."""
        self.draining = True
        timer = threading.Timer(max(0.0, grace - 1.0), self.pool.cancel_queued)
        timer.daemon = True
        timer.start()

    @staticmethod
    def _cancelled() -> Unavailable:
        return Unavailable(_DRAINED)

    # -- speakers ----------------------------------------------------------------------------------

    def speakers(self) -> list[SpeakerInfo]:
        return [self.speaker(sid) for sid in sorted(self.clones)]

    def speaker(self, speaker_id: str) -> SpeakerInfo:
        clone = self._clone(speaker_id, "id")
        meta = clone.meta
        report = meta.get("report") or {}
        return SpeakerInfo(
            id=speaker_id,
            name=clone.name,
            frame_rate=clone.frame_rate,
            parameters=clone.parameters,
            units=_units(meta.get("units"), clone.parameters),
            phone_set=str(meta.get("phone_set", "arpabet")),
            systems=self._systems(clone),
            can_render=_can_render(clone) and self.pool.workers > 0,
            report=dict(report) if isinstance(report, Mapping) else {"summary": str(report)},
        )

    def _clone(self, speaker: str | None, field_name: str = "speaker") -> Clone:
        sid = speaker or self.default_speaker
        try:
            return self.clones[sid]
        except KeyError:
            raise NotFound(
                f"speaker {sid!r} does not exist; served: {', '.join(sorted(self.clones))}",
                [FieldError(field_name, f"unknown speaker {sid!r}")],
            ) from None

    def _systems(self, clone: Clone) -> list[str]:
        """The systems a clone offers (fixed once loaded: computed once per clone)."""
        systems = self._systems_of.get(id(clone))
        if systems is None:
            systems = self._systems_of[id(clone)] = list(getattr(clone.control, "systems", SYSTEMS))
        return systems

    def _frame_rate(self, clone: Clone, requested: float | None) -> float:
        """The output frame rate: the clone's, or ``requested`` within the settings' range."""
        s = self.settings
        rate = clone.frame_rate if requested is None else float(requested)
        if not (math.isfinite(rate) and s.min_frame_rate <= rate <= s.max_frame_rate):
            raise InvalidInput(
                f"frame rate {requested} is out of range",
                [FieldError("frame_rate", f"must lie in [{s.min_frame_rate}, {s.max_frame_rate}] Hz")],
            )
        return rate

    # -- normalisation -----------------------------------------------------------------------------

    def prepare(self, req: Utterance) -> Prepared:
        """Validate and normalise a request; every fault raises a :mod:`lipsync.errors` class."""
        s = self.settings
        speaker = req.speaker or self.default_speaker
        clone = self._clone(speaker)
        systems = self._systems(clone)
        system = req.system or str(clone.meta.get("default_system") or "phmm")
        if system not in systems:
            raise InvalidInput(
                f"system {system!r} is not offered by speaker {speaker!r}",
                [FieldError("system", f"must be one of {', '.join(systems)}")],
            )
        rate = self._frame_rate(clone, req.frame_rate)
        if (req.phones is None) == (req.labels is None):
            raise InvalidInput(
                "give exactly one of 'phones' and 'labels'",
                [FieldError("phones", "exactly one of phones and labels is required")],
            )
        if isinstance(req.phones, TimedPhones):
            fast = self._prepare_timed(req.phones, req.phone_set or "arpabet")
            if fast is not None:
                _check_length(float(fast[2][-1]), clone.frame_rate, rate)
                return Prepared(speaker, clone, system, fast[0], fast[1], fast[2], rate, req)
        if req.phones is not None:
            raw = self._from_phones(req.phones)
            phone_set = req.phone_set or "arpabet"  # a superset of the internal symbols
            where = "phones"
        else:
            assert req.labels is not None
            lines = self._from_labels(req.labels)
            raw = [ll.segment for ll in lines]
            phone_set = req.phone_set or LABEL_FORMATS[req.labels.format]
            where = "labels"
        try:
            segments = self._normalize(raw, phone_set, where)
        except UnknownPhone as exc:
            errors = list(exc.errors)
            if req.labels is not None:
                from .labels import locate  # unknown symbols by line (or espeak item), not segment index

                errors = locate(errors, lines, req.labels.format)
            try:  # the timing faults too (they do not depend on the symbols): every fault at once
                validate_segments(raw, field=where, max_duration=s.max_duration, max_phones=s.max_phones)
            except InvalidInput as timing:
                errors += timing.errors
            raise UnknownPhone(exc.detail if len(errors) == len(exc.errors)
                               else f"{exc.detail}, and {len(errors) - len(exc.errors)} other fault(s)",
                               errors) from None
        if req.labels is not None:
            # Front ends end with a zero-length pause event (espeak); it carries no time.
            segments = [g for g in segments if not (g.phone == "pau" and g.end == g.start)]
        validate_segments(segments, field=where, max_duration=s.max_duration, max_phones=s.max_phones)
        _check_length(segments[-1].end, clone.frame_rate, rate, where)
        return Prepared.of_segments(speaker, clone, system, segments, rate, req)

    def _prepare_timed(self, tp: TimedPhones, phone_set: str
                       ) -> tuple[tuple[str, ...], np.ndarray, np.ndarray] | None:
        """Internal phones, starts and ends of timed phones whose symbols each stand for one internal
        phone and whose times pass every check, by whole-array operations; ``None`` sends the
        request down the per-segment path, which splits symbols and names every fault."""
        s = self.settings
        n = len(tp.phones)
        if n > s.max_phones:
            return None
        table = self._symbols.get(phone_set)
        if table is None:
            from .phones import PHONE_SETS

            if phone_set not in PHONE_SETS:  # the per-segment path names the fault; no table per typo
                return None
            table = self._symbols.setdefault(phone_set, {})
        try:
            internal = tuple([table[q] for q in tp.phones])
        except (KeyError, TypeError):
            for q in tp.phones:  # learn the one-to-one symbols of this request, then try once more
                hit = _expansion(q, phone_set) if isinstance(q, str) else None
                if hit is None or len(hit) != 1:
                    return None
                table[q] = hit[0]
            internal = tuple([table[q] for q in tp.phones])
        try:
            start = np.array(tp.start, dtype=np.float64)
            end = np.array(tp.end, dtype=np.float64)
        except (TypeError, ValueError):
            return None
        if start.shape != (n,) or end.shape != (n,):
            return None
        if not load_kernels().times_ok(start, end, float(s.max_duration), 1e-6):
            return None
        return internal, start, end

    def _from_phones(self, phones: Sequence[PhoneLike] | TimedPhones) -> list[Segment]:
        s = self.settings
        if len(phones) > s.max_phones:
            raise InvalidInput(
                f"{len(phones)} phones exceed the limit of {s.max_phones}",
                [FieldError("phones", f"at most {s.max_phones} phones")],
            )
        if isinstance(phones, TimedPhones):  # one that failed the array checks: name its faults
            phones = phones.specs()
        if all(p.duration is None for p in phones):
            # the usual request (every phone timed) in one pass; a missing start or end (float(None))
            # falls through to the checks below, which name every fault
            try:
                return [Segment(p.phone, float(p.start), float(p.end)) for p in phones]  # type: ignore[arg-type]
            except TypeError:
                pass
        timed = [p.start is not None or p.end is not None for p in phones]
        if all(timed):
            errors = [
                FieldError(f"phones/{i}/{k}", "required")
                for i, p in enumerate(phones)
                for k in ("start", "end")
                if getattr(p, k) is None
            ]
            errors += [
                FieldError(f"phones/{i}/duration", "give start and end, or duration, not both")
                for i, p in enumerate(phones)
                if p.duration is not None
            ]
            if errors:
                raise InvalidInput("timed phones need both start and end", errors)
            return [Segment(p.phone, float(p.start), float(p.end)) for p in phones]  # type: ignore[arg-type]
        errors = []
        for i, p in enumerate(phones):
            if timed[i]:
                errors.append(FieldError(f"phones/{i}", "timed phone among phones given by duration"))
            elif p.duration is None:
                errors.append(FieldError(f"phones/{i}/duration", "required (or give start and end)"))
            elif not (math.isfinite(p.duration) and p.duration > 0):
                errors.append(
                    FieldError(f"phones/{i}/duration", f"must be a positive number, got {p.duration}")
                )
        if errors:
            raise InvalidInput(f"{len(errors)} fault(s) in the phones", errors)
        return from_durations([(p.phone, float(p.duration)) for p in phones])  # type: ignore[arg-type]

    def _from_labels(self, labels: LabelText) -> list[Any]:
        """The label text's segments with their source lines (:class:`lipsync.labels.LabelLine`)."""
        if labels.format not in LABEL_FORMATS:
            raise InvalidInput(
                f"unknown label format {labels.format!r}",
                [FieldError("labels/format", f"must be one of {', '.join(LABEL_FORMATS)}")],
            )
        from .labels import parse_label_lines

        try:  # a byte-order mark copied with the text into a JSON string is no label
            return parse_label_lines(labels.text.lstrip("\ufeff"), labels.format)
        except LipsyncError:
            raise
        except (ValueError, KeyError, IndexError, TypeError) as exc:
            # A parser fault the parser did not classify is still the caller's label text.
            raise LabelParseError(
                f"the {labels.format} labels cannot be parsed: {exc}", [FieldError("labels/text", str(exc))]
            ) from exc

    @staticmethod
    def _normalize(raw: list[Segment], phone_set: str, where: str) -> list[Segment]:
        """Internal phones; a symbol standing for two phones splits its segment (lipsync.phones).
        Known one-to-one symbols are looked up in a cache; anything else goes through
        :func:`lipsync.phones.normalize_segments`, which splits segments and reports unknowns."""
        from .phones import normalize_segments

        out: list[Segment] = []
        for seg in raw:
            hit = _expansion(seg.phone, phone_set)
            if hit is None or len(hit) != 1:
                return normalize_segments(raw, phone_set, field=where)
            out.append(seg if hit[0] == seg.phone else Segment(hit[0], seg.start, seg.end))
        return out

    # -- operations --------------------------------------------------------------------------------

    def _synthesize(self, p: Prepared) -> Any:
        return self._synthesize_entry(p)[0]

    def _synthesize_entry(self, p: Prepared) -> tuple[Any, dict[str, Any]]:
        """The control model's synthesis and its memo dict, memoised (LRU, ``settings.synthesis_cache``
        entries): the models are deterministic, and front ends repeat prompts. An utterance is
        admitted on its second request (the hashes of the last ``4 x synthesis_cache`` utterances
        seen are kept): one-off utterances, most of a dialogue, neither evict the repeated prompts
        nor pay for entries nobody reads (each holds its frames and their JSON; on the benchmark's
        distinct utterances storing them cost a fifth of the server's time). Cached frames are
        read-only."""
        if not self._cache_size:
            return self._synthesize_uncached(p), {}
        # a tuple of strings and two byte strings: hashed and compared in C
        key = (p.speaker, p.system, p.phones, p.starts.tobytes(), p.ends.tobytes())
        h = hash(key)
        with self._cache_lock:
            hit = self._cache.get(key)
            if hit is not None:
                self._cache.move_to_end(key)
                admit = False
            else:
                admit = h in self._seen
                if not admit:
                    self._seen[h] = None
                    while len(self._seen) > 4 * self._cache_size:
                        self._seen.popitem(last=False)
        (self._cache_hits if hit is not None else self._cache_misses).inc()
        if hit is not None:
            return hit
        syn = self._synthesize_uncached(p)
        if not admit:
            return syn, {}
        if isinstance(syn.frames, np.ndarray):
            syn.frames.setflags(write=False)
        entry: tuple[Any, dict[str, Any]] = (syn, {})
        with self._cache_lock:
            self._seen.pop(h, None)
            self._cache[key] = entry
            while len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)
        return entry

    def _synthesize_uncached(self, p: Prepared) -> Any:
        try:
            control = p.clone.control
            timed = getattr(control, "synthesize_timed", None)  # a control model without it: segments
            if timed is not None:
                return timed(p.phones, p.starts, p.ends, system=p.system)
            return control.synthesize(list(p.segments), system=p.system)
        except np.linalg.LinAlgError as exc:
            # A system MLPG cannot solve (a model with a degenerate precision): the input's fault
            # as far as the caller can tell, never a 500.
            frames = round(p.duration * p.clone.frame_rate)
            raise InvalidInput(
                f"the utterance ({p.duration:.3f} s, {frames} frames) cannot be synthesized: {exc}",
                [FieldError("phones", f"no solution for the control model: {exc}")],
            ) from exc

    def trajectories(self, req: TrajectoryRequest | Prepared) -> Trajectory:
        r"""``req`` may be already :meth:`prepare`\ d (handlers prepare inline, then synthesize)."""
        p = req if isinstance(req, Prepared) else self.prepare(req)
        # the output option travels with the request the Prepared came from (docs/avatars.md)
        target = getattr(p.request, "target", None)
        if target != "parameters":
            from .rigs import check_target

            target = check_target(target)
        syn, memo = self._synthesize_entry(p)
        rate_in = float(syn.frame_rate)
        if target != "parameters" or abs(p.frame_rate - rate_in) > 1e-9:
            # lipsync.resample (FIR + Catmull-Rom, the live stream's resampler too), then the rig map
            from .rigs import convert_trajectory

            out = convert_trajectory(
                p.clone, target, syn.frames, rate_in, p.frame_rate, p.duration, list(syn.gestures)
            )
            return Trajectory(
                p.speaker,
                p.system,
                p.frame_rate,
                out.names,
                0.0,
                out.frames,
                target=out.target,
                events=out.events,
            )
        frames = syn.frames
        if frames.dtype != _F64:  # not asarray(dtype=): it makes a new view of numba's arrays
            frames = frames.astype(np.float64)
        return Trajectory(p.speaker, p.system, p.frame_rate, p.clone.parameters, 0.0, frames, memo)

    def open_stream(self, opts: Any) -> Any:
        """A live stream (:class:`lipsync.streaming.LiveStream`) for ``opts``
        (:class:`lipsync.streaming.StreamOptions`): feed it phones as the TTS produces them, it
        returns frames once fixed (docs/avatars.md, "Streaming")."""
        from .streaming import open_live_stream

        s = self.settings
        speaker = opts.speaker or self.default_speaker
        clone = self._clone(speaker)
        rate = self._frame_rate(clone, opts.frame_rate)
        return open_live_stream(
            clone,
            opts,
            speaker=speaker,
            frame_rate=rate,
            max_phones=s.max_phones,
            max_duration=s.max_duration,
        )

    def export_gltf(self, req: TrajectoryRequest) -> bytes:
        """Binary glTF 2.0 of the clone's mesh, morph targets and the utterance's animation."""
        from .export_gltf import export_clone_glb
        from .rigs import convert_trajectory

        p = self.prepare(req)
        if getattr(p.clone, "shape", None) is None:
            raise InvalidInput(
                f"speaker {p.speaker!r} has no shape model to export",
                [FieldError("speaker", "clone without a shape component")],
            )
        syn = self._synthesize(p)
        out = convert_trajectory(
            p.clone,
            "parameters",
            syn.frames,
            float(syn.frame_rate),
            p.frame_rate,
            p.duration,
            list(syn.gestures),
        )
        return export_clone_glb(p.clone, out.frames, p.frame_rate)

    def trajectory_chunks(self, req: TrajectoryRequest, chunk_frames: int = 0) -> Iterator[TrajectoryChunk]:
        """The trajectory in chunks of ``chunk_frames`` (0: 50). The control models in use are
        utterance-global (MLPG), so chunks follow the whole synthesis; validation faults raise before
        the first chunk."""
        traj = self.trajectories(req)
        n = chunk_frames if chunk_frames > 0 else 50
        total = traj.frames.shape[0]
        header = TrajectoryHeader(traj.speaker, traj.system, traj.frame_rate, traj.parameters, traj.start,
                                  traj.target)
        for i in range(0, max(total, 1), n):
            yield TrajectoryChunk(header, i, traj.frames[i : i + n], last=i + n >= total,
                                  events=traj.events if i == 0 else [])

    def boundaries(self, req: BoundaryRequest | Prepared) -> Boundaries:
        p = req if isinstance(req, Prepared) else self.prepare(req)
        syn = self._synthesize(p)
        gestures = phone_gestures(p.segments, list(syn.gestures))
        phones = [
            PhoneBoundary(a.phone, a.start, a.end, g.start, g.end)
            for a, g in zip(p.segments, gestures, strict=True)
        ]
        return Boundaries(p.speaker, p.system, phones)

    def _render_args(self, req: RenderRequest) -> tuple[Prepared, int, int]:
        from .render import validate_options  # no GL is loaded by this import

        s = self.settings
        size = s.default_size if req.size is None else req.size
        fps: float = s.default_fps if req.fps is None else req.fps
        # every fault of the request at once: the options', then the utterance's
        errors: list[FieldError] = []
        if isinstance(size, int) and not s.min_size <= size <= s.max_size:
            errors.append(FieldError("size", f"must be in [{s.min_size}, {s.max_size}] pixels"))
        opts = {"framing": s.framing, "background": s.background}
        try:
            validate_options(size=s.default_size if errors else size, fps=fps,
                             **{k: v for k, v in opts.items() if v is not None})
        except InvalidInput as exc:
            errors += exc.errors
        try:
            p = self.prepare(req)
        except InvalidInput as exc:
            if not errors:
                raise
            raise InvalidInput(f"{len(errors) + len(exc.errors)} fault(s) in the render request",
                               [*errors, *exc.errors]) from None
        if errors:
            raise InvalidInput(f"{len(errors)} invalid render option(s)", errors)
        if not _can_render(p.clone):
            raise InvalidInput(
                f"speaker {p.speaker!r} has no shape and appearance model to render with",
                [FieldError("speaker", "cannot be rendered")],
            )
        return p, int(size), int(fps)

    def submit_render(self, req: RenderRequest) -> Future[RenderResult | _Failure]:
        """Validate and synthesize here (a few ms), render in the pool; :class:`Overloaded` at once
        when the pool and its queue are full."""
        if self.draining:
            raise Unavailable("the server is shutting down")
        p, size, fps = self._render_args(req)
        syn = self._synthesize(p)
        frames = _Frames(np.asarray(syn.frames, dtype=np.float64), float(syn.frame_rate), p.duration)
        if req.audio is not None:
            check_wav(req.audio, frames.frames.shape[0] / frames.frame_rate)
        return self.pool.submit(p.speaker, frames, size, fps, req.audio)

    @staticmethod
    def _unwrap(result: RenderResult | _Failure) -> RenderResult:
        if isinstance(result, _Failure):
            raise result.error()
        return result

    def render(self, req: RenderRequest, timeout: float | None = None) -> RenderResult:
        fut = self.submit_render(req)
        limit = (
            self.settings.render_timeout if timeout is None else min(timeout, self.settings.render_timeout)
        )
        try:
            return self._unwrap(fut.result(timeout=limit))
        except CancelledError:
            raise self._cancelled() from None
        except TimeoutError:
            fut.cancel()
            raise DeadlineExceeded(f"the render took longer than {limit:.1f} s") from None
        except BrokenProcessPool as exc:
            self.pool.restart()
            raise Unavailable("a render worker died; the pool is restarting") from exc

    async def render_async(self, req: RenderRequest, executor: Executor | None = None) -> RenderResult:
        """:meth:`render` for an event loop: validation and synthesis run on ``executor``, then the
        loop awaits the pool without blocking."""
        loop = asyncio.get_running_loop()
        fut = await loop.run_in_executor(executor, self.submit_render, req)
        limit = self.settings.render_timeout
        try:
            return self._unwrap(await asyncio.wait_for(asyncio.wrap_future(fut), limit))
        except asyncio.CancelledError:
            task = asyncio.current_task()
            if fut.cancelled() and (task is None or not task.cancelling()):  # the drain, not our caller
                raise self._cancelled() from None
            raise
        except (TimeoutError, asyncio.TimeoutError):
            fut.cancel()
            raise DeadlineExceeded(f"the render took longer than {limit:.1f} s") from None
        except BrokenProcessPool as exc:
            self.pool.restart()
            raise Unavailable("a render worker died; the pool is restarting") from exc

    def render_chunks(
        self, req: RenderRequest, chunk_bytes: int = 64 * 1024, timeout: float | None = None
    ) -> Iterator[bytes]:
        result = self.render(req, timeout)
        for i in range(0, len(result.mp4), chunk_bytes):
            yield result.mp4[i : i + chunk_bytes]


__all__ = [
    "Boundaries",
    "BoundaryRequest",
    "LabelText",
    "LipsyncService",
    "PhoneBoundary",
    "PhoneSpec",
    "Prepared",
    "RenderRequest",
    "RenderResult",
    "SpeakerInfo",
    "Trajectory",
    "TrajectoryChunk",
    "TrajectoryRequest",
    "Utterance",
    "check_wav",
    "decode_base64_audio",
    "resample_frames",
    "LABEL_CONTENT_TYPES",
    "LABEL_FORMATS",
]
