"""The gRPC handlers of ``lipsync.v1.Lipsync``: each converts its message to the domain
(:mod:`.convert`), calls the service and converts the answer back; :func:`.status.handled` maps
faults. The live stream (``StreamUtterance``) is :mod:`.stream`."""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterator
from typing import Any, TypeVar

import grpc

from ...core import BoundaryRequest, LipsyncService, RenderRequest, TrajectoryRequest
from ...core.budget import Lane, Slots, by_size
from ...core.budget import deadline_in as budget_scope
from ...errors import DeadlineExceeded, FieldError, NotFound
from ..proto.lipsync.v1 import lipsync_pb2 as pb
from ..proto.lipsync.v1 import lipsync_pb2_grpc as pb_grpc
from ..wire import boundary_fields, too_large
from .convert import avatar_pb, events_pb, speaker_pb, utterance_fields, warnings_pb
from .flow import paced, within_limits
from .status import decoded, handled
from .stream import stream_utterance

T = TypeVar("T")

#: Handler threads kept free of streaming calls, for unary calls and health checks (a streaming
#: call holds its thread while it waits for the client: its next message, or room to send).
FREE_THREADS = 4


def live_stream_limit(grpc_threads: int) -> int:
    """Streaming calls (``StreamUtterance``, ``StreamTrajectories``, ``StreamRender``) a server takes
    at once: ``grpc_threads - FREE_THREADS``, at least 1."""
    return max(1, grpc_threads - FREE_THREADS)


