"""The one service object behind REST, gRPC and the live streams: :class:`LipsyncService`.

It owns the operations (trajectories, boundaries, glTF export, renders, live streams) and wires the
parts each job has a module of its own for: :mod:`.prepare` checks every request (the one
normaliser), :mod:`.cache` memoises syntheses, :mod:`.pool` renders in spawned processes,
:mod:`.metrics` counts. The clones are loaded once, at construction
(:func:`lipsync.clone.discovery.load_checked_clones`). Wire adapters (:mod:`lipsync.api.http`,
:mod:`lipsync.api.grpc`) only convert wire <-> :mod:`.types`.
"""

from __future__ import annotations

import asyncio
import dataclasses
import threading
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import CancelledError, Executor, Future
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

import numpy as np

from ..avatar import Avatar, avatar_ids, load_avatar, read_avatar_file
from ..clone import Clone
from ..clone.discovery import load_checked_clones
from ..errors import CloneError, DeadlineExceeded, FieldError, InvalidInput, LipsyncError, Unavailable
from ..rigs import rigs_for
from ..segments import Segment
from ..settings import Settings
from . import budget
from .audio import check_wav
from .cache import SynthesisCache
from .metrics import Metrics
from .pool import _DRAINED, RenderPool, _Failure, _Frames
from .prepare import Normaliser
from .types import (
    Boundaries,
    BoundaryRequest,
    PhoneBoundary,
    Prepared,
    RenderRequest,
    RenderResult,
    SpeakerInfo,
    Trajectory,
    TrajectoryChunk,
    TrajectoryHeader,
    TrajectoryRequest,
    Utterance,
)

_F64 = np.dtype(np.float64)
#: what :meth:`LipsyncService.readiness` can require
CAPABILITIES = ("clones", "renderer")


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



