"""The render pool: a bounded pool of *spawned* worker processes, each of which loads the clones and
creates its own GL context once (forking after a GL context exists hangs the child:
docs/service.md). Everything above ``RenderPool`` runs in the workers, never in the parent.
"""

from __future__ import annotations

import multiprocessing
import tempfile
import threading
from collections.abc import Mapping
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..clone import load_clone
from ..errors import Disabled, FieldError, LipsyncError, Overloaded, Unavailable
from .metrics import Metrics
from .types import RenderResult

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
        from .. import errors as errors_mod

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
        from ..render import render_mp4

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
    from ..render import render_mp4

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
