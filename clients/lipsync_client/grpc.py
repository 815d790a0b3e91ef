"""gRPC client (``lipsync.v1.Lipsync``), synchronous :class:`GrpcClient` and asynchronous
:class:`AsyncGrpcClient` (``grpc.aio``), with the methods of the REST clients and the same results.

Faults arrive as :class:`~lipsync_client.models.ProblemError`, built from the RFC 7807 problem the
server puts in the trailing metadata ``lipsync-problem-bin``; ``RESOURCE_EXHAUSTED`` (render queue
full) and ``UNAVAILABLE`` are retried, waiting the ``retry-after`` trailing metadata when present;
``UNIMPLEMENTED`` (rendering disabled on the server, an RPC it does not know) never is.

A ``dns:///host:port`` target is balanced per call over every address (``round_robin``), which is
how to reach all pods of a headless Kubernetes Service (docs/deploy.md).
"""

from __future__ import annotations

import asyncio
import json
import os
import threading
import time
from collections.abc import (
    AsyncIterable,
    AsyncIterator,
    Awaitable,
    Callable,
    Iterable,
    Iterator,
    Mapping,
    Sequence,
)
from pathlib import Path
from typing import Any, TypeVar

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc
from lipsync.api.proto.lipsync.v1 import lipsync_pb2 as pb
from lipsync.api.proto.lipsync.v1 import lipsync_pb2_grpc as pb_grpc

from .models import (
    Boundaries,
    Labels,
    PhoneBoundary,
    PhoneDuration,
    PhoneLike,
    PhoneWarning,
    ProblemError,
    Speaker,
    Speakers,
    Trajectories,
    TrajectoryChunk,
    TransportError,
    Video,
    VisemeEvent,
    check_speaker_id,
    check_timeout,
    to_phone,
)
from .retry import RetryPolicy, parse_retry_after

DEFAULT_TARGET = "127.0.0.1:50051"
PROBLEM_KEY = "lipsync-problem-bin"
SERVICE = "lipsync.v1.Lipsync"

#: HTTP status that a gRPC code stands for when the server sent no problem details.
HTTP_STATUS: dict[str, int] = {
    "INVALID_ARGUMENT": 400,
    "UNAUTHENTICATED": 401,
    "PERMISSION_DENIED": 403,
    "NOT_FOUND": 404,
    "RESOURCE_EXHAUSTED": 503,
    "UNAVAILABLE": 503,
    "DEADLINE_EXCEEDED": 504,
    "UNIMPLEMENTED": 501,
    "INTERNAL": 500,
    "UNKNOWN": 500,
    "CANCELLED": 499,
    "FAILED_PRECONDITION": 400,
    "OUT_OF_RANGE": 400,
}

T = TypeVar("T")
AudioLike = bytes | str | os.PathLike[str] | None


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


def _utterance(
    phones: Sequence[PhoneLike] | None,
    labels: Labels | None,
    speaker: str | None,
    system: str,
    phone_set: str | None,
    frame_rate: float | None,
    language: str | None = None,
    approximate: bool | None = None,
) -> pb.Utterance:
    if (phones is None) == (labels is None):
        raise ValueError("give exactly one of phones and labels")
    u = pb.Utterance(speaker=speaker or "", system=system, phone_set=phone_set or "", language=language or "")
    if approximate is not None:  # unset: the server's default (true)
        u.approximate = bool(approximate)
    if frame_rate is not None:  # None: the clone's rate; an explicit 0 goes to the server to be refused
        u.frame_rate = float(frame_rate)
    if phones is not None:
        u.phones.CopyFrom(pb.PhoneList(phones=[_pb_phone(p) for p in phones]))
    else:
        assert labels is not None
        u.labels.CopyFrom(pb.Labels(format=labels.format, text=labels.text))
    return u


def _pb_phone(phone: PhoneLike) -> pb.Phone:
    p = to_phone(phone)
    if isinstance(p, PhoneDuration):
        return pb.Phone(phone=p.phone, duration=p.duration)
    return pb.Phone(phone=p.phone, start=p.start, end=p.end)


def _warnings(ws: Iterable[Any]) -> list[PhoneWarning]:
    return [PhoneWarning(w.field, w.symbol, list(w.phones), w.ipa, w.distance, w.reason, w.line or None)
            for w in ws]


def _events(visemes: Iterable[pb.VisemeEvent]) -> list[VisemeEvent]:
    return [VisemeEvent(v.viseme_id, v.offset, v.audio_offset_ticks) for v in visemes]