class LipsyncServicer(pb_grpc.LipsyncServicer):
    def __init__(self, service: LipsyncService) -> None:
        self.service = service
        self.settings = service.settings
        self.live_limit = live_stream_limit(self.settings.grpc_threads)
        self.streams = Slots("streaming calls", self.live_limit,
                             f"LIPSYNC_GRPC_THREADS - {FREE_THREADS}", self.settings.retry_after)
        #: large requests run in a lane of their own at a lower CPU priority (REST's Context.heavy):
        #: the handler threads stay free for health checks and small calls
        self.heavy = Lane("large gRPC", self.settings.heavy_threads, self.settings.heavy_queue,
                          self.settings.retry_after, self.settings.heavy_nice)

    def _paced(self, context: grpc.ServicerContext, messages: Iterator[T], method: str) -> Iterator[T]:
        """``messages`` of the streaming call ``method`` in one of the server's stream slots, each
        taken by the client within ``send_timeout`` (:func:`.flow.paced`)."""
        slot = self.streams.take(method)
        try:
            yield from paced(context, messages, self.settings.send_timeout)
        finally:
            slot.release()

    def _check_size(self, request: Any, media: bool = False) -> None:
        """The REST limits: ``max_body_bytes`` for a request with media (a render's audio and
        avatar), the settings' ``text_limit`` for one without."""
        limit = self.settings.max_body_bytes if media else self.settings.text_limit
        if request.ByteSize() > limit:
            raise too_large("request", limit)

    def _work(self, context: grpc.ServicerContext, fn: Any, req: Any) -> Any:
        """``fn(req)`` under the request time limit: in this handler thread when the request is
        small, else in the lane of large requests (RESOURCE_EXHAUSTED when it is full)."""
        seconds = self._deadline(context, self.settings.request_timeout)
        work, small = by_size(self.service, req, self.settings.inline_max_duration)
        if small:
            with budget_scope(seconds):
                return fn(work)
        return self.heavy.submit(time.monotonic() + seconds, fn, work).result()

    def _deadline(self, context: grpc.ServicerContext, limit: float) -> float:
        remaining = context.time_remaining()
        return limit if remaining is None else max(0.0, min(limit, remaining))

    def _after(self, context: grpc.ServicerContext, t0: float, limit: float) -> None:
        """The server's own time limit, checked once the work is done (the client's deadline is
        grpcio's to enforce: comparing with the time it has left *now* would count the work twice)."""
        if time.perf_counter() - t0 > limit + 1e-3:
            raise DeadlineExceeded(f"the request took longer than its time limit ({limit} s)")

    @handled("ListSpeakers")
    def ListSpeakers(
        self, request: pb.ListSpeakersRequest, context: grpc.ServicerContext
    ) -> pb.ListSpeakersResponse:
        return pb.ListSpeakersResponse(
            default_speaker=self.service.default_speaker,
            speakers=[speaker_pb(s) for s in self.service.speakers()],
        )

    @handled("ListAvatars")
    def ListAvatars(
        self, request: pb.ListAvatarsRequest, context: grpc.ServicerContext
    ) -> pb.ListAvatarsResponse:
        return pb.ListAvatarsResponse(avatars=[avatar_pb(a) for a in self.service.avatars()])

    @handled("GetSpeaker")
    def GetSpeaker(self, request: pb.GetSpeakerRequest, context: grpc.ServicerContext) -> pb.Speaker:
        if not request.id:  # as REST's /v1/speakers/{id}: no id names no speaker (not the default one)
            raise NotFound("a speaker id is required", [FieldError("id", "required")])
        return speaker_pb(self.service.speaker(request.id))

    @handled("Trajectories")
    def Trajectories(self, request: pb.TrajectoryRequest, context: grpc.ServicerContext) -> pb.Trajectory:
        self._check_size(request)
        t0 = time.perf_counter()
        t = self._work(context, self.service.trajectories, TrajectoryRequest(
            **utterance_fields(request.utterance), target=request.target or "parameters",
            idle=request.idle if request.HasField("idle") else None,
            seed=request.seed if request.HasField("seed") else None,
        ))
        self._after(context, t0, self.settings.request_timeout)
        return pb.Trajectory(
            target=t.target,
            visemes=events_pb(t.events),
            speaker=t.speaker,
            system=t.system,
            frame_rate=t.frame_rate,
            parameters=t.parameters,
            start=t.start,
            num_frames=t.frames.shape[0],
            values=t.frames.ravel().tolist(),
            head=[] if t.head is None else t.head.ravel().tolist(),
            warnings=warnings_pb(t.warnings),
        )

    @handled("StreamTrajectories", streaming=True)
    def StreamTrajectories(
        self, request: pb.TrajectoryRequest, context: grpc.ServicerContext
    ) -> Iterator[pb.TrajectoryChunk]:
        self._check_size(request)
        req = TrajectoryRequest(
            **utterance_fields(request.utterance), target=request.target or "parameters",
            idle=request.idle if request.HasField("idle") else None,
            seed=request.seed if request.HasField("seed") else None,
        )
        first = True
        t0 = time.perf_counter()
        chunks = self._paced(context, self.service.trajectory_chunks(req, request.chunk_frames),
                             "StreamTrajectories")
        # the whole synthesis (under the deadline; a large one in the lane) before the first chunk
        head = self._work(context, lambda _: next(chunks, None), req)
        for chunk in itertools.chain([head] if head is not None else [], chunks):
            if first:  # the whole synthesis ran before the first chunk: the unary call's time limit
                self._after(context, t0, self.settings.request_timeout)
            msg = pb.TrajectoryChunk(
                first_frame=chunk.first_frame,
                num_frames=chunk.frames.shape[0],
                values=chunk.frames.ravel().tolist(),
                last=chunk.last,
                visemes=events_pb(chunk.events),
            )
            if first:
                h = chunk.header
                msg.speaker, msg.system, msg.frame_rate, msg.start, msg.target = (
                    h.speaker,
                    h.system,
                    h.frame_rate,
                    h.start,
                    h.target,
                )
                msg.parameters.extend(h.parameters)
                msg.warnings.extend(warnings_pb(h.warnings))
                first = False
            yield msg

    @handled("StreamUtterance", streaming=True)
    def StreamUtterance(
        self, request_iterator: Iterator[Any], context: grpc.ServicerContext
    ) -> Iterator[pb.TrajectoryChunk]:
        s = self.settings
        requests = within_limits(map(decoded, request_iterator), s.stream_idle_timeout, s.stream_timeout,
                                 lambda: self.service.draining)
        yield from self._paced(context, stream_utterance(self.service, requests), "StreamUtterance")

    @handled("Boundaries")
    def Boundaries(self, request: pb.BoundaryRequest, context: grpc.ServicerContext) -> pb.BoundaryResponse:
        self._check_size(request)
        t0 = time.perf_counter()
        req = BoundaryRequest(**utterance_fields(request.utterance))
        b = self._work(context, self.service.boundaries, req)
        self._after(context, t0, self.settings.request_timeout)
        return pb.BoundaryResponse(
            speaker=b.speaker,
            system=b.system,
            phones=[pb.PhoneBoundary(**boundary_fields(p)) for p in b.phones],
            warnings=warnings_pb(b.warnings),
        )

    def _render_request(self, request: pb.RenderRequest) -> RenderRequest:
        self._check_size(request, media=True)
        return RenderRequest(
            **utterance_fields(request.utterance),
            size=request.size or None,
            fps=request.fps or None,
            audio=request.audio_wav or None,
            avatar=request.avatar_glb or None,
            avatar_id=request.avatar_id or None,
            idle=request.idle if request.HasField("idle") else None,
            seed=request.seed if request.HasField("seed") else None,
        )

    @handled("Render")
    def Render(self, request: pb.RenderRequest, context: grpc.ServicerContext) -> pb.Video:
        req = self._render_request(request)
        result = self.service.render(req, timeout=self._deadline(context, self.settings.render_timeout))
        return pb.Video(mp4=result.mp4, frames=result.frames)

    @handled("StreamRender", streaming=True)
    def StreamRender(
        self, request: pb.RenderRequest, context: grpc.ServicerContext
    ) -> Iterator[pb.VideoChunk]:
        req = self._render_request(request)
        chunks = self.service.render_chunks(
            req,
            request.chunk_bytes or 64 * 1024,
            timeout=self._deadline(context, self.settings.render_timeout),
        )
        for data in self._paced(context, chunks, "StreamRender"):
            yield pb.VideoChunk(data=data)

