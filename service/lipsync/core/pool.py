"""The render pool: a bounded pool of *spawned* worker processes, each of which loads the clones and
creates its own GL context once (forking after a GL context exists hangs the child:
docs/service.md). Everything above ``RenderPool`` runs in the workers, never in the parent.

Its health tells the truth (issue 19, attacks 10 and 11): a supervisor thread notices a dead worker
within :data:`SUPERVISE_S` (idle or busy) and replaces the pool once, however many callers fail with
it (:meth:`RenderPool.replace_broken` is idempotent); ``state`` (``/readyz``) and the metrics
``lipsync_render_workers_alive`` / ``lipsync_render_pool_restarts_total`` show it; a pool left
``failed`` is started again every :data:`RETRY_FAILED_S`. The temporary directory the workers write
into is checked at start, after a render's storage fault and then every tick until it works again:
while it is full or unwritable the pool is ``failed`` with the cause and renders get
:class:`~lipsync.errors.InsufficientStorage` (507).
"""

from __future__ import annotations

import errno
import logging
import multiprocessing
import os
import tempfile
import threading
import time
from collections.abc import Mapping
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..clone import load_clone
from ..errors import Disabled, FieldError, InsufficientStorage, LipsyncError, Overloaded, Unavailable
from .metrics import Metrics
from .types import RenderResult

_WORKER: dict[str, Any] = {}
log = logging.getLogger("lipsync.render")

#: how often (s) the supervisor looks at the workers and, after a fault, the temporary directory
SUPERVISE_S = 0.25
#: how long (s) a pool stays ``failed`` before it is started again
RETRY_FAILED_S = 30.0
#: what a full or read-only file system, or a directory without permission, raises
_STORAGE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM})


def storage_fault() -> str | None:
    """Why a render cannot write into the temporary directory (None when it can): a file of 64 KiB
    is created, written, flushed and removed there."""
    where = tempfile.gettempdir()
    try:
        with tempfile.TemporaryFile(prefix="lipsync-check-", dir=where) as f:
            f.write(b"\0" * 65536)
            f.flush()
            os.fsync(f.fileno())
    except OSError as exc:
        return f"the temporary directory {where} is not writable: {exc.strerror or exc}"
    return None


@dataclass(frozen=True)
class _Frames:
    """The part of a synthesis the renderer reads: ``frames`` (T, K) at ``frame_rate`` Hz, and the
    labels' end ``duration`` (s), which fixes the video's frame count at any fps."""

    frames: np.ndarray
    frame_rate: float
    duration: float | None = None
    #: the gestural phone segments (an Oculus-viseme avatar's visemes follow them)
    gestures: tuple[Any, ...] = ()
    idle: bool = True
    seed: int = 0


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
        from ..rigs import rigs_for

        for clone in _WORKER["clones"].values():
            rigs_for(clone)  # the rigs an avatar render needs (~0.4 s a clone), before the first one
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


def _worker_avatar(glb: bytes | None) -> Any:
    """The avatar of these GLB bytes (already validated by the parent), the last 4 kept."""
    if glb is None:
        return None
    import hashlib

    from ..avatar import load_avatar

    cache: dict[str, Any] = _WORKER.setdefault("avatars", {})
    key = hashlib.sha256(glb).hexdigest()
    if key not in cache:
        while len(cache) >= 4:
            cache.pop(next(iter(cache)))
        cache[key] = load_avatar(glb, max_bytes=len(glb))
    return cache[key]