def _trajectories(t: pb.Trajectory) -> Trajectories:
    d = len(t.parameters)
    return Trajectories(
        t.speaker,
        t.system,
        t.frame_rate,
        list(t.parameters),
        t.start,
        _rows(t.values, t.num_frames, d),
        t.target or "parameters",  # what a server without targets answers, whatever was asked
        _events(t.visemes),
        _warnings(t.warnings),
    )


def _stream_options(
    speaker: str | None,
    system: str,
    phone_set: str | None,
    frame_rate: float | None,
    target: str,
    lookahead_s: float | None,
    language: str | None = None,
    approximate: bool | None = None,
) -> pb.StreamUtteranceRequest:
    opts = pb.StreamOptions(speaker=speaker or "", system=system, phone_set=phone_set or "", target=target,
                            language=language or "")
    if approximate is not None:
        opts.approximate = bool(approximate)
    if frame_rate is not None:
        opts.frame_rate = float(frame_rate)
    if lookahead_s is not None:
        opts.lookahead_s = float(lookahead_s)
    return pb.StreamUtteranceRequest(options=opts)


def _utterance_requests(
    first: pb.StreamUtteranceRequest, phones: Iterable[PhoneLike]
) -> Iterator[pb.StreamUtteranceRequest]:
    """The options, then one message per phone as the iterable gives it (so the server can fix
    frames while the TTS is still producing), then ``end``."""
    yield first
    for p in phones:
        yield pb.StreamUtteranceRequest(phones=[_pb_phone(p)])
    yield pb.StreamUtteranceRequest(end=True)


class _Feed:
    """The request iterator of a sync client-streaming call, keeping the exception the caller's
    iterable raises (a TTS generator that fails, a phone of no known shape): grpc would log it and end
    the call as UNKNOWN "Exception iterating requests!". The feed cancels the call instead (from
    grpc's request thread, once :meth:`start` has named the call) and the client raises it."""

    def __init__(self, requests: Iterator[pb.StreamUtteranceRequest]) -> None:
        self.requests = requests
        self.error: Exception | None = None
        self._call: Any = None
        self._started = threading.Event()

    def start(self, call: Any) -> None:
        self._call = call
        self._started.set()

    def __iter__(self) -> Iterator[pb.StreamUtteranceRequest]:
        try:
            yield from self.requests
        except Exception as exc:
            self.error = exc
            self._started.wait()
            if self._call is None:
                raise
            self._call.cancel()


async def _utterance_requests_async(
    first: pb.StreamUtteranceRequest,
    phones: Iterable[PhoneLike] | AsyncIterable[PhoneLike],
    answered: asyncio.Event,
    ended: list[bool],
    failed: list[Exception],
) -> AsyncIterator[pb.StreamUtteranceRequest]:
    """:func:`_utterance_requests` for ``grpc.aio``, which reports a write that races the server's
    end of the call as INTERNAL in place of the server's status (grpc/grpc#36066). So the first
    phone travels with the options, and the rest waits for the server's first answer (one round
    trip): a refused option (speaker, target, frame rate) then always arrives as its problem.
    An exception of ``phones`` goes to ``failed`` (grpc.aio cancels the call on it, and the reader
    would see only ``CancelledError``)."""
    try:
        async for request in _utterance_messages(first, phones, answered, ended):
            yield request
    except Exception as exc:
        failed.append(exc)
        raise


async def _utterance_messages(
    first: pb.StreamUtteranceRequest,
    phones: Iterable[PhoneLike] | AsyncIterable[PhoneLike],
    answered: asyncio.Event,
    ended: list[bool],
) -> AsyncIterator[pb.StreamUtteranceRequest]:
    """The messages of :func:`_utterance_requests_async`, in the order its docstring gives."""

    async def items() -> AsyncIterator[PhoneLike]:
        if isinstance(phones, AsyncIterable):
            async for p in phones:
                yield p
        else:
            for p in phones:
                yield p

    it = items()
    head = await anext(it, None)
    if head is None:
        first.end = True
        yield first
        return
    first.phones.append(_pb_phone(head))
    yield first
    await answered.wait()
    async for p in it:
        if ended:
            return
        yield pb.StreamUtteranceRequest(phones=[_pb_phone(p)])
    if not ended:
        yield pb.StreamUtteranceRequest(end=True)


def _rows(values: Sequence[float], n: int, d: int) -> list[list[float]]:
    vals = list(values)
    return [vals[i * d : (i + 1) * d] for i in range(n)] if d else [[] for _ in range(n)]


