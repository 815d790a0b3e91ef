"""Flow control of the gRPC streaming calls (issue 19, attacks 2, 3 and 12).

grpcio's synchronous server sends a streamed message from the handler's thread and blocks that
thread until HTTP/2 flow control lets the message out: a client that never reads holds a handler
thread for good (16 such calls stopped the health checks). Here:

- :func:`paced` arms a timer before each message and disarms it once grpcio asks for the next one
  (the previous send completed): a message not taken within ``send_timeout`` cancels the call,
  which wakes the blocked send and frees the thread;
- :func:`within_limits` reads a bidirectional call's requests in a reader thread, so that the
  handler waits for the next one with a timeout: the idle limit, the whole stream's limit and the
  server's drain end the call with ``DEADLINE_EXCEEDED`` / ``UNAVAILABLE`` and the problem in its
  trailers, as the HTTP live stream does (``LIPSYNC_STREAM_IDLE_TIMEOUT``, ``LIPSYNC_STREAM_TIMEOUT``).
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Any, TypeVar

import grpc

from ...errors import DeadlineExceeded, FieldError, Unavailable

T = TypeVar("T")
_END = object()


def paced(context: grpc.ServicerContext, messages: Iterable[T], send_timeout: float) -> Iterator[T]:
    """``messages``, each of which the client must take within ``send_timeout`` s or the call is
    cancelled (module docstring)."""
    timer: threading.Timer | None = None
    try:
        for msg in messages:
            timer = threading.Timer(send_timeout, context.cancel)
            timer.daemon = True
            timer.start()
            yield msg  # grpcio sends it, then asks for the next one: the send is done
            timer.cancel()
            timer = None
    finally:
        if timer is not None:
            timer.cancel()


def within_limits(requests: Iterable[T], idle: float, total: float, draining: Callable[[], bool]
                  ) -> Iterator[T]:
    """The requests of a bidirectional call, each within ``idle`` s of the previous one and all
    within ``total`` s, ended by :class:`~lipsync.errors.Unavailable` when ``draining()``."""
    box: queue.Queue[Any] = queue.Queue(maxsize=4)  # the reader waits for the handler, not the client

    def read() -> None:
        try:
            for r in requests:
                box.put(r)
        except BaseException as exc:  # the call ended (cancelled, aborted): the handler is told
            box.put(exc)
            return
        box.put(_END)

    threading.Thread(target=read, daemon=True, name="lipsync-grpc-reader").start()
    deadline = time.monotonic() + total
    while True:
        until = min(time.monotonic() + idle, deadline)
        while True:  # in slices, to notice the drain within half a second
            if draining():
                raise Unavailable("the server is shutting down; reconnect to another replica",
                                  [FieldError("StreamUtterance", "ended by the server's drain")])
            wait = min(0.5, until - time.monotonic())
            if wait <= 0:
                if time.monotonic() >= deadline:
                    why = f"a live stream lasts at most {total} s"
                    raise DeadlineExceeded(f"the stream took longer than {total} s",
                                           [FieldError("StreamUtterance", why)])
                why = f"send a message at least every {idle} s"
                raise DeadlineExceeded(f"no new message for {idle} s", [FieldError("StreamUtterance", why)])
            try:
                item = box.get(timeout=wait)
                break
            except queue.Empty:
                continue
        if item is _END:
            return
        if isinstance(item, BaseException):
            raise item
        yield item