def _check_seed(seed: object) -> int:
    """The idle behaviour's seed (None: 0); :class:`InvalidInput` naming ``seed`` otherwise."""
    if seed is None:
        return 0
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**31:
        raise InvalidInput("invalid seed", [FieldError("seed", "an integer in [0, 2^31)")])
    return int(seed)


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
        #: server-side avatars by id: (file mtime, validated avatar)
        self._avatars: dict[str, tuple[int | None, Avatar]] = {}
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
        self.normaliser = Normaliser(self.settings, self.clones, self.default_speaker)
        self.cache = SynthesisCache(self.settings.synthesis_cache, self.metrics)
        for clone in self.clones.values():  # compiled kernels and tables before the first request
            warm = getattr(clone.control, "warm_up", None)
            if warm is not None:
                warm()
            # the rig maps' mesh geometry (0.1-0.4 s a clone), else built by the first rig request
            rigs_for(clone)
        if start_renderer:
            self.pool.start()

    # -- lifecycle ---------------------------------------------------------------------------------

    def capabilities(self) -> dict[str, dict[str, Any]]:
        """Each capability's state: ``clones`` (trajectories, boundaries, export; ``ready`` once this
        object exists, since the clones are loaded at construction) and ``renderer`` (the render
        pool: ``starting | ready | failed | disabled``, with ``error`` when it failed)."""
        renderer: dict[str, Any] = {"state": self.pool.state}
        if self.pool.error:
            renderer["error"] = self.pool.error
        return {"clones": {"state": "ready", "speakers": sorted(self.clones)}, "renderer": renderer}

    def readiness(self, require: Sequence[str] = ("clones",)) -> dict[str, Any]:
        """``ready`` is true while not draining and every capability in ``require`` (names of
        :data:`CAPABILITIES`) is ``ready``: by default the clones only, so trajectories are served
        while the renderer still starts (or after it failed, when ``/v1/render`` answers 503 with
        the cause); a render-only pool asks ``require=("clones", "renderer")``. The flat
        ``speakers``/``renderer``/``renderer_error`` fields stay for older probes."""
        unknown = [r for r in require if r not in CAPABILITIES]
        if unknown:
            raise InvalidInput(f"unknown capability {unknown[0]!r}",
                               [FieldError("require", f"choose from {', '.join(CAPABILITIES)}")])
        caps = self.capabilities()
        ok = not self.draining and all(caps[r]["state"] == "ready" for r in require)
        out: dict[str, Any] = {"ready": ok, "require": list(require), "capabilities": caps,
                               "speakers": sorted(self.clones), "renderer": self.pool.state}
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
        clone = self.normaliser.clone(speaker_id, "id")
        meta = clone.meta
        report = meta.get("report") or {}
        return SpeakerInfo(
            id=speaker_id,
            name=clone.name,
            frame_rate=clone.frame_rate,
            parameters=clone.parameters,
            units=_units(meta.get("units"), clone.parameters),
            phone_set=str(meta.get("phone_set", "arpabet")),
            systems=self.normaliser.systems(clone),
            can_render=_can_render(clone) and self.pool.workers > 0,
            report=dict(report) if isinstance(report, Mapping) else {"summary": str(report)},
        )

    def prepare(self, req: Utterance) -> Prepared:
        """Validate and normalise a request (:meth:`lipsync.core.prepare.Normaliser.prepare`), and
        check its cost against ``max_request_cost`` before any work (:mod:`.budget`)."""
        p = self.normaliser.prepare(req)
        budget.check_cost(p, self.settings.max_request_cost)
        return p

    # -- operations --------------------------------------------------------------------------------

    def _synthesize(self, p: Prepared) -> Any:
        return self.cache.get(p, self._synthesize_uncached)[0]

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
            from ..rigs import check_target

            target = check_target(target)
        syn, memo = self.cache.get(p, self._synthesize_uncached)
        budget.checkpoint()  # a request past its deadline stops between stages (its caller has a 504)
        rate_in = float(syn.frame_rate)
        if target != "parameters" or abs(p.frame_rate - rate_in) > 1e-9:
            # lipsync.resample (FIR + Catmull-Rom, the live stream's resampler too), then the rig map
            from ..rigs import convert_trajectory

            out = convert_trajectory(
                p.clone, target, syn.frames, rate_in, p.frame_rate, p.duration, list(syn.gestures), p.segments
            )
            frames_out, head = out.frames, None
            asked = p.request
            if out.target == "arkit" and getattr(asked, "idle", None) is not False:
                # the renderer's idle behaviour (same seed, same blinks) for avatars driven elsewhere
                from ..idle import arkit_idle, idle_track

                seed = _check_seed(getattr(asked, "seed", None))
                n = len(frames_out)
                track = idle_track(n / p.frame_rate, p.frame_rate, seed, n_frames=n)
                frames_out, head = arkit_idle(out.names, frames_out, track), track.head
            return Trajectory(
                p.speaker,
                p.system,
                p.frame_rate,
                out.names,
                0.0,
                frames_out,
                target=out.target,
                events=out.events,
                head=head,
                warnings=p.warnings,
            )
        frames = syn.frames
        if frames.dtype != _F64:  # not asarray(dtype=): it makes a new view of numba's arrays
            frames = frames.astype(np.float64)
        return Trajectory(p.speaker, p.system, p.frame_rate, p.clone.parameters, 0.0, frames, memo,
                          warnings=p.warnings)

    def open_stream(self, opts: Any) -> Any:
        """A live stream (:class:`lipsync.streaming.LiveStream`) for ``opts``
        (:class:`lipsync.streaming.StreamOptions`): feed it phones as the TTS produces them, it
        returns frames once fixed (docs/avatars.md, "Streaming")."""
        from ..streaming import open_live_stream

        speaker = opts.speaker or self.default_speaker
        clone = self.normaliser.clone(speaker)
        rate = self.normaliser.frame_rate(clone, opts.frame_rate)
        opts = dataclasses.replace(opts, seed=_check_seed(opts.seed))
        return open_live_stream(clone, opts, speaker=speaker, frame_rate=rate,
                                phones=self.normaliser.stream_phones)

    def export_gltf(self, req: TrajectoryRequest) -> bytes:
        """Binary glTF 2.0 of the clone's mesh, morph targets and the utterance's animation."""
        from ..export_gltf import export_clone_glb
        from ..rigs import convert_trajectory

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
                                  traj.target, traj.warnings)
        for i in range(0, max(total, 1), n):
            yield TrajectoryChunk(header, i, traj.frames[i : i + n], last=i + n >= total,
                                  events=traj.events if i == 0 else [])

    def boundaries(self, req: BoundaryRequest | Prepared) -> Boundaries:
        p = req if isinstance(req, Prepared) else self.prepare(req)
        syn = self._synthesize(p)
        budget.checkpoint()
        gestures = phone_gestures(p.segments, list(syn.gestures))
        phones = [
            PhoneBoundary(a.phone, a.start, a.end, g.start, g.end)
            for a, g in zip(p.segments, gestures, strict=True)
        ]
        return Boundaries(p.speaker, p.system, phones, p.warnings)

    def _render_args(self, req: RenderRequest) -> tuple[Prepared, int, int]:
        from ..render import validate_options  # no GL is loaded by this import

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
        _check_seed(req.seed)
        return p, int(size), int(fps)

    def avatar_bytes(self, req: RenderRequest) -> bytes | None:
        """The request's avatar as validated GLB bytes: its upload or the server-side ``avatar_id``
        (``settings.avatars``); :class:`BadAvatar`, :class:`PayloadTooLarge` or :class:`NotFound`
        naming the field ``avatar`` otherwise. Validated here so a bad avatar never reaches a worker."""
        if req.avatar is not None and req.avatar_id is not None:
            raise InvalidInput("two avatars: an upload and a server-side id",
                               [FieldError("avatar", "give the GLB part or the avatar id, not both")])
        if req.avatar is None and req.avatar_id is None:
            return None
        if req.avatar is not None:
            load_avatar(req.avatar, "upload", max_bytes=self.settings.max_avatar_bytes)
            return req.avatar
        self.avatar(str(req.avatar_id))
        return (Path(str(self.settings.avatars)) / f"{req.avatar_id}.glb").read_bytes()

    def avatar(self, avatar_id: str) -> Avatar:
        """A server-side avatar by id (validated and cached; :class:`NotFound` if unknown)."""
        path = None if self.settings.avatars is None else Path(self.settings.avatars) / f"{avatar_id}.glb"
        stamp = path.stat().st_mtime_ns if path is not None and path.is_file() else None
        hit = self._avatars.get(avatar_id)
        if hit is not None and hit[0] == stamp:
            return hit[1]
        a = read_avatar_file(self.settings.avatars, avatar_id, max_bytes=self.settings.max_avatar_bytes)
        self._avatars[avatar_id] = (stamp, a)
        return a

    def avatars(self) -> list[dict[str, Any]]:
        """The server-side avatars (``settings.avatars``): id and summary each; a file that fails
        validation is listed with its ``error`` instead of hiding the directory."""
        out: list[dict[str, Any]] = []
        for aid in avatar_ids(self.settings.avatars):
            try:
                out.append({"id": aid, **self.avatar(aid).summary()})
            except LipsyncError as exc:
                out.append({"id": aid, "error": str(exc)})
        return out

    def submit_render(self, req: RenderRequest) -> Future[RenderResult | _Failure]:
        """Validate and synthesize here (a few ms), render in the pool; :class:`Overloaded` at once
        when the pool and its queue are full."""
        if self.draining:
            raise Unavailable("the server is shutting down")
        p, size, fps = self._render_args(req)
        avatar = self.avatar_bytes(req)
        syn = self._synthesize(p)
        frames = _Frames(np.asarray(syn.frames, dtype=np.float64), float(syn.frame_rate), p.duration,
                         tuple(syn.gestures) if avatar is not None else (),
                         idle=req.idle is not False, seed=int(req.seed or 0))
        if req.audio is not None:
            check_wav(req.audio, frames.frames.shape[0] / frames.frame_rate)
        return self.pool.submit(p.speaker, frames, size, fps, req.audio, avatar)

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
            self.pool.replace_broken()  # once, whoever else failed with the same worker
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
            self.pool.replace_broken()  # once, whoever else failed with the same worker
            raise Unavailable("a render worker died; the pool is restarting") from exc

    def render_chunks(
        self, req: RenderRequest, chunk_bytes: int = 64 * 1024, timeout: float | None = None
    ) -> Iterator[bytes]:
        result = self.render(req, timeout)
        for i in range(0, len(result.mp4), chunk_bytes):
            yield result.mp4[i : i + chunk_bytes]