def _worker_render(
    speaker: str, synthesis: _Frames, size: int, fps: int, audio: bytes | None, avatar: bytes | None = None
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
                idle=synthesis.idle,
                seed=synthesis.seed,
                avatar=_worker_avatar(avatar),
                **_render_options(_WORKER["options"]),
            )
            data = out.read_bytes()
    except LipsyncError as exc:
        return _Failure(
            type(exc).__name__, exc.detail, tuple((e.field, e.reason, e.line) for e in exc.errors)
        )
    except OSError as exc:
        if exc.errno not in _STORAGE_ERRNOS:
            raise
        why = f"the render could not be written in {tempfile.gettempdir()}: {exc.strerror or exc}"
        return _Failure("InsufficientStorage", why, (("storage", why, None),))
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
        #: the temporary directory's fault while it lasts (the pool is then ``failed``)
        self.storage_error: str | None = None
        self._closed = False
        self._failed_at = 0.0
        self._restart_lock = threading.Lock()
        from prometheus_client import Counter, Gauge

        self._alive = Gauge("lipsync_render_workers_alive", "Render worker processes alive",
                            registry=metrics.registry)
        self._restarts = Counter("lipsync_render_pool_restarts_total",
                                 "Render pool restarts after a worker died, or a failed start", ["reason"],
                                 registry=metrics.registry)

    def start(self) -> None:
        if self.workers == 0:
            return
        first = not hasattr(self, "_supervisor")  # the supervisor is started once, by the first start
        self.storage_error = storage_fault()
        if self.storage_error:
            self._fail(self.storage_error)
            if first:
                self._start_supervisor()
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
        executor = self._executor
        threading.Thread(target=self._await_ready, args=(pings, executor), daemon=True,
                         name="render-warmup").start()
        if first:
            self._start_supervisor()

    def _await_ready(self, pings: list[Future[str | None]], executor: ProcessPoolExecutor) -> None:
        try:
            errors = [e for e in (p.result() for p in pings) if e]
        except Exception as exc:
            errors = [f"{type(exc).__name__}: {exc}"]
        if executor is not self._executor:  # replaced meanwhile: the new one reports for itself
            return
        if errors:
            self._fail(errors[0])
        else:
            self.error = None
            self.state = "ready"

    def _fail(self, why: str) -> None:
        self.error = why
        self.state = "failed"
        self._failed_at = time.monotonic()

    # -- supervision -------------------------------------------------------------------------------

    def _start_supervisor(self) -> None:
        self._supervisor = threading.Thread(target=self._supervise, daemon=True, name="render-supervisor")
        self._supervisor.start()

    def _dead_worker(self) -> str | None:
        """Why the current executor cannot render any more (a worker died), or None."""
        ex = self._executor
        if ex is None:
            return None
        procs = dict(getattr(ex, "_processes", None) or {})
        dead = [(pid, p.exitcode) for pid, p in procs.items() if p.exitcode is not None]
        if dead:
            pid, code = dead[0]
            return f"render worker {pid} died (exit code {code})"
        if getattr(ex, "_broken", False):
            return f"the render pool broke: {ex._broken}"  # type: ignore[attr-defined]
        return None

    def _supervise(self) -> None:
        """The supervisor's loop (module docstring)."""
        while not self._closed:
            try:
                self._tick()
            except Exception:  # the supervisor must outlive whatever one look at the pool raises
                log.exception("render supervisor")
            time.sleep(SUPERVISE_S)

    def _tick(self) -> None:
        alive = 0
        ex = self._executor
        if ex is not None:
            alive = sum(p.exitcode is None for p in dict(getattr(ex, "_processes", None) or {}).values())
        self._alive.set(alive)
        if self.storage_error is not None:
            self.storage_error = storage_fault()
            if self.storage_error is None:
                log.warning("render pool: the temporary directory is writable again; restarting")
                self._replace("storage")
            return
        why = self._dead_worker() if self.state in ("ready", "starting") else None
        if why:
            log.warning("render pool: %s; replacing the pool", why)
            self.error = why
            self.replace_broken()
        elif self.state == "failed" and time.monotonic() - self._failed_at > RETRY_FAILED_S:
            log.warning("render pool: failed (%s); starting it again", self.error)
            self._replace("failed")

    def replace_broken(self) -> bool:
        """Replace the pool if its current executor has a dead worker; True when this call did.
        Idempotent: every caller that failed with the same dead worker may call it, only the first
        restarts (the replacement has no dead worker)."""
        with self._restart_lock:
            if self._dead_worker() is None:
                return False
            self._replace("worker died", locked=True)
            return True

    def _replace(self, reason: str, locked: bool = False) -> None:
        if not locked:
            with self._restart_lock:
                self._replace(reason, locked=True)
            return
        self._restarts.labels(reason).inc()
        self.restart()

    def storage_failed(self, why: str) -> None:
        """A render could not write its file: the pool is ``failed`` until the supervisor finds the
        temporary directory writable again."""
        self.storage_error = why
        self._fail(why)

    @property
    def in_flight(self) -> int:
        return self._admitted

    def submit(
        self, speaker: str, synthesis: _Frames, size: int, fps: int, audio: bytes | None,
        avatar: bytes | None = None,
    ) -> Future[RenderResult | _Failure]:
        if self.workers == 0 or (self._executor is None and self.storage_error is None):
            raise Disabled("rendering is disabled on this server (workers = 0)",
                           [FieldError("workers", "the server was started with no render workers")])
        if self.storage_error is not None:
            raise InsufficientStorage(self.storage_error, [FieldError("storage", self.storage_error)])
        if self.state == "failed" or self._executor is None:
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
            fut = self._executor.submit(_worker_render, speaker, synthesis, size, fps, audio, avatar)
        except (BrokenProcessPool, RuntimeError) as exc:
            self._release(None)
            self.replace_broken()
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
            elif isinstance(result, _Failure) and result.cls == "InsufficientStorage":
                self.storage_failed(result.detail)

    def restart(self) -> None:
        old = self._executor
        self.state = "starting"
        if old is not None:
            old.shutdown(wait=False, cancel_futures=True)
        self.start()

    def close(self, wait: bool = True) -> None:
        self._closed = True
        if self._executor is not None:
            # renders still queued are not started (their callers are gone or told to retry);
            # with ``wait`` the running ones finish
            self._executor.shutdown(wait=wait, cancel_futures=True)
            self._executor = None
