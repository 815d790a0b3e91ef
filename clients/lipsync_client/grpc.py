"""gRPC client (``lipsync.v1.Lipsync``), synchronous :class:`GrpcClient` and asynchronous
:class:`AsyncGrpcClient` (``grpc.aio``), with the methods of the REST clients and the same results.

Faults arrive as :class:`~lipsync_client.models.ProblemError`, built from the RFC 7807 problem the
server puts in the trailing metadata ``lipsync-problem-bin``; ``RESOURCE_EXHAUSTED`` (render queue
full) and ``UNAVAILABLE`` are retried, waiting the ``retry-after`` trailing metadata when present;
``UNIMPLEMENTED`` (rendering disabled on the server, an RPC it does not know) never is.

A ``dns:///host:port`` target is balanced per call over every address (``round_robin``), which is
how to reach all pods of a headless Kubernetes Service (docs/deploy.md).

Layout (docs/clients.md): :class:`_GrpcBase` owns what both clients share, with no I/O (request
messages, result decoding, judging a failed call for the retry policy, mapping it to the caller's
error); :mod:`~lipsync_client.grpc_codec` the protobuf conversions; :mod:`~lipsync_client.grpc_live`
the live stream's request feeds. The module is over 500 lines because the two public classes'
typed method signatures, the API, are most of it: each method body is a line or two.
"""

from __future__ import annotations

import asyncio
import json
import os
import time
from collections.abc import (
    AsyncIterable,
    AsyncIterator,
    Awaitable,
    Callable,
    Iterable,
    Iterator,
    Sequence,
)
from typing import Any, ClassVar, TypeVar

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc
from lipsync.api.proto.lipsync.v1 import lipsync_pb2 as pb
from lipsync.api.proto.lipsync.v1 import lipsync_pb2_grpc as pb_grpc

from .avatars import Avatar, AvatarLike
from .base import Awaiting, Blocking, Call, ClientBase
from .grpc_codec import (
    HTTP_STATUS,
    PROBLEM_KEY,
    SERVICE,
    AudioLike,
    _audio,
    _avatar,
    _boundaries,
    _ChunkReader,
    _speaker,
    _stream_options,
    _trajectories,
    _utterance,
    avatar_fields,
    problem_from_rpc,
    status_code,
    trailing,
)
from .grpc_live import _Feed, _utterance_requests, _utterance_requests_async
from .models import (
    Boundaries,
    Labels,
    PhoneLike,
    Speaker,
    Speakers,
    Trajectories,
    TrajectoryChunk,
    TransportError,
    Video,
    check_speaker_id,
    check_timeout,
)
from .retry import Fault, RetryPolicy, parse_retry_after

__all__ = ["HTTP_STATUS", "PROBLEM_KEY", "SERVICE", "AsyncGrpcClient", "GrpcClient", "problem_from_rpc"]

DEFAULT_TARGET = "127.0.0.1:50051"
HEALTH = "Health/Check"
T = TypeVar("T")

#: What a server-streaming call's first read gives when the stream is empty.
_END = object()


def _channel_options(target: str, options: Sequence[tuple[str, Any]]) -> list[tuple[str, Any]]:
    opts: list[tuple[str, Any]] = [
        # An MP4 of a long utterance exceeds grpc's default 4 MiB receive limit.
        ("grpc.max_receive_message_length", 512 * 1024 * 1024),
        ("grpc.max_send_message_length", 64 * 1024 * 1024),
        ("grpc.keepalive_time_ms", 30_000),
    ]
    if target.startswith("dns:"):
        opts.append(("grpc.service_config", json.dumps({"loadBalancingConfig": [{"round_robin": {}}]})))
    names = {k for k, _ in options}
    return [o for o in opts if o[0] not in names] + list(options)


def _same(answer: T) -> T:
    return answer


def _health(r: health_pb2.HealthCheckResponse) -> dict[str, Any]:
    return {"status": "ok" if r.status == health_pb2.HealthCheckResponse.SERVING else "down"}


def _ready(r: health_pb2.HealthCheckResponse) -> dict[str, Any]:
    return {"ready": r.status == health_pb2.HealthCheckResponse.SERVING}