class _ChunkReader:
    """Turns TrajectoryChunk messages into :class:`TrajectoryChunk`, carrying the first one's header
    (its ``target`` too: StreamTrajectories sets it on the first chunk only)."""

    def __init__(self) -> None:
        self.header: tuple[str, str, float, list[str], float, str] | None = None

    def __call__(self, m: pb.TrajectoryChunk) -> TrajectoryChunk:
        if self.header is None:
            self.header = (m.speaker, m.system, m.frame_rate, list(m.parameters), m.start,
                           m.target or "parameters")
        speaker, system, rate, params, start, target = self.header
        return TrajectoryChunk(
            m.first_frame,
            _rows(m.values, m.num_frames, len(params)),
            m.last,
            speaker,
            system,
            rate,
            params,
            start,
            m.target or target,
            _events(m.visemes),
            _warnings(m.warnings),
        )


def _boundaries(b: pb.BoundaryResponse) -> Boundaries:
    return Boundaries(
        b.speaker,
        b.system,
        [PhoneBoundary(p.phone, p.start, p.end, p.gesture_start, p.gesture_end) for p in b.phones],
        _warnings(b.warnings),
    )


def _speaker(s: pb.Speaker) -> Speaker:
    report = json.loads(s.report_json) if s.report_json else {}
    return Speaker(
        s.id,
        s.name,
        s.frame_rate,
        list(s.parameters),
        list(s.units),
        s.phone_set,
        list(s.systems),
        s.can_render,
        report if isinstance(report, dict) else {"summary": report},
    )


def _audio(audio: AudioLike) -> bytes:
    if audio is None:
        return b""
    return audio if isinstance(audio, bytes) else Path(audio).read_bytes()


def _metadata_map(md: Any) -> dict[str, str | bytes]:
    return {k: v for k, v in (md or ())}


def problem_from_rpc(exc: grpc.RpcError, attempts: int = 1) -> ProblemError:
    """The :class:`ProblemError` that a failed call stands for."""
    code_obj = exc.code() if hasattr(exc, "code") else grpc.StatusCode.UNKNOWN
    code = code_obj.name if code_obj is not None else "UNKNOWN"
    trailing = _metadata_map(exc.trailing_metadata() if hasattr(exc, "trailing_metadata") else None)
    ra = trailing.get("retry-after")
    retry_after = parse_retry_after(ra.decode() if isinstance(ra, bytes) else ra)
    raw = trailing.get(PROBLEM_KEY)
    details = exc.details() if hasattr(exc, "details") else str(exc)
    err: ProblemError | None = None
    if raw is not None:
        try:
            data = json.loads(raw if isinstance(raw, (bytes, str)) else bytes(raw))
        except ValueError:
            data = None
        if isinstance(data, Mapping):
            err = ProblemError.from_problem(
                data, status=HTTP_STATUS.get(code, 500), code=code, retry_after=retry_after
            )
    if err is None:
        err = ProblemError(
            HTTP_STATUS.get(code, 500),
            code.replace("_", " ").capitalize(),
            details or code,
            code=code,
            retry_after=retry_after,
        )
    err.attempts = attempts
    return err


class _Base:
    def __init__(
        self,
        target: str | None,
        *,
        timeout: float,
        render_timeout: float,
        retry: RetryPolicy | None,
        api_key: str | None,
    ) -> None:
        self.target = target or os.environ.get("LIPSYNC_GRPC") or DEFAULT_TARGET
        self.timeout = check_timeout("timeout", timeout)
        self.render_timeout = check_timeout("render_timeout", render_timeout)
        self.retry = retry or RetryPolicy()
        key = api_key if api_key is not None else os.environ.get("LIPSYNC_API_KEY")
        self.metadata: tuple[tuple[str, str], ...] = (("authorization", f"Bearer {key}"),) if key else ()

    def _delay(self, retry: int, exc: grpc.RpcError) -> float | None:
        code = exc.code().name if hasattr(exc, "code") and exc.code() is not None else "UNKNOWN"
        if code not in self.retry.codes:
            return None
        trailing = _metadata_map(exc.trailing_metadata() if hasattr(exc, "trailing_metadata") else None)
        if code == "UNAVAILABLE" and PROBLEM_KEY not in trailing and not self.retry.retry_transport_errors:
            return None
        ra = trailing.get("retry-after")
        return self.retry.delay(retry, parse_retry_after(ra.decode() if isinstance(ra, bytes) else ra))

    def _fail(self, exc: grpc.RpcError, attempts: int, method: str) -> Exception:
        code = exc.code() if hasattr(exc, "code") else None
        trailing = _metadata_map(exc.trailing_metadata() if hasattr(exc, "trailing_metadata") else None)
        if code == grpc.StatusCode.UNAVAILABLE and PROBLEM_KEY not in trailing:
            # No problem details: the server was never reached (refused, DNS, TLS).
            return TransportError(
                f"{method} {self.target}: {exc.details() if hasattr(exc, 'details') else exc}"
            )
        if code == grpc.StatusCode.DEADLINE_EXCEEDED and PROBLEM_KEY not in trailing:
            return TransportError(f"{method} {self.target}: no answer within the time limit")
        return problem_from_rpc(exc, attempts)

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
        language: str | None = None,
        approximate: bool | None = None,
    ) -> pb.RenderRequest:
        return pb.RenderRequest(
            utterance=_utterance(phones, labels, speaker, system, phone_set, None, language, approximate),
            size=int(size or 0),
            fps=float(fps or 0.0),
            audio_wav=_audio(audio),
        )


