"""The request side of ``StreamUtterance`` (live synthesis) for the sync and async gRPC clients: the
options message, then each phone as the caller's iterable yields it, then ``end``. Kept apart from
the clients because each concurrency model needs its own feed (a thread-fed iterator for ``grpc``, an
async generator that waits for the server's first answer for ``grpc.aio``)."""

from __future__ import annotations

import asyncio
import threading
from collections.abc import AsyncIterable, AsyncIterator, Iterable, Iterator
from typing import Any

from lipsync.api.proto.lipsync.v1 import lipsync_pb2 as pb

from .grpc_codec import _pb_phone
from .models import PhoneLike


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