def _speakers(r: pb.ListSpeakersResponse) -> Speakers:
    return Speakers(r.default_speaker, [_speaker(s) for s in r.speakers])


def _avatars(r: pb.ListAvatarsResponse) -> list[Avatar]:
    return [_avatar(a) for a in r.avatars]


def _video(r: pb.Video) -> Video:
    return Video(r.mp4)


class _GrpcBase(ClientBase):
    """What the sync and async clients share: target, metadata, channel, request messages, result
    decoding, and the judging of a failed call's status for the retry policy."""

    errors: ClassVar[tuple[type[Exception], ...]] = (grpc.RpcError,)
    _stub: Any
    _health: Any

    def __init__(
        self,
        target: str | None,
        *,
        timeout: float,
        render_timeout: float,
        retry: RetryPolicy | None,
        api_key: str | None,
    ) -> None:
        super().__init__(timeout=timeout, render_timeout=render_timeout, retry=retry, api_key=api_key)
        self.target = target or os.environ.get("LIPSYNC_GRPC") or DEFAULT_TARGET
        key = self.api_key
        self.metadata: tuple[tuple[str, str], ...] = (("authorization", f"Bearer {key}"),) if key else ()

    def _connect(self, channels: Any, credentials: grpc.ChannelCredentials | None,
                 options: Sequence[tuple[str, Any]]) -> None:
        """Opens the channel with ``channels`` (the ``grpc`` or ``grpc.aio`` module) and its stubs."""
        opts = _channel_options(self.target, options)
        self._channel = (
            channels.secure_channel(self.target, credentials, options=opts)
            if credentials
            else channels.insecure_channel(self.target, options=opts)
        )
        self._stub = pb_grpc.LipsyncStub(self._channel)
        self._health = health_pb2_grpc.HealthStub(self._channel)

    def _rpc(self, call: Call[Any]) -> Callable[..., Any]:
        """The stub method of ``call``, bound to this client's deadline and metadata."""
        fn = self._health.Check if call.name == HEALTH else getattr(self._stub, call.name)
        return lambda: fn(call.request, timeout=call.timeout, metadata=self.metadata)

    # -- sans-I/O halves of a try ---------------------------------------------------------------------

    def _judge(self, outcome: Any) -> Fault | None:
        if not isinstance(outcome, grpc.RpcError):
            return None
        meta = trailing(outcome)
        code = status_code(outcome)
        # UNAVAILABLE without a problem: no lipsync server answered (refused, DNS, TLS).
        return Fault(code=code, retry_after=parse_retry_after(meta.get("retry-after")),
                     connection=code == "UNAVAILABLE" and PROBLEM_KEY not in meta)

    def _error(self, call: Call[Any], outcome: Exception, attempts: int) -> Exception:
        assert isinstance(outcome, grpc.RpcError)
        code, meta = status_code(outcome), trailing(outcome)
        if code == "UNAVAILABLE" and PROBLEM_KEY not in meta:
            details = outcome.details() if hasattr(outcome, "details") else outcome
            return TransportError(f"{call.name} {self.target}: {details}")
        if code == "DEADLINE_EXCEEDED" and PROBLEM_KEY not in meta:
            return TransportError(f"{call.name} {self.target}: no answer within the time limit")
        return problem_from_rpc(outcome, attempts)

    # -- the operations, as calls ------------------------------------------------------------------------

    def _call(self, method: str, request: Any, decode: Callable[[Any], T] = _same,
              timeout: float | None = None) -> Call[T]:
        return Call(method, request, decode, timeout or self.timeout)

    def _health_check(self, service: str, decode: Callable[[Any], T]) -> Call[T]:
        return self._call(HEALTH, health_pb2.HealthCheckRequest(service=service), decode)

    def _speaker_call(self, speaker_id: str) -> Call[Speaker]:
        return self._call("GetSpeaker", pb.GetSpeakerRequest(id=check_speaker_id(speaker_id)), _speaker)

    @staticmethod
    def _trajectory_request(phones: Sequence[PhoneLike] | None, labels: Labels | None, speaker: str | None,
                            system: str, phone_set: str | None, language: str | None,
                            approximate: bool | None, frame_rate: float | None, target: str,
                            chunk_frames: int = 0) -> pb.TrajectoryRequest:
        utterance = _utterance(phones, labels, speaker, system, phone_set, frame_rate, language, approximate)
        return pb.TrajectoryRequest(utterance=utterance, target=target, chunk_frames=chunk_frames)

    @staticmethod
    def _boundary_request(phones: Sequence[PhoneLike] | None, labels: Labels | None, speaker: str | None,
                          system: str, phone_set: str | None, language: str | None,
                          approximate: bool | None) -> pb.BoundaryRequest:
        utterance = _utterance(phones, labels, speaker, system, phone_set, None, language, approximate)
        return pb.BoundaryRequest(utterance=utterance)

    @staticmethod
    def _render_request(
        phones: Sequence[PhoneLike] | None,
        labels: Labels | None,
        audio: AudioLike,
        size: int | None,
        fps: float | None,
        speaker: str | None,
        system: str,
        phone_set: str | None,
        language: str | None,
        approximate: bool | None,
        avatar: AvatarLike = None,
        chunk_bytes: int = 0,
    ) -> pb.RenderRequest:
        return pb.RenderRequest(
            utterance=_utterance(phones, labels, speaker, system, phone_set, None, language, approximate),
            size=int(size or 0),
            fps=float(fps or 0.0),
            audio_wav=_audio(audio),
            chunk_bytes=chunk_bytes,
            **avatar_fields(avatar),
        )


