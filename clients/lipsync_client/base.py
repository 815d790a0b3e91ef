"""What every client shares: its settings, the description of a call, and the two ways of running one.

A client is three layers, each written once:

- a *protocol* base (``rest._RestBase``, ``grpc._GrpcBase``), free of I/O: it turns the typed
  arguments into a :class:`Call` (what to send, how to read the answer), judges each outcome of a
  try as a :class:`~lipsync_client.retry.Fault` or a success, and maps a final fault to the
  exception the caller sees;
- a *concurrency* base, :class:`Blocking` or :class:`Awaiting`, which runs the
  :class:`~lipsync_client.retry.RetryPolicy` flow with blocking or awaited I/O (the sleeps too);
- the public class (``LipsyncClient``, ``AsyncGrpcClient``, ...), which owns the connection and its
  one I/O step, ``_send(call)``, and whose methods are their signatures and one line.
"""

from __future__ import annotations

import os
from abc import ABC, abstractmethod
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any, ClassVar, Generic, TypeVar

from .models import check_timeout
from .retry import Fault, RetryPolicy, Tried, drive, drive_async

T = TypeVar("T")
B = TypeVar("B", bound="Blocking")
A = TypeVar("A", bound="Awaiting")


def _same(answer: Any) -> Any:
    return answer


@dataclass(frozen=True)
class Call(Generic[T]):
    """One operation, described without I/O. ``name``: what error messages call it (``POST
    /v1/render``, ``Render``); ``request``: what the transport sends (httpx's request arguments, a
    protobuf message); ``decode``: the answer to the result; ``timeout``: ``None`` for the client's."""

    name: str
    request: Any
    decode: Callable[[Any], T] = _same
    timeout: float | None = None


class ClientBase(ABC):
    """Timeouts, the retry policy and the API key, checked once for every client; and the two
    sans-I/O hooks the policy's drivers need from a protocol."""

    #: The exceptions of the transport that are outcomes of a try (judged), not bugs.
    errors: ClassVar[tuple[type[Exception], ...]]

    def __init__(
        self, *, timeout: float, render_timeout: float, retry: RetryPolicy | None, api_key: str | None
    ) -> None:
        self.timeout = check_timeout("timeout", timeout)
        self.render_timeout = check_timeout("render_timeout", render_timeout)
        self.retry = retry or RetryPolicy()
        self.api_key = api_key if api_key is not None else os.environ.get("LIPSYNC_API_KEY")

    @abstractmethod
    def _judge(self, outcome: Any) -> Fault | None:
        """``None`` when ``outcome`` (an answer, or an exception of :attr:`errors`) is a success,
        else the fault it stands for."""

    @abstractmethod
    def _error(self, call: Call[Any], outcome: Any, attempts: int) -> Exception:
        """The exception the caller gets for the final failed ``outcome`` of ``call``."""

    def _result(self, call: Call[Any], tried: Tried[Any]) -> tuple[Any, int]:
        """The successful answer of a driven ``call`` and the tries it took, or its error raised."""
        return tried.result(lambda outcome, attempts: self._error(call, outcome, attempts)), tried.attempts


class Blocking(ClientBase):
    """Runs calls with blocking I/O; ``sleep`` waits between tries (tests inject a recorder)."""

    sleep: Callable[[float], None]

    @abstractmethod
    def _send(self, call: Call[Any]) -> Any:
        """One try of ``call``: the answer, or an exception of :attr:`errors` raised."""

    @abstractmethod
    def close(self) -> None:
        """Closes the connection."""

    def __enter__(self: B) -> B:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _tried(self, call: Call[Any], send: Callable[[], Any]) -> tuple[Any, int]:
        """The answer of ``send`` (one try of ``call``) under the retry policy, and the tries made."""
        return self._result(call, drive(self.retry, send, self._judge, self.sleep, self.errors))

    def _run(self, call: Call[T]) -> T:
        return call.decode(self._tried(call, lambda: self._send(call))[0])


class Awaiting(ClientBase):
    """:class:`Blocking` for asyncio: ``_send`` and ``sleep`` are awaited."""

    sleep: Callable[[float], Awaitable[None]]

    @abstractmethod
    async def _send(self, call: Call[Any]) -> Any:
        """One try of ``call``: the answer, or an exception of :attr:`errors` raised."""

    @abstractmethod
    async def close(self) -> None:
        """Closes the connection."""

    async def __aenter__(self: A) -> A:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def _tried(self, call: Call[Any], send: Callable[[], Awaitable[Any]]) -> tuple[Any, int]:
        return self._result(call, await drive_async(self.retry, send, self._judge, self.sleep, self.errors))

    async def _run(self, call: Call[T]) -> T:
        return call.decode((await self._tried(call, lambda: self._send(call)))[0])