class GrpcClient(_Base):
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
        opts = _channel_options(self.target, options)
        self._channel = (
            grpc.secure_channel(self.target, credentials, options=opts)
            if credentials
            else grpc.insecure_channel(self.target, options=opts)
        )
        self._stub = pb_grpc.LipsyncStub(self._channel)
        self._health = health_pb2_grpc.HealthStub(self._channel)

    def close(self) -> None:
        self._channel.close()

    def __enter__(self) -> GrpcClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def call(self, method: str, request: Any, timeout: float | None = None) -> Any:
        """One unary call of ``lipsync.v1.Lipsync/<method>`` with retries."""
        return self._unary(getattr(self._stub, method), method, request, timeout)

    def _unary(self, fn: Callable[..., Any], method: str, request: Any, timeout: float | None = None) -> Any:
        retry = 0
        while True:
            try:
                return fn(request, timeout=timeout or self.timeout, metadata=self.metadata)
            except grpc.RpcError as exc:
                wait = self._delay(retry, exc)
                if wait is None:
                    raise self._fail(exc, retry + 1, method) from exc
            self.sleep(wait)
            retry += 1

    def stream(self, method: str, request: Any, timeout: float | None = None) -> Iterator[Any]:
        """A server-streaming call, retried (as :meth:`call`) only until its first message arrives:
        after that a retry would repeat what was already handed out."""
        fn = getattr(self._stub, method)
        retry = 0
        while True:
            responses = fn(request, timeout=timeout or self.timeout, metadata=self.metadata)
            try:
                first = next(responses)
                break
            except StopIteration:
                return
            except grpc.RpcError as exc:
                wait = self._delay(retry, exc)
                if wait is None:
                    raise self._fail(exc, retry + 1, method) from exc
            self.sleep(wait)
            retry += 1
        yield first
        try:
            yield from responses
        except grpc.RpcError as exc:
            raise self._fail(exc, retry + 1, method) from exc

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
        req = pb.TrajectoryRequest(
            utterance=_utterance(phones, labels, speaker, system, phone_set, frame_rate, language,
                                 approximate),
            chunk_frames=chunk_frames,
            target=target,
        )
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
                raise self._fail(exc, 1, "StreamUtterance") from exc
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
    ) -> Iterator[bytes]:
        """The MP4 in pieces (concatenate them in order); no message-size limit applies."""
        req = self._render_request(phones, labels, audio, size, fps, speaker, system, phone_set,
                                  language, approximate)
        req.chunk_bytes = chunk_bytes
        for m in self.stream("StreamRender", req, timeout=self.render_timeout):
            yield m.data

    def health(self) -> dict[str, Any]:
        """``{"status": "ok" | "down"}`` from the health service (retried, faults raised, as any call)."""
        r = self._unary(self._health.Check, "Health/Check", health_pb2.HealthCheckRequest(service=""))
        return {"status": "ok" if r.status == health_pb2.HealthCheckResponse.SERVING else "down"}

    def ready(self) -> dict[str, Any]:
        """``{"ready": bool}`` from the health service's status of ``lipsync.v1.Lipsync``."""
        r = self._unary(self._health.Check, "Health/Check", health_pb2.HealthCheckRequest(service=SERVICE))
        return {"ready": r.status == health_pb2.HealthCheckResponse.SERVING}

    def speakers(self) -> Speakers:
        r = self.call("ListSpeakers", pb.ListSpeakersRequest())
        return Speakers(r.default_speaker, [_speaker(s) for s in r.speakers])

    def speaker(self, speaker_id: str) -> Speaker:
        return _speaker(self.call("GetSpeaker", pb.GetSpeakerRequest(id=check_speaker_id(speaker_id))))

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
        req = pb.TrajectoryRequest(
            utterance=_utterance(phones, labels, speaker, system, phone_set, frame_rate, language,
                                 approximate), target=target
        )
        return _trajectories(self.call("Trajectories", req))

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
        u = _utterance(phones, labels, speaker, system, phone_set, None, language, approximate)
        req = pb.BoundaryRequest(utterance=u)
        return _boundaries(self.call("Boundaries", req))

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
    ) -> Video:
        req = self._render_request(phones, labels, audio, size, fps, speaker, system, phone_set,
                                  language, approximate)
        return Video(self.call("Render", req, timeout=self.render_timeout).mp4)