class GrpcClient(_GrpcBase, Blocking):
    """Synchronous gRPC client. ``target`` is ``host:port`` (default ``$LIPSYNC_GRPC`` or
    ``127.0.0.1:50051``) or ``dns:///host:port``; ``timeout`` (s) is each call's deadline but
    ``render``'s (``render_timeout``); ``credentials`` makes a TLS channel; ``sleep`` waits between
    tries (tests inject a recorder)."""

    def __init__(
        self,
        target: str | None = None,
        *,
        timeout: float = 30.0,
        render_timeout: float = 300.0,
        retry: RetryPolicy | None = None,
        api_key: str | None = None,
        credentials: grpc.ChannelCredentials | None = None,
        options: Sequence[tuple[str, Any]] = (),
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        super().__init__(target, timeout=timeout, render_timeout=render_timeout, retry=retry, api_key=api_key)
        self.sleep = sleep
        self._connect(grpc, credentials, options)

    def _send(self, call: Call[Any]) -> Any:
        return self._rpc(call)()

    def close(self) -> None:
        self._channel.close()

    def call(self, method: str, request: Any, timeout: float | None = None) -> Any:
        """One unary call of ``lipsync.v1.Lipsync/<method>`` with retries."""
        return self._run(self._call(method, request, timeout=timeout))

    def stream(self, method: str, request: Any, timeout: float | None = None) -> Iterator[Any]:
        """A server-streaming call, retried (as :meth:`call`) only until its first message arrives:
        after that a retry would repeat what was already handed out."""
        call: Call[Any] = self._call(method, request, timeout=timeout)

        def start() -> tuple[Iterator[Any], Any]:
            responses = self._rpc(call)()
            return responses, next(responses, _END)

        (responses, first), attempts = self._tried(call, start)
        if first is _END:
            return
        yield first
        try:
            yield from responses
        except grpc.RpcError as exc:
            raise self._error(call, exc, attempts) from exc

    def stream_trajectories(
        self,
        phones: Sequence[PhoneLike] | None = None,
        *,
        labels: Labels | None = None,
        speaker: str | None = None,
        system: str = "phmm",
        phone_set: str | None = None,
        language: str | None = None,
        approximate: bool | None = None,
        frame_rate: float | None = None,
        chunk_frames: int = 0,
        target: str = "parameters",
    ) -> Iterator[TrajectoryChunk]:
        """The trajectory in chunks of ``chunk_frames`` frames (0: the server's 50) as they are made;
        ``target`` as in :meth:`trajectories`; for ``azure`` the first chunk carries every viseme
        ``events`` (an older server sends none)."""
        req = self._trajectory_request(phones, labels, speaker, system, phone_set, language, approximate,
                                       frame_rate, target, chunk_frames)
        read = _ChunkReader()
        for m in self.stream("StreamTrajectories", req):
            yield read(m)

    def stream_utterance(
        self,
        phones: Iterable[PhoneLike],
        *,
        speaker: str | None = None,
        system: str = "phmm",
        phone_set: str | None = None,
        language: str | None = None,
        approximate: bool | None = None,
        frame_rate: float | None = None,
        target: str = "parameters",
        lookahead_s: float | None = None,
        timeout: float | None = None,
    ) -> Iterator[TrajectoryChunk]:
        """Live synthesis (``StreamUtterance``, docs/avatars.md): each phone is sent as ``phones``
        yields it (a TTS front end's generator), and chunks of fixed frames (with the Azure
        ``events`` now known, target ``azure``) are yielded as they arrive; the last has ``last``.
        ``lookahead_s`` trades latency for agreement with :meth:`trajectories` (server default
        0.2 s). Not retried (the phones are consumed as sent); ``timeout`` (default the client's)
        is the deadline of the whole stream."""
        first = _stream_options(speaker, system, phone_set, frame_rate, target, lookahead_s, language,
                                approximate)
        deadline = self.timeout if timeout is None else check_timeout("timeout", timeout)
        feed = _Feed(_utterance_requests(first, phones))
        responses = None
        try:
            responses = self._stub.StreamUtterance(iter(feed), timeout=deadline, metadata=self.metadata)
        finally:
            feed.start(responses)
        read = _ChunkReader()
        try:
            for m in responses:
                if feed.error is not None:
                    break
                yield read(m)
        except grpc.RpcError as exc:
            if feed.error is None:
                raise self._error(self._call("StreamUtterance", None), exc, 1) from exc
        finally:
            responses.cancel()  # a consumer that stops early ends the call (no-op once it is done)
        if feed.error is not None:  # the phones' own exception, not the cancelled call's status
            raise feed.error from None

    def stream_render(
        self,
        phones: Sequence[PhoneLike] | None = None,
        *,
        labels: Labels | None = None,
        audio: AudioLike = None,
        size: int | None = None,
        fps: float | None = None,
        speaker: str | None = None,
        system: str = "phmm",
        phone_set: str | None = None,
        language: str | None = None,
        approximate: bool | None = None,
        chunk_bytes: int = 0,
        avatar: AvatarLike = None,
    ) -> Iterator[bytes]:
        """The MP4 in pieces (concatenate them in order); no message-size limit applies. ``avatar``
        as in :meth:`render`."""
        req = self._render_request(phones, labels, audio, size, fps, speaker, system, phone_set, language,
                                   approximate, avatar, chunk_bytes)
        for m in self.stream("StreamRender", req, timeout=self.render_timeout):
            yield m.data

    def health(self) -> dict[str, Any]:
        """``{"status": "ok" | "down"}`` from the health service (retried, faults raised, as any call)."""
        return self._run(self._health_check("", _health))

    def ready(self) -> dict[str, Any]:
        """``{"ready": bool}`` from the health service's status of ``lipsync.v1.Lipsync``."""
        return self._run(self._health_check(SERVICE, _ready))

    def speakers(self) -> Speakers:
        return self._run(self._call("ListSpeakers", pb.ListSpeakersRequest(), _speakers))

    def speaker(self, speaker_id: str) -> Speaker:
        return self._run(self._speaker_call(speaker_id))

    def avatars(self) -> list[Avatar]:
        """The server-side avatars (``ListAvatars``); pass an ``id`` as ``render(avatar=...)``."""
        return self._run(self._call("ListAvatars", pb.ListAvatarsRequest(), _avatars))

    def trajectories(
        self,
        phones: Sequence[PhoneLike] | None = None,
        *,
        labels: Labels | None = None,
        speaker: str | None = None,
        system: str = "phmm",
        phone_set: str | None = None,
        language: str | None = None,
        approximate: bool | None = None,
        frame_rate: float | None = None,
        target: str = "parameters",
    ) -> Trajectories:
        req = self._trajectory_request(phones, labels, speaker, system, phone_set, language, approximate,
                                       frame_rate, target)
        return self._run(self._call("Trajectories", req, _trajectories))

    def boundaries(
        self,
        phones: Sequence[PhoneLike] | None = None,
        *,
        labels: Labels | None = None,
        speaker: str | None = None,
        system: str = "phmm",
        phone_set: str | None = None,
        language: str | None = None,
        approximate: bool | None = None,
    ) -> Boundaries:
        req = self._boundary_request(phones, labels, speaker, system, phone_set, language, approximate)
        return self._run(self._call("Boundaries", req, _boundaries))

    def render(
        self,
        phones: Sequence[PhoneLike] | None = None,
        *,
        labels: Labels | None = None,
        audio: AudioLike = None,
        size: int | None = None,
        fps: float | None = None,
        speaker: str | None = None,
        system: str = "phmm",
        phone_set: str | None = None,
        language: str | None = None,
        approximate: bool | None = None,
        avatar: AvatarLike = None,
    ) -> Video:
        """An MP4 of the speaker articulating the phones; ``audio`` (WAV bytes or a path) is muxed in.
        ``avatar``: your GLB (bytes or a path: ``avatar_glb``) or a server-side avatar's id
        (:meth:`avatars`: ``avatar_id``), rendered instead of the speaker's face; a local file that is
        missing or not a GLB raises :class:`~lipsync_client.avatars.InputError` before sending."""
        req = self._render_request(phones, labels, audio, size, fps, speaker, system, phone_set, language,
                                   approximate, avatar)
        return self._run(self._call("Render", req, _video, self.render_timeout))


class AsyncGrpcClient(_GrpcBase, Awaiting):
    """Asynchronous gRPC client (``grpc.aio``); the arguments and methods of :class:`GrpcClient`,
    awaited. Create it inside the running event loop."""

    def __init__(
        self,
        target: str | None = None,
        *,
        timeout: float = 30.0,
        render_timeout: float = 300.0,
        retry: RetryPolicy | None = None,
        api_key: str | None = None,
        credentials: grpc.ChannelCredentials | None = None,
        options: Sequence[tuple[str, Any]] = (),
        sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
    ) -> None:
        super().__init__(target, timeout=timeout, render_timeout=render_timeout, retry=retry, api_key=api_key)
        self.sleep = sleep
        self._connect(grpc.aio, credentials, options)

    async def _send(self, call: Call[Any]) -> Any:
        return await self._rpc(call)()

    async def close(self) -> None:
        await self._channel.close()

    async def call(self, method: str, request: Any, timeout: float | None = None) -> Any:
        return await self._run(self._call(method, request, timeout=timeout))

    async def stream(self, method: str, request: Any, timeout: float | None = None) -> AsyncIterator[Any]:
        """:meth:`GrpcClient.stream`, asynchronously."""
        call: Call[Any] = self._call(method, request, timeout=timeout)

        async def start() -> tuple[AsyncIterator[Any], Any]:
            messages = self._rpc(call)().__aiter__()
            return messages, await anext(messages, _END)

        (messages, head), attempts = await self._tried(call, start)
        if head is _END:
            return
        yield head
        try:
            async for m in messages:
                yield m
        except grpc.RpcError as exc:
            raise self._error(call, exc, attempts) from exc

    async def stream_trajectories(
        self,
        phones: Sequence[PhoneLike] | None = None,
        *,
        labels: Labels | None = None,
        speaker: str | None = None,
        system: str = "phmm",
        phone_set: str | None = None,
        language: str | None = None,
        approximate: bool | None = None,
        frame_rate: float | None = None,
        chunk_frames: int = 0,
        target: str = "parameters",
    ) -> AsyncIterator[TrajectoryChunk]:
        """:meth:`GrpcClient.stream_trajectories`."""
        req = self._trajectory_request(phones, labels, speaker, system, phone_set, language, approximate,
                                       frame_rate, target, chunk_frames)
        read = _ChunkReader()
        async for m in self.stream("StreamTrajectories", req):
            yield read(m)

    async def stream_utterance(
        self,
        phones: Iterable[PhoneLike] | AsyncIterable[PhoneLike],
        *,
        speaker: str | None = None,
        system: str = "phmm",
        phone_set: str | None = None,
        language: str | None = None,
        approximate: bool | None = None,
        frame_rate: float | None = None,
        target: str = "parameters",
        lookahead_s: float | None = None,
        timeout: float | None = None,
    ) -> AsyncIterator[TrajectoryChunk]:
        """:meth:`GrpcClient.stream_utterance`; ``phones`` may be an async iterable."""
        first = _stream_options(speaker, system, phone_set, frame_rate, target, lookahead_s, language,
                                approximate)
        deadline = self.timeout if timeout is None else check_timeout("timeout", timeout)
        answered, ended, failed = asyncio.Event(), list[bool](), list[Exception]()
        call = self._stub.StreamUtterance(
            _utterance_requests_async(first, phones, answered, ended, failed),
            timeout=deadline,
            metadata=self.metadata,
        )
        read = _ChunkReader()
        try:
            async for m in call:
                if failed:
                    break
                answered.set()
                yield read(m)
        except grpc.RpcError as exc:
            if not failed:
                raise self._error(self._call("StreamUtterance", None), exc, 1) from exc
        except asyncio.CancelledError:
            if not failed:  # the caller's task was cancelled: not ours to swallow
                raise
        finally:
            ended.append(True)
            answered.set()
            call.cancel()
        if failed:  # the phones' own exception (grpc.aio cancelled the call on it)
            raise failed[0] from None

    async def stream_render(
        self,
        phones: Sequence[PhoneLike] | None = None,
        *,
        labels: Labels | None = None,
        audio: AudioLike = None,
        size: int | None = None,
        fps: float | None = None,
        speaker: str | None = None,
        system: str = "phmm",
        phone_set: str | None = None,
        language: str | None = None,
        approximate: bool | None = None,
        chunk_bytes: int = 0,
        avatar: AvatarLike = None,
    ) -> AsyncIterator[bytes]:
        req = self._render_request(phones, labels, audio, size, fps, speaker, system, phone_set, language,
                                   approximate, avatar, chunk_bytes)
        async for m in self.stream("StreamRender", req, timeout=self.render_timeout):
            yield m.data

    async def health(self) -> dict[str, Any]:
        return await self._run(self._health_check("", _health))

    async def ready(self) -> dict[str, Any]:
        return await self._run(self._health_check(SERVICE, _ready))

    async def speakers(self) -> Speakers:
        return await self._run(self._call("ListSpeakers", pb.ListSpeakersRequest(), _speakers))

    async def speaker(self, speaker_id: str) -> Speaker:
        return await self._run(self._speaker_call(speaker_id))

    async def avatars(self) -> list[Avatar]:
        return await self._run(self._call("ListAvatars", pb.ListAvatarsRequest(), _avatars))

    async def trajectories(
        self,
        phones: Sequence[PhoneLike] | None = None,
        *,
        labels: Labels | None = None,
        speaker: str | None = None,
        system: str = "phmm",
        phone_set: str | None = None,
        language: str | None = None,
        approximate: bool | None = None,
        frame_rate: float | None = None,
        target: str = "parameters",
    ) -> Trajectories:
        req = self._trajectory_request(phones, labels, speaker, system, phone_set, language, approximate,
                                       frame_rate, target)
        return await self._run(self._call("Trajectories", req, _trajectories))

    async def boundaries(
        self,
        phones: Sequence[PhoneLike] | None = None,
        *,
        labels: Labels | None = None,
        speaker: str | None = None,
        system: str = "phmm",
        phone_set: str | None = None,
        language: str | None = None,
        approximate: bool | None = None,
    ) -> Boundaries:
        req = self._boundary_request(phones, labels, speaker, system, phone_set, language, approximate)
        return await self._run(self._call("Boundaries", req, _boundaries))

    async def render(
        self,
        phones: Sequence[PhoneLike] | None = None,
        *,
        labels: Labels | None = None,
        audio: AudioLike = None,
        size: int | None = None,
        fps: float | None = None,
        speaker: str | None = None,
        system: str = "phmm",
        phone_set: str | None = None,
        language: str | None = None,
        approximate: bool | None = None,
        avatar: AvatarLike = None,
    ) -> Video:
        req = self._render_request(phones, labels, audio, size, fps, speaker, system, phone_set, language,
                                   approximate, avatar)
        return await self._run(self._call("Render", req, _video, self.render_timeout))