class AsyncGrpcClient(_Base):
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
        opts = _channel_options(self.target, options)
        self._channel = (
            grpc.aio.secure_channel(self.target, credentials, options=opts)
            if credentials
            else grpc.aio.insecure_channel(self.target, options=opts)
        )
        self._stub = pb_grpc.LipsyncStub(self._channel)
        self._health = health_pb2_grpc.HealthStub(self._channel)

    async def close(self) -> None:
        await self._channel.close()

    async def __aenter__(self) -> AsyncGrpcClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def call(self, method: str, request: Any, timeout: float | None = None) -> Any:
        return await self._unary(getattr(self._stub, method), method, request, timeout)

    async def _unary(
        self, fn: Callable[..., Any], method: str, request: Any, timeout: float | None = None
    ) -> Any:
        retry = 0
        while True:
            try:
                return await fn(request, timeout=timeout or self.timeout, metadata=self.metadata)
            except grpc.RpcError as exc:
                wait = self._delay(retry, exc)
                if wait is None:
                    raise self._fail(exc, retry + 1, method) from exc
            await self.sleep(wait)
            retry += 1

    async def stream(self, method: str, request: Any, timeout: float | None = None) -> AsyncIterator[Any]:
        """:meth:`GrpcClient.stream`, asynchronously."""
        fn = getattr(self._stub, method)
        retry = 0
        while True:
            call = fn(request, timeout=timeout or self.timeout, metadata=self.metadata)
            it = call.__aiter__()
            try:
                first = await it.__anext__()
                break
            except StopAsyncIteration:
                return
            except grpc.RpcError as exc:
                wait = self._delay(retry, exc)
                if wait is None:
                    raise self._fail(exc, retry + 1, method) from exc
            await self.sleep(wait)
            retry += 1
        yield first
        try:
            async for m in it:
                yield m
        except grpc.RpcError as exc:
            raise self._fail(exc, retry + 1, method) from exc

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
        req = pb.TrajectoryRequest(
            utterance=_utterance(phones, labels, speaker, system, phone_set, frame_rate, language,
                                 approximate),
            chunk_frames=chunk_frames,
            target=target,
        )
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
                raise self._fail(exc, 1, "StreamUtterance") from exc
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
    ) -> AsyncIterator[bytes]:
        req = self._render_request(phones, labels, audio, size, fps, speaker, system, phone_set,
                                  language, approximate)
        req.chunk_bytes = chunk_bytes
        async for m in self.stream("StreamRender", req, timeout=self.render_timeout):
            yield m.data

    async def health(self) -> dict[str, Any]:
        r = await self._unary(self._health.Check, "Health/Check", health_pb2.HealthCheckRequest(service=""))
        return {"status": "ok" if r.status == health_pb2.HealthCheckResponse.SERVING else "down"}

    async def ready(self) -> dict[str, Any]:
        request = health_pb2.HealthCheckRequest(service=SERVICE)
        r = await self._unary(self._health.Check, "Health/Check", request)
        return {"ready": r.status == health_pb2.HealthCheckResponse.SERVING}

    async def speakers(self) -> Speakers:
        r = await self.call("ListSpeakers", pb.ListSpeakersRequest())
        return Speakers(r.default_speaker, [_speaker(s) for s in r.speakers])

    async def speaker(self, speaker_id: str) -> Speaker:
        return _speaker(await self.call("GetSpeaker", pb.GetSpeakerRequest(id=check_speaker_id(speaker_id))))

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
        req = pb.TrajectoryRequest(
            utterance=_utterance(phones, labels, speaker, system, phone_set, frame_rate, language,
                                 approximate), target=target
        )
        return _trajectories(await self.call("Trajectories", req))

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
        u = _utterance(phones, labels, speaker, system, phone_set, None, language, approximate)
        req = pb.BoundaryRequest(utterance=u)
        return _boundaries(await self.call("Boundaries", req))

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
    ) -> Video:
        req = self._render_request(phones, labels, audio, size, fps, speaker, system, phone_set,
                                  language, approximate)
        return Video((await self.call("Render", req, timeout=self.render_timeout)).mp4)
